"""`sfc sweep`: case study 1 in closed loop for several surrogates; the paper's Table 2 side by side.

Each model runs the same scenario (same plant seed, same steady start, same w_cryst step) through the
real node graph, recorded to its own bag under --out-dir; the KPIs come from the bags.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from sfc_cli.kpi import format_table2, kpis_from_bag
from sfc_cli.run import add_arguments, default_out, run_closed_loop, scenario_from_args


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(prog="sfc sweep", add_help=False)
    pre.add_argument("--case-study", type=int, choices=(1, 2), default=1)
    if pre.parse_known_args(argv)[0].case_study == 2:
        from sfc_cli.case_study2 import main as case_study2_main

        return case_study2_main(argv)
    parser = argparse.ArgumentParser(prog="sfc sweep", description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--models", nargs="+", default=["nn", "cqr", "bll"], choices=("nn", "cqr", "bll"))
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
        scenario = scenario_from_args(args)
    except ValueError as exc:
        print(f"sfc sweep: {exc}", file=sys.stderr)
        return 2
    out_dir = args.out_dir or default_out("cs1" if scenario.name == "case_study_1" else scenario.name)
    os.makedirs(out_dir, exist_ok=True)
    if args.compare_open_loop:
        from sfc_cli.tracking import compare

        return compare(args, scenario, out_dir)
    results = {}
    for model in args.models:
        args.model = model
        args.model_path = ""
        args.out = os.path.join(out_dir, model)
        changes = ", ".join(f"{c.w_cryst:g} after {c.after_control_steps}" for c in scenario.w_cryst_schedule)
        print(f"{scenario.name}, {model.upper()}: {scenario.control_steps} steps, w_cryst {scenario.w_cryst:g}"
              f"{' -> ' + changes if changes else ''}; seed {scenario.seed}; bag {args.out}", flush=True)
        try:
            run = run_closed_loop(args)
            results[model] = kpis_from_bag(run["bag"], scenario.d90_max_m, run["keyring"])
        except (FileNotFoundError, FileExistsError, RuntimeError, TimeoutError) as exc:
            print(f"sfc sweep: {model}: {exc}", file=sys.stderr)
            return 1
        results[model]["wall_s"] = run["wall_s"]
        print(f"  done in {run['wall_s']:.0f} s wall", flush=True)
    table = format_table2(results)
    print()
    print(table)
    with open(os.path.join(out_dir, "table2.txt"), "w") as fh:
        fh.write(table + "\n")
    with open(os.path.join(out_dir, "table2.json"), "w") as fh:
        json.dump(results, fh, indent=2)
    print(f"\nbags and table: {out_dir}")
    return 0
