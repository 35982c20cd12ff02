"""Closed-loop KPIs of a recorded run, and the paper's Table 2 side by side (the experiment layer).

The KPIs come from three topics of the bag (tables of ``sfc_bags.analyze.load_tables``):
``/sfc/mpc/diagnostics`` (one message per MPC answer), ``/sfc/plant/outlet`` (the measured d90) and
``/sfc/estimator/narx_state`` (its ``valid`` flag).

* Warm-up: the MPC answers before the estimator's first valid NARX state (the estimator filling its
  lag-4 history) are not counted. From the first answer to a valid state on, every answer counts,
  converged or failed, fallback or not; ``invalid_state_steps`` counts the answers after the warm-up
  to a state that was not valid (a rejected measurement or a lost sample mid-run). A bag without
  NARX states has no warm-up: every answer counts (``warmup_source`` "none" instead of "estimator").
* ``violation_share``: share of the counted steps whose measured outlet d90 exceeds the limit (the
  diagnostics' ``d90_max_m``); ``avg_relative_violation``: mean of max(0, d90 - lim) / lim over them.
* ``avg_stage_cost`` (the MPC's economic stage cost), ``solve_time_mean_s`` / ``solve_time_max_s``
  (wall time), ``failed_solves`` (not converged), ``fallbacks`` (fallback setpoint published).
* Where the applied flows came from (``/sfc/plant/applied_setpoint``, what the plant really applied):
  ``applied_mpc_share``, ``applied_fallback_share``, ``applied_hold_share`` (``held``: the plant kept
  the previous setpoint, a lockstep miss) and ``applied_other_share`` (anything else: a manual or
  unknown source) over the control steps (the applied steps from the first counted MPC answer on);
  ``applied_hold_steps`` / ``applied_other_steps`` count them over the whole run, warm-up included
  (what the run's verdict checks, sfc_experiments.verdict; ``sfc run`` exits 3 on them).
* ``deadline_passed_steps``: MPC answers that were fallbacks because the wall-clock ``deadline_s``
  passed (their ``fallback_reason`` starts with one of :data:`DEADLINE_REASONS`), over the whole run.
* ``solver_used``: how many answers each NLP solver gave (the diagnostics' ``solver_used``; absent in
  bags from before the field); ``solver_fallbacks``: the answers by ipopt while the run asked for
  sqp (:data:`SOLVER_FALLBACK`), when the requested solver is known.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np

from sfc_contract import topics
from sfc_contract.controller import BUSY, LATE

DIAG = topics.MPC_DIAGNOSTICS
OUTLET = topics.OUTLET
NARX = topics.NARX_STATE
APPLIED = topics.APPLIED_SETPOINT
#: the topics the KPIs are computed from
KPI_TOPICS = (DIAG, OUTLET, NARX, APPLIED)
#: applied setpoint categories: what the plant applied at a step came from
APPLIED_CATEGORIES = ("mpc", "fallback", "hold", "other")

# Johnson et al., Table 2 (case study 1, large training set). Cost is the paper's scaled economic cost
# per step, without soft-constraint and move penalties; its scaling is not given, so ours (the SI
# weights of the MPC's stage cost, sfc_mpc_node.mpc.config gamma_d50 / gamma_mpm / gamma_mtm) is
# printed beside it, not compared with it.
PAPER_TABLE2 = {
    "nn": {"violation_share": 0.31, "avg_relative_violation": 0.037, "avg_stage_cost": -5.28,
           "solve_time_mean_s": 2.1},
    "cqr": {"violation_share": 0.08, "avg_relative_violation": 0.010, "avg_stage_cost": -4.25,
            "solve_time_mean_s": 3.8},
    "bll": {"violation_share": 0.32, "avg_relative_violation": 0.024, "avg_stage_cost": -4.88,
            "solve_time_mean_s": 3.8},
}


def _nanmean(values: np.ndarray) -> float:
    """The mean of the values that are not NaN; NaN (without numpy's warning) when none are."""
    values = values[~np.isnan(values)]
    return float(np.mean(values)) if values.size else float("nan")

def _d90_limit(diag) -> float:
    from sfc_bags.analyze import D90_LIMIT_DEFAULT_M

    if "d90_max_m" in diag:
        lims = diag["d90_max_m"].to_numpy(dtype=float)
        if np.isfinite(lims).any() and float(np.nanmax(lims)) > 0:
            return float(np.nanmax(lims))
    return D90_LIMIT_DEFAULT_M


def _state_valid(diag, narx):
    """Per diagnostics row: was the NARX state of its step valid? None without NARX states."""
    if narx is None or narx.empty:
        return None
    last = narx.drop_duplicates("step", keep="last")
    by_step = dict(zip(last["step"].astype(int), last["valid"].astype(bool)))
    return np.array([bool(by_step.get(int(s), False)) for s in diag["step"]], dtype=bool)


def applied_category(source: str, held: bool) -> str:
    """mpc | fallback | hold | other for one applied setpoint."""
    if held:
        return "hold"
    return source if source in ("mpc", "fallback") else "other"


def applied_kpis(applied, first_step: int) -> dict:
    """Shares of the applied setpoints by category over the steps >= ``first_step`` and counts of
    holds and others over the whole run; {} without an applied-setpoint table."""
    if applied is None or applied.empty or "step" not in applied:
        return {}
    last = applied.drop_duplicates("step", keep="last")
    held = last["held"].astype(bool).to_numpy() if "held" in last else np.zeros(len(last), dtype=bool)
    cats = np.array([applied_category(str(src), h) for src, h in zip(last["source"], held)], dtype=object)
    control = last["step"].to_numpy(dtype=np.int64) >= int(first_step)
    n = int(control.sum())
    out = {"applied_steps": n, "applied_held_known": "held" in last}   # bags before the held flag: False
    for c in APPLIED_CATEGORIES:
        out[f"applied_{c}_share"] = float(np.mean(cats[control] == c)) if n else float("nan")
    out["applied_hold_steps"] = int((cats == "hold").sum())
    out["applied_other_steps"] = int((cats == "other").sum())
    return out


#: how the MPC's fallback_reason of an answer whose deadline passed starts: the controller's own
#: check after the solve (sfc_mpc_node.mpc.controller: "deadline exceeded: <t> s > <deadline> s") and
#: Ipopt stopped by its max_wall_time, which is the same deadline_s ("solver failed: <status>")
#: and a user's controller whose compute() passed compute_deadline_s (sfc_contract.controller.LATE,
#: BUSY: sfc_ros.controller), so that the verdict treats every controller's late answers alike
DEADLINE_REASONS = ("deadline exceeded", "solver failed: Maximum_WallTime_Exceeded", LATE, BUSY)
#: (requested solver, the solver that answered instead): a solver fallback
SOLVER_FALLBACK = ("sqp", "ipopt")


def solver_kpis(diag, requested_solver: Optional[str] = None) -> dict:
    """``deadline_passed_steps``, and with the diagnostics' ``solver_used`` field the answers per
    solver and (``requested_solver`` known) ``solver_fallbacks``; see the module docstring."""
    out = {"deadline_passed_steps": 0}
    if "fallback_reason" in diag:
        out["deadline_passed_steps"] = int(diag["fallback_reason"].astype(str).str.startswith(DEADLINE_REASONS).sum())
    used = diag["solver_used"].astype(str) if "solver_used" in diag else None
    if used is not None and (used != "").any():        # '' : a writer that does not fill the field
        out["solver_used"] = {str(k): int(n) for k, n in sorted(used[used != ""].value_counts().items())}
        if requested_solver is not None:
            out["solver_requested"] = requested_solver
            out["solver_fallbacks"] = int((used == SOLVER_FALLBACK[1]).sum()) \
                if requested_solver == SOLVER_FALLBACK[0] else 0
    return out


def control_kpis(tabs: dict, requested_solver: Optional[str] = None) -> dict:
    """The KPIs (see the module docstring) from topic tables; {} without MPC diagnostics.
    ``requested_solver``: the MPC's ``solver`` parameter of the run (for ``solver_fallbacks``)."""
    diag = tabs.get(DIAG)
    if diag is None or diag.empty:
        return {}
    solver = solver_kpis(diag, requested_solver)
    lim = _d90_limit(diag)
    valid = _state_valid(diag, tabs.get(NARX))
    if valid is None:
        warmup, source = 0, "none"
    else:
        warmup = int(np.argmax(valid)) if valid.any() else len(diag)
        source = "estimator"
    counted = diag.iloc[warmup:]
    unauth = _unauthenticated_steps(diag)
    if counted.empty:
        return {"steps": 0, "warmup_steps": warmup, "warmup_source": source, "d90_limit_m": lim,
                "unauthenticated_input_steps": unauth, **solver,
                **applied_kpis(tabs.get(APPLIED), np.iinfo(np.int64).max)}
    outlet = tabs.get(OUTLET)
    d90 = np.array([])
    if outlet is not None and not outlet.empty:
        sel = outlet[outlet["step"].isin(set(int(s) for s in counted["step"]))]
        if sel.empty:
            sel = outlet
        d90 = sel.drop_duplicates("step", keep="last")["d90_m"].to_numpy(dtype=float)
    viol = np.maximum(0.0, d90 - lim) / lim if d90.size else np.array([np.nan])
    st = counted["solve_time_s"].to_numpy(dtype=float)
    return {
        "steps": int(len(counted)),
        "d90_limit_m": lim,
        "violation_share": float(np.mean(d90 > lim)) if d90.size else float("nan"),
        "avg_relative_violation": float(np.mean(viol)),
        "warmup_steps": warmup,
        "warmup_source": source,
        "invalid_state_steps": 0 if valid is None else int((~valid[warmup:]).sum()),
        "avg_stage_cost": _nanmean(counted["stage_cost"].to_numpy(dtype=float)),
        "solve_time_mean_s": float(np.mean(st)),
        "solve_time_max_s": float(np.max(st)),
        "failed_solves": int((~counted["success"].astype(bool)).sum()),
        "fallbacks": int(counted["fallback"].astype(bool).sum()),
        "unauthenticated_input_steps": unauth,
        **solver,
        **applied_kpis(tabs.get(APPLIED), int(counted["step"].iloc[0])),
    }


def _unauthenticated_steps(diag) -> int:
    """Steps the MPC answered with its fallback because no authenticated NARX state came for them
    (only forged / replayed ones: sfc_contract.loop_auth.NO_AUTHENTICATED_STATE), warm-up included."""
    from sfc_contract.loop_auth import NO_AUTHENTICATED_STATE

    if "fallback_reason" not in diag:
        return 0
    return int(diag["fallback_reason"].astype(str).str.startswith(NO_AUTHENTICATED_STATE).sum())


def bag_kpis(bag, keyring_file: str = "", requested_solver: Optional[str] = None) -> dict:
    """The KPIs of a bag ({} without MPC diagnostics). With ``keyring_file`` (the run's
    recorder.keyring) only the samples that verify count (sfc_experiments.authenticated: a rogue's forged
    outlet or diagnostics in the bag change no KPI) and the KPIs say so: ``authenticated_samples``
    True, ``refused_samples`` / ``refused_by_topic`` what was left out. Raises
    sfc_bags.reader.BagError, sfc_contract.loop_auth.KeyFileError."""
    from sfc_bags.analyze import load_tables
    from sfc_experiments.authenticated import bag_filter

    keep = bag_filter(keyring_file)
    kpis = control_kpis(load_tables(bag, only=KPI_TOPICS, keep=keep), requested_solver)
    if kpis and keep is not None:
        kpis.update(authenticated_samples=True, refused_samples=int(sum(keep.refused.values())),
                    refused_by_topic=dict(sorted(keep.refused.items())))
    return kpis


def summary_lines(kpis: dict) -> list[str]:
    """The KPI block ``sfc analyze`` prints under the bag summary."""
    if not kpis:
        return []
    k = kpis
    if k.get("steps", 0) == 0:
        return [f"control KPIs: the MPC never answered a valid NARX state "
                f"({k.get('warmup_steps', 0)} warm-up steps)"]
    out = [f"control KPIs over {k['steps']} MPC steps after {k.get('warmup_steps', 0)} "
           f"warm-up steps (d90 limit {k['d90_limit_m'] * 1e6:.0f} um):",
           f"  share of steps violating d90:      {100 * k['violation_share']:.1f} %",
           f"  average relative d90 violation:    {100 * k['avg_relative_violation']:.2f} %",
           f"  average stage cost:                {k['avg_stage_cost']:.4g}",
           f"  solve time mean / max:             {k['solve_time_mean_s']:.3f} / "
           f"{k['solve_time_max_s']:.3f} s",
           f"  failed solves / fallbacks:         {k['failed_solves']} / {k['fallbacks']}"]
    if k.get("deadline_passed_steps"):
        out.append(f"  answers past the MPC deadline:     {k['deadline_passed_steps']} (fallbacks)")
    if "solver_used" in k:
        out.append("  answers per solver:                " + ", ".join(f"{n} {s}" for s, n in k["solver_used"].items())
                   + (f" (asked for {k['solver_requested']}: {k['solver_fallbacks']} solver fallback(s))"
                      if "solver_requested" in k else ""))
    if k.get("invalid_state_steps"):
        out.append(f"  answers to a not valid state:      {k['invalid_state_steps']} (counted)")
    if "applied_steps" in k:
        out.append("  applied flows from MPC / fallback / held / other: " + " / ".join(
            f"{100 * k[f'applied_{c}_share']:.1f}" for c in APPLIED_CATEGORIES)
            + f" % of {k['applied_steps']} control steps"
            + ("" if k.get("applied_held_known", True) else " (no held flag in this bag: holds unknown)"))
    if k.get("authenticated_samples"):
        left = k.get("refused_samples", 0)
        out.append("  read through the key ring: " + (
            f"{left} sample(s) that do not verify left out ("
            + ", ".join(f"{t} {n}" for t, n in k.get("refused_by_topic", {}).items()) + ")"
            if left else "every producer's sample verified"))
    if k.get("warmup_source") == "none":
        out.append(f"  (no {NARX} in the bag: no warm-up known, every MPC step counted)")
    return out


def write_kpis(kpis: dict, out_dir) -> Path:
    """``<out_dir>/kpis.json`` (beside the analysis' summary.json)."""
    path = Path(out_dir) / "kpis.json"
    path.write_text(json.dumps(kpis, indent=2) + "\n", encoding="utf-8")
    return path


def kpis_from_bag(bag: str, d90_max_m: float | None = None, keyring_file: str = "",
                  requested_solver: Optional[str] = None) -> dict:
    """Analyse a run's bag (tables and figures under ``<bag>/analysis``, see sfc_bags.analyze) and
    return its KPIs with ``figures`` and ``complete``; ``keyring_file``: KPIs and figure from the
    authenticated samples only (:func:`bag_kpis`). RuntimeError without MPC diagnostics or when
    the diagnostics' d90 limit is not ``d90_max_m``."""
    from sfc_bags.analyze import analyze

    kpis = bag_kpis(bag, keyring_file, requested_solver)
    if not kpis:
        raise RuntimeError(f"{bag}: no {DIAG} recorded, so no control KPIs")
    if d90_max_m is not None and not math.isclose(kpis["d90_limit_m"], d90_max_m, rel_tol=1e-9):
        raise RuntimeError(f"{bag}: d90 limit in the diagnostics {kpis['d90_limit_m']} != requested {d90_max_m}")
    from sfc_experiments.figures import bag_figures

    made = []

    def extra(_summary, out):
        # kpis.json and figures/case_study.png go into the analysis before it is renamed into place
        # (sfc_bags.analyze)
        write_kpis(kpis, out)
        made.extend(p.relative_to(out) for p in bag_figures(bag, out, keyring_file))

    summary, _tables, figures = analyze(bag, extra=extra)
    figures = list(figures) + [Path(summary.out_dir) / p for p in made]
    kpis["figures"] = [str(p) for p in figures]
    kpis["complete"] = summary.complete
    return kpis


def _fmt(value: float, kind: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if kind == "pct":
        return f"{100 * value:.1f} %"
    if kind == "s":
        return f"{value:.3f} s" if value < 1 else f"{value:.1f} s"
    return f"{value:.3g}"


ROWS = (
    ("steps violating d90", "violation_share", "pct"),
    ("avg relative violation", "avg_relative_violation", "pct"),
    ("avg stage cost per step", "avg_stage_cost", "num"),
    ("avg solve time", "solve_time_mean_s", "s"),
    ("max solve time", "solve_time_max_s", "s"),
)


#: where the applied flows came from (rows under Table 2; the paper has none)
APPLIED_ROWS = (
    ("applied from controller", "applied_mpc_share"),
    ("applied from fallback", "applied_fallback_share"),
    ("applied held", "applied_hold_share"),
    ("applied from other", "applied_other_share"),
)


def format_table2(results: dict[str, dict], verdicts: Optional[dict] = None) -> str:
    """results: model -> kpis. One column pair (ours | paper) per model. ``verdicts``: model ->
    sfc_experiments.verdict.Verdict: a "verdict" row (accepted / REJECTED) on top and, under the
    table, one "rejected: <reason>" line per rejected model."""
    models = list(results)
    verdicts = dict(verdicts or {})
    head = f"{'case study 1':<26}" + "".join(f"{m.upper() + ' ours':>14}{m.upper() + ' paper':>13}" for m in models)
    lines = [head, "-" * len(head)]
    if verdicts:
        lines.append(f"{'verdict':<26}" + "".join(
            f"{('accepted' if verdicts[m].accepted else 'REJECTED') if m in verdicts else '-':>14}{'-':>13}"
            for m in models))
    for label, key, kind in ROWS:
        row = f"{label:<26}"
        for m in models:
            paper = PAPER_TABLE2.get(m, {}).get(key)
            row += f"{_fmt(results[m].get(key), kind):>14}{_fmt(paper, kind) if paper is not None else '-':>13}"
        lines.append(row)
    extra = "".join(f"{_count(results[m].get('fallbacks')):>14}{'-':>13}" for m in models)
    lines.append(f"{'fallback setpoints':<26}" + extra)
    if any("solver_fallbacks" in results[m] for m in models):
        lines.append(f"{'solver fallbacks':<26}" + "".join(
            f"{_count(results[m].get('solver_fallbacks')):>14}{'-':>13}" for m in models))
    for label, key in APPLIED_ROWS:
        lines.append(f"{label:<26}" + "".join(f"{_fmt(results[m].get(key), 'pct'):>14}{'-':>13}"
                                              for m in models))
    lines.append("stage cost: ours = -1e5 d50[m] - 1e3 mdot_PM[kg/s] + 1e2 mdot_TM[kg/s] (SI weights); "
                 "the paper's is scaled differently")
    lines += [f"{m.upper()}: {verdicts[m].label()}" for m in models if m in verdicts and not verdicts[m].accepted]
    return "\n".join(lines)


def format_table2_seeds(by_seed: dict[int, dict[str, dict]], verdicts: Optional[dict] = None) -> str:
    """Table 2 over several plant seeds: ``by_seed``: seed -> model -> kpis; each cell the median
    [min, max] over the seeds (the paper's one run beside it). ``verdicts``: (seed, model) ->
    Verdict: a model's verdict row says how many of its runs were rejected, and every rejected run
    is named under the table."""
    import numpy as np
    seeds = list(by_seed)
    models = list(dict.fromkeys(m for s in seeds for m in by_seed[s]))
    verdicts = dict(verdicts or {})
    width = 26
    head = f"{'case study 1, ' + str(len(seeds)) + ' seeds':<{width}}" + "".join(
        f"{m.upper() + ' ours: median [min, max]':>38}{m.upper() + ' paper':>12}" for m in models)
    lines = [head, "-" * len(head), f"{'seeds':<{width}}" + "".join(
        f"{' '.join(map(str, seeds)):>38}{'-':>12}" for _ in models)]
    if verdicts:
        cells = []
        for m in models:
            bad = [s for s in seeds if (s, m) in verdicts and not verdicts[(s, m)].accepted]
            cells.append(f"{'accepted' if not bad else f'{len(bad)} REJECTED':>38}{'-':>12}")
        lines.append(f"{'verdict':<{width}}" + "".join(cells))
    rows = ROWS + (("fallback setpoints", "fallbacks", "count"), ("solver fallbacks", "solver_fallbacks", "count"))
    for label, key, kind in rows:
        row = f"{label:<{width}}"
        for m in models:
            vals = [by_seed[s][m].get(key) for s in seeds if m in by_seed[s]]
            vals = [float(v) for v in vals if v is not None and not (isinstance(v, float) and math.isnan(v))]
            if not vals:
                cell = "-"
            else:
                fmt = (lambda v: str(int(round(v)))) if kind == "count" else (lambda v: _fmt(v, kind))
                cell = f"{fmt(float(np.median(vals)))} [{fmt(min(vals))}, {fmt(max(vals))}]"
            paper = PAPER_TABLE2.get(m, {}).get(key)
            row += f"{cell:>38}{_fmt(paper, kind) if paper is not None else '-':>12}"
        lines.append(row)
    lines.append("stage cost: ours = -1e5 d50[m] - 1e3 mdot_PM[kg/s] + 1e2 mdot_TM[kg/s] (SI weights); "
                 "the paper's is scaled differently")
    lines += [f"{m.upper()}, seed {s}: {v.label()}" for (s, m), v in verdicts.items() if not v.accepted]
    return "\n".join(lines)


def _count(value) -> str:
    return "-" if value is None else str(int(value))


def format_kpis(model: str, kpis: dict) -> str:
    return format_table2({model: kpis})
