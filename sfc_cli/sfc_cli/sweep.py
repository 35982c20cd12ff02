"""`sfc sweep`: case study 1 in closed loop for several surrogates; the paper's Table 2 side by side.

Each model runs the same scenario (same plant seed, same steady start, same w_cryst step) through the
real node graph, recorded to its own bag under --out-dir; the KPIs come from the bags. Every run
has its verdict (sfc_experiments.verdict, the one ``sfc run`` exits with): the table marks a
rejected run ("verdict REJECTED", and under the table "<MODEL>: rejected: <reason>"), and the
sweep's exit code is the most serious of its runs' (sfc_experiments.exits), after writing the table.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

from sfc_cli.run import EXPECTED, add_arguments, fail, request_from_args
from sfc_experiments import ConfigError, model_kinds, run_experiment, scenario_of
from sfc_experiments.api import default_out
from sfc_experiments.exits import worst
from sfc_experiments.kpi import format_table2


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(prog="sfc sweep", add_help=False)
    pre.add_argument("--case-study", type=int, choices=(1, 2), default=1)
    if pre.parse_known_args(argv)[0].case_study == 2:
        from sfc_cli.case_study2 import main as case_study2_main

        return case_study2_main(argv)
    parser = argparse.ArgumentParser(prog="sfc sweep", description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--models", nargs="+", default=list(model_kinds()), choices=model_kinds())
    parser.add_argument("--case-study", type=int, choices=(1, 2), default=1,
                        help="the paper's case study: 1 (Table 2), 2 (training-set size; see --case-study 2 --help)")
    parser.add_argument("--out-dir", default="", help="folder for the bags (default bags/runs/cs1_<time>)")
    parser.add_argument("--compare-open-loop", action="store_true",
                        help="the paper's open- vs closed-loop experiment (use with --scenario tracking): the first "
                             "of --models in open and in closed loop, d50 tracking errors and tracking.png")
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="with --compare-open-loop: plant seeds, both loops each (default: the scenario's)")
    args = parser.parse_args(argv)
    try:
        base = request_from_args(args)
        scenario = scenario_of(base)
    except ConfigError as exc:
        return fail("sfc sweep", exc)
    out_dir = args.out_dir or default_out("cs1" if scenario.name == "case_study_1" else scenario.name)
    os.makedirs(out_dir, exist_ok=True)
    if args.compare_open_loop:
        from sfc_cli.tracking import compare

        return compare(base, scenario, out_dir, args.seeds, args.models[0])
    results, verdicts = {}, {}
    for model in args.models:
        request = dataclasses.replace(base, model=model, model_path="", out=os.path.join(out_dir, model))
        changes = ", ".join(f"{c.w_cryst:g} after {c.after_control_steps}" for c in scenario.w_cryst_schedule)
        print(f"{scenario.name}, {model.upper()}: {scenario.control_steps} steps, w_cryst {scenario.w_cryst:g}"
              f"{' -> ' + changes if changes else ''}; seed {scenario.seed}; bag {request.out}", flush=True)
        try:
            run = run_experiment(request)
        except EXPECTED as exc:
            return fail(f"sfc sweep: {model}", exc)
        results[model] = dict(run.kpis, wall_s=run.wall_s)
        verdicts[model] = run.verdict
        print(f"  done in {run.wall_s:.0f} s wall; {run.verdict.label()}", flush=True)
    table = format_table2(results, verdicts)
    print()
    print(table)
    with open(os.path.join(out_dir, "table2.txt"), "w") as fh:
        fh.write(table + "\n")
    with open(os.path.join(out_dir, "table2.json"), "w") as fh:
        json.dump({m: dict(k, verdict=verdicts[m].to_dict()) for m, k in results.items()}, fh, indent=2)
    print(f"\nbags and table: {out_dir}")
    rejected = {m: v for m, v in verdicts.items() if not v.accepted}
    for model, verdict in rejected.items():
        print(f"sfc sweep: {model}: {verdict.label()} (exit {int(verdict.exit_code)})", file=sys.stderr)
    return int(worst(v.exit_code for v in verdicts.values()))
