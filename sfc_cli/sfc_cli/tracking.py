"""`sfc sweep --scenario tracking --compare-open-loop`: the paper's open- vs closed-loop tracking
experiment through the experiment API (its KPIs and figure: sfc_experiments.tracking).

Each run's verdict (sfc_experiments.verdict, as ``sfc run``): a rejected run (held steps, flows
from another source, an incomplete bag, an alarm, ...) is named under the table and the exit code
(after writing tracking.txt, tracking.json and tracking.png into the output folder) is the most
serious verdict's (3 for held steps).
"""
from __future__ import annotations

import json
import os
import sys

from sfc_experiments.tracking import (
    LABELS,
    TRACKING_TOPICS,
    comparison_figure,
    d50_target_of,
    format_comparison,
    tracking_errors,
)


def compare(base, scenario, out_dir: str, seeds=None, model: str = "nn") -> int:
    """Run the open and the closed loop of ``scenario`` (``base``: the sweep's
    sfc_experiments.RunRequest) with the surrogate ``model`` for each seed (default the
    scenario's), write the table, JSON and the figure (of the first seed) into ``out_dir``. The
    exit code is the most serious of the runs' verdicts (sfc_experiments.exits)."""
    import dataclasses

    from sfc_bags.analyze import load_tables
    from sfc_cli.run import EXPECTED, fail
    from sfc_experiments import run_experiment
    from sfc_experiments.authenticated import bag_filter
    from sfc_experiments.exits import worst

    target = d50_target_of(scenario)
    if scenario.mpc_parameters().get("objective") != "tracking":
        print(f"sfc sweep: note: scenario {scenario.name} does not set objective: tracking; the errors are "
              f"against d50 = {target * 1e6:.0f} um all the same", file=sys.stderr)
    seeds = list(seeds or [scenario.seed])
    rows, first, rejected = [], {}, []
    for seed in seeds:
        for label, open_loop in (("open_loop", True), ("closed_loop", False)):
            out = os.path.join(out_dir, label if len(seeds) == 1 else f"{label}_seed{seed}")
            request = dataclasses.replace(base, model=model, model_path="", open_loop=open_loop, seed=seed, out=out)
            print(f"{scenario.name}, {model.upper()} {LABELS[label]}: {scenario.control_steps} steps, seed {seed}, "
                  f"d50 target {target * 1e6:.0f} um; bag {request.out}", flush=True)
            try:
                run = run_experiment(request)
                if not run.bag:
                    raise RuntimeError(f"{label}: {run.verdict.label()}")
                tabs = load_tables(run.bag, only=TRACKING_TOPICS, keep=bag_filter(run.keyring))
                err = tracking_errors(tabs, target)
            except EXPECTED as exc:
                return fail(f"sfc sweep: {label}", exc)
            kpis = run.kpis
            rows.append(dict(controller=label, seed=seed, model=model, wall_s=run.wall_s, bag=run.bag,
                             d90_violation_share=kpis.get("violation_share"), fallbacks=kpis.get("fallbacks"),
                             applied_mpc_share=kpis.get("applied_mpc_share"),
                             solve_time_max_s=kpis.get("solve_time_max_s"), verdict=run.verdict.to_dict(), **err))
            # the comparison holds only for runs the verdict accepts (e.g. the plant applied this
            # controller's flows, not held ones)
            if not run.verdict.accepted:
                rejected.append((f"{label}, seed {seed}", run.verdict))
            if seed == seeds[0]:
                first[label] = (tabs, err)
            print(f"  d50 RMSE {err['d50_rmse_um']:.1f} um, mean abs {err['d50_mean_abs_um']:.1f} um; "
                  f"{run.wall_s:.0f} s wall; {run.verdict.label()}", flush=True)
    fig = comparison_figure(first, target, os.path.join(out_dir, "tracking.png"))
    table = "\n".join([format_comparison(rows)] + [f"{who}: {v.label()}" for who, v in rejected])
    print()
    print(table)
    with open(os.path.join(out_dir, "tracking.txt"), "w") as fh:
        fh.write(table + "\n")
    with open(os.path.join(out_dir, "tracking.json"), "w") as fh:
        json.dump({"scenario": scenario.name, "model": model, "d50_target_m": target, "runs": rows}, fh, indent=2)
    print(f"\nfigure: {fig}\nbags and table: {out_dir}")
    for who, verdict in rejected:
        for _, text in verdict.reasons:
            print(f"sfc sweep: WARNING: {who}: {text}", file=sys.stderr)
    return int(worst(v.exit_code for _, v in rejected))
