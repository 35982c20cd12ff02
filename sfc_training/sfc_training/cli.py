"""``sfc generate`` / ``sfc train`` / ``sfc evaluate`` (entry points ``*_main(argv) -> int``).

    sfc generate --out out/dataset_50k.npz [--samples 50000] [--seed 0] [--workers 2]
    sfc train {nn,cqr,bll} --data out/dataset_50k.npz --out sfc_mpc_node/models/nn.json [--seed 0]
    sfc evaluate --data out/dataset_50k.npz [--models-dir sfc_mpc_node/models] [--plot fig6.png]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Dict, List, Optional

import numpy as np

from sfc_contract import argtypes
from sfc_contract.narx import OUTPUT_NAMES as Y_NAMES
from sfc_contract.outputs import check_new_file
from sfc_contract.paths import models_dir
from sfc_mpc_node.surrogate.artifact import KINDS, load_artifact, save_artifact

from .data import DEFAULT_FRACTIONS, Split, file_sha256, load_dataset, make_splits

DEFAULT_MODELS_DIR = str(models_dir())
#: the largest dataset `sfc generate` makes: 100x the paper's largest (50 000 samples), about 2 GB of
#: arrays; a larger --samples is a typo (1e15 would ask for terabytes)
MAX_SAMPLES = 5_000_000


def _err(prog: str, msg: str) -> int:
    print(f"{prog}: error: {msg}", file=sys.stderr)
    return 2


# ------------------------------------------------------------------------------------ generate
def generate_main(argv: Optional[List[str]] = None) -> int:
    from .datagen import GenConfig, generate, plan_sizes
    ap = argparse.ArgumentParser(prog="sfc generate",
                                 description="Open-loop simulator runs -> NARX training dataset")
    ap.add_argument("--out", required=True, help="output .npz (a .json provenance goes next to it)")
    ap.add_argument("--samples", type=argtypes.int_in(1, MAX_SAMPLES), default=50_000,
                    help="NARX samples in total (50000)")
    ap.add_argument("--samples-per-traj", type=argtypes.int_in(1, MAX_SAMPLES), default=500)
    ap.add_argument("--burn-in", type=argtypes.int_in(0, MAX_SAMPLES), default=10,
                    help="samples dropped per trajectory")
    ap.add_argument("--seed", type=argtypes.seed, default=0)
    ap.add_argument("--workers", type=argtypes.int_in(1, 1024), default=2)
    ap.add_argument("--params", default=None, help="simulator parameter YAML")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--force", action="store_true", help="replace an existing dataset")
    a = ap.parse_args(argv)
    cfg = GenConfig(n_samples=a.samples, samples_per_traj=a.samples_per_traj, burn_in=a.burn_in,
                    seed=a.seed, workers=max(1, a.workers), params_yaml=a.params)
    try:
        n_traj, T = plan_sizes(cfg)
        out = a.out if a.out.endswith(".npz") else a.out + ".npz"
        check_new_file(out, a.force)                   # before the work, not after it
        check_new_file(out[:-4] + ".json", a.force)
        if a.params:
            from sfc_plant.sim import PlantParams
            PlantParams.from_yaml(a.params)
    except (ValueError, OSError) as e:
        return _err("sfc generate", str(e))
    print(f"generating {n_traj} trajectories x {T} samples (50 s) = "
          f"{n_traj * (T - 4)} NARX samples, {cfg.workers} workers, seed {cfg.seed}", flush=True)
    t0 = time.perf_counter()
    try:
        ds = generate(cfg, a.out, progress=not a.no_progress)
    except OSError as e:                                   # disk full, directory gone
        return _err("sfc generate", str(e))
    print(f"wrote {ds.source} ({ds.n_samples} samples, {time.perf_counter() - t0:.1f} s; "
          f"invalid measurements held: {ds.provenance['n_invalid_held']})")
    return 0


# ------------------------------------------------------------------------------------ train
def train_main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="sfc train", description="Train a NARX surrogate (torch)")
    ap.add_argument("kind", choices=KINDS)
    ap.add_argument("--data", required=True, help="dataset .npz from 'sfc generate'")
    ap.add_argument("--out", required=True, help="artifact .json to write")
    ap.add_argument("--seed", type=argtypes.seed, default=0)
    ap.add_argument("--split-seed", type=argtypes.seed, default=0)
    ap.add_argument("--max-epochs", type=argtypes.count, default=None)
    ap.add_argument("--time-budget", type=argtypes.positive_float, default=None, help="seconds per network")
    ap.add_argument("--threads", type=argtypes.int_in(1, 256), default=1, help="torch threads (1 or 2)")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--no-steady-state", action="store_true",
                    help="skip recording the d90 interval widths at steady state (simulator)")
    ap.add_argument("--force", action="store_true", help="replace an existing artifact")
    a = ap.parse_args(argv)
    try:
        check_new_file(a.out, a.force)                 # before the training, not after it
        ds, splits = load_splits(a.data, a.split_seed)
    except (ValueError, OSError) as e:
        return _err("sfc train", str(e))
    from .models import TrainConfig
    cfg = TrainConfig(verbose=a.verbose, threads=min(2, max(1, a.threads)))
    if a.max_epochs:
        cfg.max_epochs = a.max_epochs
    if a.time_budget:
        cfg.time_budget_s = a.time_budget
    print(f"training {a.kind} on {len(splits['train'])} samples (val {len(splits['val'])}, "
          f"cal {len(splits['cal'])}, test {len(splits['test'])}), seed {a.seed}", flush=True)
    art = train_artifact(a.kind, ds, a.data, splits, seed=a.seed, split_seed=a.split_seed, cfg=cfg,
                         steady_state=not a.no_steady_state)
    wall = art.training["wall_s"]
    try:
        check_new_file(a.out, a.force)                 # still free after the training
        save_artifact(art, a.out)
    except OSError as e:
        return _err("sfc train", str(e) if isinstance(e, FileExistsError) or not e.strerror
                    else f"{a.out}: cannot write ({e.strerror})")
    m = art.metrics["test"]
    line = f"wrote {a.out}: test scaled MSE {m['mse_scaled_mean']:.4g}"
    if "coverage_pct_mean" in m:
        line += f", coverage {m['coverage_pct_mean']:.2f} %"
    print(line + f" ({wall:.1f} s)")
    return 0


def load_splits(data_path: str, split_seed: int):
    """(dataset, its train / val / cal / test splits) of an ``sfc generate`` file; ValueError /
    OSError name the file."""
    ds = load_dataset(data_path)
    return ds, make_splits(ds, DEFAULT_FRACTIONS, split_seed)


def train_artifact(kind: str, ds, data_path: str, splits, seed: int, split_seed: int, cfg=None,
                   steady_state: bool = True):
    """One surrogate ``kind`` trained on ``splits`` of ``ds`` (read from ``data_path``) with
    ``seed``: the artifact with its training wall time, test / validation metrics, the d90 interval
    widths at steady state (``steady_state``, not for nn) and the dataset's provenance -- what
    ``sfc train`` writes, for callers that train without the command line (case study 2's tasks)."""
    from .evaluate import one_step_metrics
    from .models import train
    t0 = time.perf_counter()
    art = train(kind, splits, seed=seed, cfg=cfg)
    art.training["wall_s"] = time.perf_counter() - t0
    art.metrics = {"test": one_step_metrics(art, splits["test"]),
                   "val": one_step_metrics(art, splits["val"])}
    if art.kind != "nn" and steady_state:
        from .evaluate import steady_state_widths
        sw = steady_state_widths({art.kind: art})
        art.metrics["steady_state_d90_width"] = {
            "q_ml_min": [20.0, 20.0, 600.0],
            "by_w_cryst": {str(w): {"width_m": r[art.kind], "simulator_d90_std_m":
                                    r["d90_std_sim_m"]} for w, r in sw.items()}}
    art.provenance = dataset_provenance(ds, data_path, split_seed, splits)
    return art


def dataset_provenance(ds, path, split_seed, splits) -> Dict:
    p = ds.provenance
    keep = {k: p.get(k) for k in ("generator", "seed", "n_traj", "samples_per_traj",
                                  "n_narx_samples", "git_commit", "git_dirty", "created_utc",
                                  "wall_s", "config", "plant_params") if k in p}
    return {"dataset_file": os.path.basename(path), "dataset_sha256": file_sha256(path),
            "dataset": keep, "split_seed": split_seed, "split_fractions": list(DEFAULT_FRACTIONS),
            "split_samples": {k: len(v) for k, v in splits.items()},
            "split_trajectories": {k: v.trajectories.tolist() for k, v in splits.items()}}


# ------------------------------------------------------------------------------------ evaluate
def _whole(ds) -> Split:
    from sfc_contract.narx import build_narx
    Xs, Ys, Ts = [], [], []
    for i in range(ds.n_traj):
        X, Y = build_narx(ds.y[i], ds.u[i])
        Xs.append(X)
        Ys.append(Y)
        Ts.append(np.full(X.shape[0], i))
    return Split(np.vstack(Xs), np.vstack(Ys), np.concatenate(Ts), np.arange(ds.n_traj))


def test_split_for(art, ds, data_path) -> (Split, str):
    """The artifact's own test split if ``data_path`` is its training dataset, else all of it."""
    prov = art.provenance or {}
    if prov.get("dataset_sha256") and prov["dataset_sha256"] == file_sha256(data_path):
        sp = make_splits(ds, prov.get("split_fractions", DEFAULT_FRACTIONS),
                         prov.get("split_seed", 0))
        return sp["test"], "test split of the training dataset"
    return _whole(ds), "whole dataset (not the training dataset: all of it is unseen)"


def evaluate_main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="sfc evaluate",
                                 description="Table 1 (ours vs paper), adaptivity, Figure 6 plot")
    ap.add_argument("--data", required=True, help="dataset .npz")
    ap.add_argument("--models-dir", default=DEFAULT_MODELS_DIR)
    ap.add_argument("--models", nargs="*", default=None, help="artifact files (default: "
                    "<models-dir>/{nn,cqr,bll}.json)")
    ap.add_argument("--plot", default=None, help="write a Figure-6-like PNG here")
    ap.add_argument("--traj", type=argtypes.int_in(0, 10**9), default=None, help="dataset trajectory for the plot")
    ap.add_argument("--steps", type=argtypes.count, default=150, help="free-run steps in the plot (150)")
    ap.add_argument("--json", default=None, help="also write the metrics as JSON")
    ap.add_argument("--no-steady-state", action="store_true",
                    help="skip the interval widths at steady state (w_cryst 0.001 vs 0.01)")
    ap.add_argument("--noise-floor", action="store_true",
                    help="also estimate the simulator's irreducible one-step noise (replicas)")
    ap.add_argument("--noise-floor-pairs", type=argtypes.count, default=8,
                    help="replica pairs (same inputs, other seeds) for --noise-floor (8)")
    ap.add_argument("--noise-floor-samples", type=argtypes.count, default=400,
                    help="samples of 50 s per replica for --noise-floor (400)")
    a = ap.parse_args(argv)
    from .evaluate import one_step_metrics, pick_test_trajectory, plot_free_run, table1
    paths = a.models or [os.path.join(a.models_dir, f"{k}.json") for k in KINDS]
    try:
        ds = load_dataset(a.data)
        arts = {}
        for p in paths:
            art = load_artifact(p)
            arts[art.kind] = art
    except ValueError as e:
        return _err("sfc evaluate", str(e))
    results, what = {}, {}
    test_traj = None
    y_all = np.concatenate([np.asarray(y) for y in ds.y], axis=0)
    y_range = (np.nanmin(y_all, axis=0), np.nanmax(y_all, axis=0))
    for k, art in arts.items():
        sp, what[k] = test_split_for(art, ds, a.data)
        results[k] = one_step_metrics(art, sp, y_range=y_range)
        test_traj = sp.trajectories if test_traj is None else test_traj
    print(table1(results))
    for k in arts:
        print(f"  {k}: evaluated on the {what[k]}")
    if not a.no_steady_state:
        from .evaluate import steady_state_widths
        sw = steady_state_widths(arts)
        print("Adaptivity at steady state, 20 / 20 / 600 mL/min (mean d90 interval width; "
              "simulator d90 std):")
        for w, row in sw.items():
            parts = ", ".join(f"{k.upper()} {v * 1e6:.1f} um" for k, v in row.items()
                              if k != "d90_std_sim_m")
            sd = row["d90_std_sim_m"] * 1e6
            print(f"  w_cryst {w:<6g}: {parts}  (simulator d90 std {sd:.1f} um)")
        results["steady_state_widths"] = {str(k): v for k, v in sw.items()}
    if a.noise_floor:
        from .evaluate import replica_noise_floor
        nf = replica_noise_floor(next(iter(arts.values())).y_std, n_pairs=a.noise_floor_pairs,
                                 T=a.noise_floor_samples)
        per = ", ".join(f"{k} {v:.3g}" for k, v in nf["noise_floor_scaled_per_output"].items())
        print(f"simulator noise floor (scaled Var(y|inputs) from {nf['n_pairs']} replica pairs "
              f"x {nf['T']} samples): mean {nf['noise_floor_scaled_mean']:.3g} ({per})")
        y_std = next(iter(arts.values())).y_std
        floor_std = np.array([nf["noise_floor_scaled_per_output"][n] for n in Y_NAMES])
        floor_mm = floor_std * (y_std / (y_range[1] - y_range[0])) ** 2
        nf["noise_floor_minmax_mean"] = float(floor_mm.mean())
        print(f"  the same floor min-max scaled to the dataset's output range: {floor_mm.mean():.3g} "
              "(no model can score below it on either scale)")
        results["noise_floor"] = nf
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(results, fh, indent=1)
    if a.plot:
        i = a.traj if a.traj is not None else pick_test_trajectory(ds, test_traj)
        if not 0 <= i < ds.n_traj:
            return _err("sfc evaluate", f"--traj {i} out of range (0..{ds.n_traj - 1})")
        plot_free_run(arts, ds.y[i], ds.u[i], a.plot, ds.t_s, n_steps=a.steps,
                      title=f"free-run (simulation mode), test trajectory {i} of "
                            f"{os.path.basename(a.data)}")
        print(f"wrote {a.plot} (trajectory {i})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(generate_main())
