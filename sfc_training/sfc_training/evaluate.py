"""Evaluation of trained surrogates: the paper's Table 1, adaptivity, free-run (Figure 6) plots.

torch-free: works on artifacts (numpy forward pass).
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional, Sequence

import numpy as np

from sfc_contract.narx import LAG, SAMPLE_TIME_S, build_narx, shift_regressor
from sfc_contract.narx import OUTPUT_NAMES as Y_NAMES
from sfc_contract.units import M3S_PER_ML_MIN
from sfc_mpc_node.surrogate.artifact import KINDS, SurrogateArtifact

from .data import Split, TrajectoryDataset

PAPER_TABLE1 = {"nn": {"mse": 1.69e-3, "coverage": None},
                "cqr": {"mse": 7.40e-4, "coverage": 95.08},
                "bll": {"mse": 9.10e-4, "coverage": 96.01}}
W_LOW = 0.003
W_HIGH = 0.007
D90 = Y_NAMES.index("d90_m")


def one_step_metrics(art: SurrogateArtifact, split: Split, y_range=None) -> Dict:
    """Scaled one-step MSE (artifact's y scaler), coverage and interval widths on a split.

    With ``y_range = (y_min, y_max)`` (per output) the MSE is also given with min-max scaling to
    that range (``mse_minmax_*``): the scaling the paper's Table 1 figures are consistent with.
    """
    p = art.predict_numpy(split.X)
    Ys = (split.Y - art.y_mean) / art.y_std
    Ms = (p["mean"] - art.y_mean) / art.y_std
    mse = ((Ms - Ys) ** 2).mean(axis=0)
    out = {"n_samples": int(len(split)), "mse_scaled_mean": float(mse.mean()),
           "mse_scaled_per_output": dict(zip(Y_NAMES, mse.tolist()))}
    if y_range is not None:
        span = np.asarray(y_range[1], dtype=float) - np.asarray(y_range[0], dtype=float)
        if span.shape != (len(Y_NAMES),) or not np.all(span > 0):
            raise ValueError(f"y_range must give {len(Y_NAMES)} outputs with max > min")
        mm = (((p["mean"] - split.Y) / span) ** 2).mean(axis=0)
        out["mse_minmax_mean"] = float(mm.mean())
        out["mse_minmax_per_output"] = dict(zip(Y_NAMES, mm.tolist()))
    if "lower" in p:
        inside = (split.Y >= p["lower"]) & (split.Y <= p["upper"])
        cov = inside.mean(axis=0) * 100.0
        out["coverage_pct_mean"] = float(cov.mean())
        out["coverage_pct_per_output"] = dict(zip(Y_NAMES, cov.tolist()))
        width = p["upper"] - p["lower"]
        w = split.w
        lo_mask, hi_mask = w < W_LOW, w > W_HIGH
        ad = {"w_low_threshold": W_LOW, "w_high_threshold": W_HIGH,
              "n_low": int(lo_mask.sum()), "n_high": int(hi_mask.sum())}
        if lo_mask.any() and hi_mask.any():
            wl = float(width[lo_mask, D90].mean())
            wh = float(width[hi_mask, D90].mean())
            ad.update(d90_width_low_w_m=wl, d90_width_high_w_m=wh, d90_width_ratio=wl / wh)
            # also the empirical spread of the truth around the mean, for comparison
            r = split.Y[:, D90] - p["mean"][:, D90]
            ad.update(d90_resid_std_low_w_m=float(r[lo_mask].std()),
                      d90_resid_std_high_w_m=float(r[hi_mask].std()))
        out["adaptivity"] = ad
    return out


def table1(results: Dict[str, Dict]) -> str:
    """Side-by-side text table: ours vs the paper (results: kind -> one_step_metrics)."""
    kinds = [k for k in KINDS if k in results]
    lines = ["Table 1 -- one-step prediction on unseen test data (scaled MSE averaged over the "
             "6 outputs: standardised, and min-max scaled to the dataset's output range; interval "
             "coverage averaged over outputs)", ""]
    hdr = f"{'':24s}" + "".join(f"{k.upper():>14s}" for k in kinds)
    lines.append(hdr)
    lines.append("-" * len(hdr))

    def row(label, vals):
        lines.append(f"{label:24s}" + "".join(f"{v:>14s}" for v in vals))

    row("MSE [-] (paper)", [f"{PAPER_TABLE1[k]['mse']:.3g}" for k in kinds])
    row("MSE [-] (ours)", [f"{results[k]['mse_scaled_mean']:.3g}" for k in kinds])
    row("MSE ours / paper", [f"{results[k]['mse_scaled_mean'] / PAPER_TABLE1[k]['mse']:.2f}"
                             for k in kinds])

    def part(k, names):
        per = results[k]["mse_scaled_per_output"]
        return f"{np.mean([per[n] for n in names]):.3g}"

    row("  mean of T_PM,T_TM,c", [part(k, Y_NAMES[:3]) for k in kinds])
    row("  mean of d10,d50,d90", [part(k, Y_NAMES[3:]) for k in kinds])
    if all("mse_minmax_mean" in results[k] for k in kinds):
        row("MSE, min-max scaled", [f"{results[k]['mse_minmax_mean']:.3g}" for k in kinds])
        row("  min-max ours / paper", [f"{results[k]['mse_minmax_mean'] / PAPER_TABLE1[k]['mse']:.2f}"
                                       for k in kinds])

    def cov(k, src):
        if src == "paper":
            c = PAPER_TABLE1[k]["coverage"]
        else:
            c = results[k].get("coverage_pct_mean")
        return "-" if c is None else f"{c:.2f}"

    row("Coverage [%] (paper)", [cov(k, "paper") for k in kinds])
    row("Coverage [%] (ours)", [cov(k, "ours") for k in kinds])
    lines.append("")
    any_ad = False
    for k in kinds:
        ad = results[k].get("adaptivity", {})
        if "d90_width_ratio" in ad:
            if not any_ad:
                lines.append(f"Adaptivity: mean d90 interval width at w_cryst < {W_LOW} vs "
                             f"> {W_HIGH} (test split)")
                any_ad = True
            lines.append(f"  {k.upper():4s} {ad['d90_width_low_w_m'] * 1e6:8.2f} um vs "
                         f"{ad['d90_width_high_w_m'] * 1e6:8.2f} um  (ratio "
                         f"{ad['d90_width_ratio']:.2f}; residual std "
                         f"{ad['d90_resid_std_low_w_m'] * 1e6:.2f} vs "
                         f"{ad['d90_resid_std_high_w_m'] * 1e6:.2f} um)")
    n = [results[k]["n_samples"] for k in kinds]
    lines.append(f"test samples: {n[0]}")
    return "\n".join(lines)


def free_run(art: SurrogateArtifact, Y: np.ndarray, U: np.ndarray) -> Dict[str, np.ndarray]:
    """Simulation mode over one trajectory: start from the true first regressor, then feed back
    the mean prediction; intervals are the one-step intervals around the fed-back state.
    Returns arrays (T-LAG, 6) aligned with ``truth`` = Y[LAG:]."""
    X, Yt = build_narx(Y, U)
    x = X[0].copy()
    keys = None
    rows: Dict[str, List[np.ndarray]] = {}
    for k in range(X.shape[0]):
        p = art.predict_numpy(x)
        if keys is None:
            keys = list(p)
            rows = {kk: [] for kk in keys}
        for kk in keys:
            rows[kk].append(p[kk])
        if k + 1 < X.shape[0]:
            u_next = U[LAG + k]
            x = shift_regressor(x, p["mean"], u_next)
    out = {kk: np.array(v) for kk, v in rows.items()}
    out["truth"] = Yt
    return out


def plot_free_run(arts: Dict[str, SurrogateArtifact], Y: np.ndarray, U: np.ndarray,
                  path: str, t_s: Optional[np.ndarray] = None, title: str = "",
                  n_steps: Optional[int] = 150) -> str:
    """PNG like the paper's Figure 6: rows c and d90, one column per model; the free run covers
    the first ``n_steps`` predictions of the trajectory (None: all of it)."""
    if n_steps is not None:
        Y, U = Y[:LAG + n_steps], U[:LAG + n_steps]
        t_s = None if t_s is None else np.asarray(t_s)[:LAG + n_steps]
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in KINDS if k in arts]
    rows = [("c_pm_kgkg", 1.0, "c [kg/kg]"), ("d90_m", 1e6, "d90 [um]")]
    fig, axes = plt.subplots(len(rows), len(kinds), figsize=(4.2 * len(kinds), 5.6),
                             sharex=True, squeeze=False)
    n = Y.shape[0] - LAG
    t = (np.arange(n) + LAG) * SAMPLE_TIME_S / 60.0 if t_s is None else np.asarray(t_s)[LAG:] / 60.0
    for c, k in enumerate(kinds):
        fr = free_run(arts[k], Y, U)
        for r, (name, sc, label) in enumerate(rows):
            j = Y_NAMES.index(name)
            ax = axes[r, c]
            ax.plot(t, fr["truth"][:, j] * sc, color="tab:blue", lw=1.2, label="simulator")
            ax.plot(t, fr["mean"][:, j] * sc, "--", color="tab:green", lw=1.2,
                    label="surrogate mean")
            if "lower" in fr:
                ax.fill_between(t, fr["lower"][:, j] * sc, fr["upper"][:, j] * sc,
                                color="tab:green", alpha=0.25, lw=0, label="interval")
            if r == 0:
                ax.set_title(k.upper())
            if c == 0:
                ax.set_ylabel(label)
            if r == len(rows) - 1:
                ax.set_xlabel("time [min]")
            ax.grid(alpha=0.3)
    axes[0, -1].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def pick_test_trajectory(ds: TrajectoryDataset, test_traj: Sequence[int]) -> int:
    """The test trajectory whose w_cryst covers the widest range (shows adaptivity best)."""
    best, best_span = int(test_traj[0]), -1.0
    for i in test_traj:
        w = ds.u[i, :, 3]
        span = float(w.max() - w.min())
        if span > best_span:
            best, best_span = int(i), span
    return best


def replica_noise_floor(y_std: np.ndarray, n_pairs: int = 2, T: int = 200, seed: int = 424242
                        ) -> Dict:
    """Irreducible one-step noise of the simulator, in the models' scaled units.

    Runs ``n_pairs`` pairs of open-loop trajectories with identical random inputs and different
    plant seeds; 0.5 E[(y_a - y_b)^2] / y_std^2 estimates Var(y | inputs) per output, a lower bound
    (up to what the lagged outputs reveal) for any model's scaled one-step MSE."""
    from .datagen import simulate_trajectory
    d2 = []
    for p in range(n_pairs):
        a = simulate_trajectory(seed + 2 * p, T, input_seed=seed + 1000 + p)["y"]
        b = simulate_trajectory(seed + 2 * p + 1, T, input_seed=seed + 1000 + p)["y"]
        d2.append((a - b) ** 2)
    v = 0.5 * np.vstack(d2).mean(axis=0) / np.asarray(y_std) ** 2
    return {"noise_floor_scaled_per_output": dict(zip(Y_NAMES, v.tolist())),
            "noise_floor_scaled_mean": float(v.mean()), "n_pairs": n_pairs, "T": T,
            "seed": seed}


def steady_state_widths(arts: Dict[str, SurrogateArtifact], q_ml_min=(20.0, 20.0, 600.0),
                        ws=(0.001, 0.01), n: int = 40, seed: int = 31337) -> Dict:
    """The paper's adaptivity finding at fixed operating points: for each w_cryst in ``ws`` the
    simulator is brought to steady state at Q_PM / Q_air / Q_TM = ``q_ml_min`` (mL/min), run for
    ``n`` more samples, and each model's one-step d90 interval is evaluated on the real
    regressors.  Returns {w: {"d90_std_sim_m", kind: mean width [m]}}."""
    from sfc_plant.sim import PlantInputs, Simulator
    q_pm, q_air, q_tm = (v * M3S_PER_ML_MIN for v in q_ml_min)
    out = {}
    for w in ws:
        sim = Simulator(seed=seed)
        u = PlantInputs(q_pm_m3s=q_pm, q_air_m3s=q_air, q_tm_m3s=q_tm, w_cryst=w)
        sim.run_to_steady_state(u)
        Y = np.array([sim.outlet().y()] + [sim.advance(u, SAMPLE_TIME_S).y() for _ in range(n + LAG)])
        U = np.tile([q_pm, q_tm, q_air, w], (Y.shape[0], 1))
        X, Yt = build_narx(Y, U)
        row = {"d90_std_sim_m": float(Yt[:, D90].std())}
        for k, art in arts.items():
            p = art.predict_numpy(X)
            if "lower" in p:
                row[k] = float((p["upper"][:, D90] - p["lower"][:, D90]).mean())
        out[float(w)] = row
    return out
