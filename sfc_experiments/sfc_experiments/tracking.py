"""The paper's third experiment, open- vs closed-loop tracking of d50 under a measured disturbance:
its KPIs and figure (``sfc sweep --scenario tracking --compare-open-loop`` runs it, sfc_cli.tracking).

Both controllers run the same scenario (default ``tracking``: NN surrogate, d50 target 500 um,
w_cryst changing along the run) through the real node graph, each recorded to its own bag: the
open loop (``open_loop_node``: the MPC problem solved once at the first valid state over all the
control steps, w_cryst held at the value measured then, the plan applied blindly) and the closed
loop (``mpc_node``: the same objective, weights and constraints, re-solved every step). From the
bags:

* the d50 tracking error over the counted control steps (the KPIs' warm-up rule: the answers
  before the estimator's first valid NARX state are not counted): RMSE and mean absolute error of
  the measured outlet d50 against the target [um], per run, with the plant seed
  (:func:`tracking_errors`);
* ``tracking.png``: d50 with its target and w_cryst (second axis) on top, the three applied flows
  [mL/min] below; open loop left, closed loop right (:func:`comparison_figure`);
* the table of the runs (:func:`format_comparison`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sfc_contract.topics import APPLIED_SETPOINT as APPLIED
from sfc_contract.topics import FEED, OUTLET, SETPOINT
from sfc_contract.topics import MPC_DIAGNOSTICS as DIAG
from sfc_contract.topics import NARX_STATE as NARX

TRACKING_TOPICS = (DIAG, OUTLET, NARX, FEED, APPLIED, SETPOINT)
LABELS = {"open_loop": "open loop (solved once, applied blindly)", "closed_loop": "closed loop (MPC every step)"}


def d50_target_of(scenario) -> float:
    """The scenario's d50 target [m] (its mpc mapping, else MpcConfig's default)."""
    from sfc_mpc_node.mpc import MpcConfig

    return float(scenario.mpc_parameters().get("d50_target_m", MpcConfig().d50_target_m))


def tracking_errors(tabs: dict, target_m: float) -> dict:
    """d50 tracking error of a run from its topic tables: the measured outlet d50 at the steps of
    the counted MPC answers (warm-up as in sfc_experiments.kpi) against ``target_m``."""
    from sfc_experiments.kpi import _state_valid

    diag, outlet = tabs.get(DIAG), tabs.get(OUTLET)
    if diag is None or diag.empty or outlet is None or outlet.empty:
        raise RuntimeError(f"no {DIAG} or {OUTLET} in the run: no tracking error")
    valid = _state_valid(diag, tabs.get(NARX))
    warmup = 0 if valid is None else (int(np.argmax(valid)) if valid.any() else len(diag))
    steps = set(int(s) for s in diag["step"].iloc[warmup:])
    sel = outlet[outlet["step"].isin(steps)].drop_duplicates("step", keep="last")
    d50 = sel["d50_m"].to_numpy(dtype=float)
    err = d50[np.isfinite(d50)] - target_m
    if not err.size:
        raise RuntimeError("no measured d50 at the counted control steps")
    return {"d50_target_m": float(target_m), "steps": int(err.size), "warmup_steps": warmup,
            "d50_rmse_um": float(np.sqrt(np.mean(err ** 2)) * 1e6),
            "d50_mean_abs_um": float(np.mean(np.abs(err)) * 1e6),
            "d50_mean_um": float(np.mean(d50[np.isfinite(d50)]) * 1e6)}


def _t_min(df) -> np.ndarray:
    col = "header_stamp" if "header_stamp" in df else "t_s"
    return df[col].to_numpy(dtype=float) / 60.0


def comparison_figure(runs: dict, target_m: float, path) -> Path:
    """``runs``: label ("open_loop", "closed_loop") -> (tables, errors). Two columns, one per run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sfc_contract.units import M3S_PER_ML_MIN

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    labels = [k for k in ("open_loop", "closed_loop") if k in runs]
    fig, axes = plt.subplots(2, len(labels), figsize=(6.5 * len(labels), 7), sharex="col", squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2]})
    d50_all = []
    for col, label in enumerate(labels):
        tabs, err = runs[label]
        top, bottom = axes[0, col], axes[1, col]
        outlet = tabs[OUTLET]
        t = _t_min(outlet)
        d50 = outlet["d50_m"].to_numpy(dtype=float) * 1e6
        d50_all.append(d50[np.isfinite(d50)])
        top.plot(t, d50, color="k", lw=1.1, label="d50 measured")
        top.axhline(target_m * 1e6, color="r", ls="--", lw=1, label=f"target {target_m * 1e6:.0f} um")
        top.set_ylabel("d50 [um]")
        top.set_title(f"{LABELS.get(label, label)}\nd50 RMSE {err['d50_rmse_um']:.1f} um, mean abs "
                      f"{err['d50_mean_abs_um']:.1f} um over {err['steps']} steps", fontsize=10)
        top.grid(alpha=0.3)
        tw = top.twinx()
        feed = tabs.get(FEED)
        if feed is not None and not feed.empty:
            tf = np.append(_t_min(feed), max(_t_min(feed)[-1], t[-1]))
            tw.step(tf, np.append(feed["w_cryst"], feed["w_cryst"].iloc[-1]), where="post", color="tab:purple",
                    lw=1, alpha=0.8, label="w_cryst")
        tw.set_ylabel("w_cryst [-]", color="tab:purple")
        h1, l1 = top.get_legend_handles_labels()
        h2, l2 = tw.get_legend_handles_labels()
        top.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower right")
        flows = tabs.get(APPLIED)
        if flows is None or flows.empty:
            flows = tabs.get(SETPOINT)
        if flows is not None and not flows.empty:
            tq = _t_min(flows)
            # Q_TM first, wide and dashed: at the window's ends it meets Q_PM (both 50 mL/min)
            for name, lab, style in (("q_tm_m3s", "Q_TM", dict(color="tab:green", lw=2.2, ls="--", alpha=0.7)),
                                     ("q_pm_m3s", "Q_PM", dict(color="tab:blue", lw=1.2)),
                                     ("q_air_m3s", "Q_air", dict(color="tab:orange", lw=1.2))):
                bottom.step(tq, flows[name] / M3S_PER_ML_MIN, where="post", label=lab, **style)
        bottom.set_yscale("log")
        bottom.set_ylabel("applied flow [mL/min]")
        bottom.set_xlabel("simulated time [min]")
        bottom.legend(fontsize=7, loc="best")
        bottom.grid(alpha=0.3, which="both")
    if d50_all:
        both = np.concatenate(d50_all)
        lo, hi = min(both.min(), target_m * 1e6), max(both.max(), target_m * 1e6)
        for col in range(len(labels)):
            axes[0, col].set_ylim(lo - 20, hi + 20)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_comparison(rows: list) -> str:
    """rows: dicts with controller, seed, errors, wall_s."""
    head = f"{'controller':<40}{'seed':>6}{'d50 RMSE':>12}{'mean |err|':>12}{'mean d50':>11}{'steps':>7}{'wall':>8}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{LABELS.get(r['controller'], r['controller']):<40}{r['seed']:>6}"
                     f"{r['d50_rmse_um']:>9.1f} um{r['d50_mean_abs_um']:>9.1f} um{r['d50_mean_um']:>8.0f} um"
                     f"{r['steps']:>7}{r['wall_s']:>7.0f}s")
    return "\n".join(lines)
