"""Benchmarks of data generation and training (registered with ``sfc bench``).

``run(quick) -> [(name, value, unit)]``

* ``datagen_50k_s``: wall time of ``sfc generate`` for the paper's 50 000 samples (101
  trajectories x 500 samples, 2 workers).  Quick mode times 4 trajectories of the same length
  (2 per worker) and extrapolates linearly in the number of trajectories (x 101/4); the unit
  says so.
* ``train_nn_s``, ``train_cqr_s``, ``train_bll_s``: wall time of ``train(kind)`` (all three CQR
  networks + calibration for cqr) on the dataset just generated: 50 000 samples in full mode; in
  quick mode on the ~2 000-sample quick dataset (the unit says so), which says little about the
  50 000-sample time.
"""
from __future__ import annotations

import os
import tempfile
import time
from typing import List, Tuple

from sfc_mpc_node.surrogate.artifact import KINDS
from sfc_training.datagen import GenConfig, generate, plan_sizes


def run(quick: bool = True) -> List[Tuple[str, float, str]]:
    from sfc_training.data import make_splits
    from sfc_training.models import TrainConfig, train

    full_cfg = GenConfig()
    n_full, _ = plan_sizes(full_cfg)
    res: List[Tuple[str, float, str]] = []
    with tempfile.TemporaryDirectory(prefix="sfc_bench_") as tmp:
        if quick:
            n_q = 4
            cfg = GenConfig(n_samples=n_q * (full_cfg.samples_per_traj - 4), min_traj=n_q)
        else:
            cfg = full_cfg
        n_traj, _ = plan_sizes(cfg)
        t0 = time.perf_counter()
        ds = generate(cfg, os.path.join(tmp, "bench.npz"), progress=False)
        dt = time.perf_counter() - t0
        if quick:
            f = n_full / n_traj
            res.append(("datagen_50k_s", dt * f,
                        f"s (quick: {n_traj} trajectories in {dt:.1f} s, extrapolated linearly "
                        f"x{f:.2f} to {n_full})"))
        else:
            res.append(("datagen_50k_s", dt, f"s ({ds.n_samples} samples, {cfg.workers} workers)"))
        splits = make_splits(ds)
        note = "s" if not quick else f"s (quick: trained on {len(splits['train'])} samples only)"
        for kind in KINDS:
            t0 = time.perf_counter()
            train(kind, splits, seed=0, cfg=TrainConfig())
            res.append((f"train_{kind}_s", time.perf_counter() - t0, note))
    return res


if __name__ == "__main__":  # pragma: no cover
    import sys
    for name, value, unit in run(quick="--full" not in sys.argv):
        print(f"{name}: {value:.4g} {unit}")
