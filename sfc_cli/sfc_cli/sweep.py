"""`sfc sweep`: case study 1 in closed loop for several controllers; the paper's Table 2 side by side.

The columns are the MPC on each surrogate (``--models``, default all) or any controllers
(``--controllers nn cqr bll pid``: surrogate kinds, the example PID, PACKAGE/EXECUTABLE).

Each model runs the same scenario (same plant seed, same steady start, same w_cryst step) through the
real node graph, recorded to its own bag under --out-dir; the KPIs come from the bags. With
``--seeds`` every model runs once per plant seed and Table 2 gives the median [min, max] over them. Every run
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
from sfc_contract import argtypes
from sfc_contract.graph import controller_label
from sfc_experiments import ConfigError, model_kinds, run_experiment, scenario_of
from sfc_experiments.api import check_request, default_out
from sfc_experiments.exits import worst
from sfc_experiments.kpi import format_table2, format_table2_seeds


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(prog="sfc sweep", add_help=False)
    pre.add_argument("--case-study", type=int, choices=(1, 2), default=1)
    if pre.parse_known_args(argv)[0].case_study == 2:
        from sfc_case_study2.cli import main as case_study2_main

        return case_study2_main(argv)
    parser = argparse.ArgumentParser(prog="sfc sweep", description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--models", nargs="+", default=None, choices=model_kinds(),
                        help="the MPC's surrogates, one column each (default: all)")
    parser.add_argument("--controllers", nargs="+", default=None, metavar="NAME",
                        help="the columns of Table 2 by controller: a surrogate kind (the MPC on it), 'pid' or "
                             "PACKAGE/EXECUTABLE (a user's controller, as sfc run --controller), e.g. nn cqr bll pid")
    parser.add_argument("--case-study", type=int, choices=(1, 2), default=1,
                        help="the paper's case study: 1 (Table 2), 2 (training-set size; see --case-study 2 --help)")
    parser.add_argument("--out-dir", default="", help="folder for the bags (default bags/runs/cs1_<time>)")
    parser.add_argument("--compare-open-loop", action="store_true",
                        help="the paper's open- vs closed-loop experiment (use with --scenario tracking): the first "
                             "of --models in open and in closed loop, d50 tracking errors and tracking.png")
    parser.add_argument("--seeds", type=argtypes.seed, nargs="+", default=None,
                        help="plant seeds: each model (with --compare-open-loop: both loops) once per seed, Table 2 "
                             "as median [min, max] over them (default: the scenario's seed)")
    args = parser.parse_args(argv)
    if args.models is not None and args.controllers is not None:
        return fail("sfc sweep", ConfigError("--models and --controllers: give one of them (--controllers takes "
                                             "the surrogate kinds too)"))
    if args.controller:
        return fail("sfc sweep", ConfigError("--controller: a sweep names its controllers with --controllers"))
    columns = list(dict.fromkeys(args.controllers or args.models or model_kinds()))
    try:
        base = request_from_args(args)
        scenario = scenario_of(base)
    except ConfigError as exc:
        return fail("sfc sweep", exc)
    if args.seeds is not None and base.seed is not None:
        return fail("sfc sweep", ConfigError("--seed and --seeds: give one of them"))
    out_dir = args.out_dir or default_out("cs1" if scenario.name == "case_study_1" else scenario.name)
    if os.path.lexists(out_dir) and not os.path.isdir(out_dir):
        return fail("sfc sweep", ConfigError(f"--out-dir {out_dir}: exists and is not a directory"))
    seeds = list(dict.fromkeys(args.seeds)) if args.seeds else [None]
    if not args.compare_open_loop:
        # every run of the sweep checked before the first starts: a bag in the way of the third
        # run must not cost the first two (and nothing is created on a refusal)
        planned = []
        for seed in seeds:
            for column in columns:
                is_mpc = column in model_kinds()
                try:
                    model = column if is_mpc else controller_label(column)
                except ValueError as exc:
                    return fail("sfc sweep", ConfigError(str(exc).replace("--controller ", "--controllers ")))
                name = model if seed is None else f"{model}_seed{seed}"
                planned.append((seed, model, name, dataclasses.replace(
                    base, model=column if is_mpc else base.model, controller="" if is_mpc else column,
                    model_path="" if is_mpc else base.model_path, out=os.path.join(out_dir, name),
                    seed=seed if seed is not None else base.seed)))
        try:
            for _, _, _, request in planned:
                check_request(request)
        except ConfigError as exc:
            return fail("sfc sweep", exc)
    os.makedirs(out_dir, exist_ok=True)
    if args.compare_open_loop:
        from sfc_cli.tracking import compare

        return compare(base, scenario, out_dir, args.seeds, columns[0])
    by_seed, verdicts_by = {}, {}
    changes = ", ".join(f"{c.w_cryst:g} after {c.after_control_steps}" for c in scenario.w_cryst_schedule)
    for seed, model, name, request in planned:
        print(f"{scenario.name}, {model.upper()}: {scenario.control_steps} steps, w_cryst {scenario.w_cryst:g}"
              f"{' -> ' + changes if changes else ''}; seed {scenario.seed if seed is None else seed}; "
              f"bag {request.out}", flush=True)
        try:
            run = run_experiment(request)
        except EXPECTED as exc:
            return fail(f"sfc sweep: {name}", exc)
        by_seed.setdefault(seed, {})[model] = dict(run.kpis, wall_s=run.wall_s)
        verdicts_by[(seed, model)] = run.verdict
        print(f"  done in {run.wall_s:.0f} s wall; {run.verdict.label()}", flush=True)
        for note in run.verdict.notes():        # a restart: named, and what it cost
            print(f"  {note}", flush=True)
    if seeds != [None]:
        return _seeds_table(out_dir, by_seed, verdicts_by)
    results = by_seed[None]
    verdicts = {m: verdicts_by[(None, m)] for m in results}
    table = format_table2(results, verdicts)
    print()
    print(table)
    with open(os.path.join(out_dir, "table2.txt"), "w") as fh:
        fh.write(table + "\n")
    with open(os.path.join(out_dir, "table2.json"), "w") as fh:
        json.dump({m: dict(k, verdict=verdicts[m].to_dict()) for m, k in results.items()}, fh, indent=2)
    print(f"\nbags and table: {out_dir}")
    for model, verdict in verdicts.items():      # under Table 2: the restarts of each model's run
        for note in verdict.notes():
            print(f"{model.upper()}: {note}")
    rejected = {m: v for m, v in verdicts.items() if not v.accepted}
    for model, verdict in rejected.items():
        print(f"sfc sweep: {model}: {verdict.label()} (exit {int(verdict.exit_code)})", file=sys.stderr)
    return int(worst(v.exit_code for v in verdicts.values()))


def _seeds_table(out_dir: str, by_seed: dict, verdicts: dict) -> int:
    """Table 2 over the seeds (median [min, max]), written beside the bags; the exit code is the
    most serious verdict of all the runs."""
    table = format_table2_seeds(by_seed, verdicts)
    print()
    print(table)
    with open(os.path.join(out_dir, "table2_seeds.txt"), "w") as fh:
        fh.write(table + "\n")
    with open(os.path.join(out_dir, "table2_seeds.json"), "w") as fh:
        json.dump({str(s): {m: dict(k, verdict=verdicts[(s, m)].to_dict()) for m, k in runs.items()}
                   for s, runs in by_seed.items()}, fh, indent=2)
    print(f"\nbags and table: {out_dir}")
    for (seed, model), verdict in verdicts.items():
        if not verdict.accepted:
            print(f"sfc sweep: {model}, seed {seed}: {verdict.label()} (exit {int(verdict.exit_code)})",
                  file=sys.stderr)
    return int(worst(v.exit_code for v in verdicts.values()))
