"""Control figures of a recorded run (the experiment layer; sfc_bags.analyze draws the generic
per-topic ones).

``case_study.png`` -- the paper's case-study figure, for every bag with MPC diagnostics: on top the
measured outlet d90 with the soft limit and what the MPC predicted for it one step ahead (CQR / BLL:
the band between the scenarios' first-step predictions, with the nominal one; NN or the open loop:
the one prediction), fallback answers after the estimator's warm-up marked; below the applied flows
[mL/min]; at the bottom w_cryst.

What the diagnostics carry per step (``MpcDiagnostics``): ``predicted_d90_m`` = n_scenarios x horizon
row-major, the predicted d90 of y_{k+1} .. y_{k+N} per scenario (3 for cqr / bll, 1 for nn; the open
loop publishes its plan's remaining prediction, so its horizon shrinks by one per step), the limit
``d90_max_m``, the answer's ``fallback`` flag. The first-step prediction of the answer to step k is
drawn at t_k + one sample, the time of the measurement it predicts.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sfc_contract.narx import SAMPLE_TIME_S
from sfc_contract.topics import APPLIED_SETPOINT as APPLIED
from sfc_contract.topics import FEED, OUTLET, SETPOINT
from sfc_contract.topics import MPC_DIAGNOSTICS as DIAG
from sfc_contract.topics import NARX_STATE as NARX
from sfc_contract.units import M3S_PER_ML_MIN

#: the topics the figures are drawn from
FIGURE_TOPICS = (DIAG, OUTLET, APPLIED, SETPOINT, FEED, NARX)
CASE_STUDY_PNG = "case_study.png"


def _t_min(df) -> np.ndarray:
    col = "header_stamp" if "header_stamp" in df else "t_s"
    return df[col].to_numpy(dtype=float) / 60.0


def predicted_d90(diag) -> list:
    """Per diagnostics row the predicted d90 as an (n_scenarios, horizon) array (empty when the
    answer carries none); the table holds them expanded (``predicted_d90_m_<i>``, equal lengths) or
    as JSON text (lengths differ, e.g. the open loop's)."""
    n = diag["n_scenarios"].to_numpy(dtype=int)
    h = diag["horizon"].to_numpy(dtype=int)
    if "predicted_d90_m" in diag:
        raw = [json.loads(v) if isinstance(v, str) else (v if isinstance(v, (list, tuple)) else [])
               for v in diag["predicted_d90_m"]]
    else:
        cols = sorted((c for c in diag.columns if c.startswith("predicted_d90_m_")),
                      key=lambda c: int(c.rsplit("_", 1)[1]))
        raw = diag[cols].to_numpy(dtype=float).tolist() if cols else [[] for _ in range(len(diag))]
    out = []
    for vals, ni, hi in zip(raw, n, h):
        a = np.asarray(vals, dtype=float)
        out.append(a.reshape(ni, hi) if ni > 0 and hi > 0 and a.size == ni * hi else np.zeros((0, 0)))
    return out


def first_step_band(diag):
    """(lower, nominal, upper) of the first-step predicted d90 per diagnostics row [m] (NaN where
    the answer has no prediction); the nominal is the middle scenario."""
    rows = predicted_d90(diag)
    lo, mid, hi = (np.full(len(rows), np.nan) for _ in range(3))
    for i, a in enumerate(rows):
        if a.size:
            lo[i], mid[i], hi[i] = a[:, 0].min(), a[a.shape[0] // 2, 0], a[:, 0].max()
    return lo, mid, hi


def _sample_min(outlet) -> float:
    t = _t_min(outlet)
    return float(np.median(np.diff(t))) if t.size > 1 else SAMPLE_TIME_S / 60.0


def case_study_figure(tabs: dict, path) -> Path | None:
    """Draw ``path`` (PNG) from topic tables (sfc_bags.analyze.load_tables); None without MPC
    diagnostics or outlet measurements."""
    diag, outlet = tabs.get(DIAG), tabs.get(OUTLET)
    if diag is None or diag.empty or outlet is None or outlet.empty:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kind = str(diag["model_kind"].iloc[-1]).upper() if "model_kind" in diag else "MPC"
    open_loop = "status" in diag and (diag["status"] == "open_loop").any()
    lim = float(np.nanmax(diag["d90_max_m"])) if "d90_max_m" in diag else float("nan")
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(9, 8), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 2, 1]})
    t_out = _t_min(outlet)
    a1.plot(t_out, outlet["d90_m"] * 1e6, color="k", lw=1.1, label="d90 measured")
    if np.isfinite(lim):
        a1.axhline(lim * 1e6, color="r", ls="--", lw=1, label=f"limit {lim * 1e6:.0f} um")
    lo, mid, hi = first_step_band(diag)
    t_pred = _t_min(diag) + _sample_min(outlet)
    n_sc = int(np.nanmax(diag["n_scenarios"])) if len(diag) else 1
    what = f"{kind} open-loop plan" if open_loop else kind
    if n_sc > 1:
        a1.fill_between(t_pred, lo * 1e6, hi * 1e6, step="mid", color="tab:blue", alpha=0.25,
                        label=f"{what} predicted band ({n_sc} scenarios, next step)")
        a1.plot(t_pred, mid * 1e6, color="tab:blue", lw=0.9, label=f"{what} nominal prediction")
    else:
        a1.plot(t_pred, mid * 1e6, color="tab:blue", lw=0.9, label=f"{what} predicted (next step)")
    fb = diag["fallback"].to_numpy(dtype=bool).copy() if "fallback" in diag else np.zeros(len(diag), bool)
    narx = tabs.get(NARX)
    if narx is not None and not narx.empty and narx["valid"].astype(bool).any():
        first_valid = int(narx.loc[narx["valid"].astype(bool), "step"].min())
        fb &= diag["step"].to_numpy(dtype=int) >= first_valid          # not the estimator's warm-up
    if fb.any():
        d90_at = dict(zip(outlet["step"].astype(int), outlet["d90_m"]))
        ys = [d90_at.get(int(s), np.nan) * 1e6 for s in diag["step"][fb]]
        a1.plot(_t_min(diag)[fb], ys, "x", color="tab:orange", ms=5, label="fallback answer")
    a1.set_ylabel("d90 [um]")
    a1.legend(fontsize=7, loc="best")
    a1.grid(alpha=0.3)
    a1.set_title(f"{what}: measured d90, limit and predicted d90; flows; w_cryst")

    flows = tabs.get(APPLIED)
    if flows is None or flows.empty:
        flows = tabs.get(SETPOINT)
    if flows is not None and not flows.empty:
        tf = _t_min(flows)
        a2.step(tf, flows["q_pm_m3s"] / M3S_PER_ML_MIN, where="post", label="Q_PM")
        a2.step(tf, flows["q_air_m3s"] / M3S_PER_ML_MIN, where="post", label="Q_air")
        a2.set_ylabel("Q_PM, Q_air [mL/min]")
        b2 = a2.twinx()
        b2.step(tf, flows["q_tm_m3s"] / M3S_PER_ML_MIN, where="post", color="tab:green", label="Q_TM")
        b2.set_ylabel("Q_TM [mL/min]")
        h1, l1 = a2.get_legend_handles_labels()
        h2, l2 = b2.get_legend_handles_labels()
        a2.legend(h1 + h2, l1 + l2, fontsize=7, loc="best")
    a2.grid(alpha=0.3)

    feed = tabs.get(FEED)
    if feed is not None and not feed.empty:
        tw = np.append(_t_min(feed), max(_t_min(feed)[-1], t_out[-1]))
        a3.step(tw, np.append(feed["w_cryst"], feed["w_cryst"].iloc[-1]), where="post", color="tab:purple")
    elif narx is not None and not narx.empty and "w_cryst" in narx:
        a3.step(_t_min(narx), narx["w_cryst"], where="post", color="tab:purple")
    a3.set_ylabel("w_cryst [-]")
    a3.set_xlabel("simulated time [min]")
    a3.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def bag_figures(bag, out_dir, keyring_file: str = "") -> list[Path]:
    """The control figures of a bag into ``<out_dir>/figures/`` (none without MPC diagnostics);
    ``keyring_file``: drawn from the authenticated samples only (sfc_experiments.authenticated)."""
    from sfc_bags.analyze import load_tables
    from sfc_experiments.authenticated import bag_filter

    tabs = load_tables(bag, only=FIGURE_TOPICS, keep=bag_filter(keyring_file))
    made = case_study_figure(tabs, Path(out_dir) / "figures" / CASE_STUDY_PNG)
    return [made] if made is not None else []
