"""`sfc sweep --case-study 2`: MPC performance against the training-set size (the paper's case study 2),
as a graph of tasks on Dask.

For every dataset size N and dataset (replica) r: one dataset (seed derived from (N, r)), an NN, a CQR
and a BLL surrogate trained on it (seeds derived from (N, r, model)), and one closed loop of case
study 1 per model (same plant seed for all), whose control KPIs give a row of results.csv. The tasks
(sfc_case_study2.tasks) run on a dask.distributed cluster: a LocalCluster sized to this machine by
default, or the one at --scheduler. Each is cached by a content key in the store (--out-dir, or any
fsspec URL with --store), so a re-run or a crashed sweep resumes without redoing finished work;
a failed task is reported with its seeds and its row marked, the others go on. Closed loops run on
the ROS-free cores in the worker (sfc_experiments.inprocess, bit-identical to the graph), or with --graph
through the real ROS node graph (each worker on its own ROS domain). Torch runs in the workers only.

Output in --out-dir: results.csv (every run: seeds, size, replica, model, KPIs, timings, status),
table.txt (median and quartiles per size and model), figure.png (the paper's Figure 8: boxplots per
size of the share of steps violating d90 and of the closed-loop cost, one colour per model),
versions.txt / pip-freeze.txt (what ran: python, numpy, casadi, torch, dask, distributed, the git
commit), study.json (the grid and code version; another study in the same directory is refused
unless --force) and sweep.json (counts of executed and cached tasks, timings).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Dict, List, Optional

from sfc_case_study2.cluster import connect, execute, probe_workers, submit
from sfc_case_study2.digests import KINDS, code_digests
from sfc_case_study2.manifest import check_manifest, manifest_of, write_manifest, write_versions
from sfc_case_study2.plan import (
    DEFAULT_DATASETS,
    DEFAULT_SIZES,
    PAPER_DATASETS,
    PAPER_SIZES,
    _human,
    estimate_bytes,
    plan,
    resolve,
)
from sfc_case_study2.results import format_table, make_rows, plot, write_csv, write_text
from sfc_case_study2.store import Store
from sfc_contract import argtypes
from sfc_contract.paths import source_root
from sfc_experiments.api import scenario_from_args
from sfc_experiments.errors import ConfigError
from sfc_experiments.exits import Exit

#: the checkout (the default --out-dir and the recorded commit are relative to it)
ROOT = str(source_root() or "")

PROG = "sfc sweep --case-study 2"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--case-study", type=int, choices=(2,), default=2, help="the paper's case study (2)")
    p.add_argument("--grid", choices=("default", "paper"), default="default",
                   help=f"default: sizes {list(DEFAULT_SIZES)} x {DEFAULT_DATASETS} datasets (< 20 min on 2 "
                        f"cores); paper: {len(PAPER_SIZES)} sizes {PAPER_SIZES[0]}..{PAPER_SIZES[-1]} x "
                        f"{PAPER_DATASETS} datasets")
    p.add_argument("--sizes", type=argtypes.positive_int, nargs="+", default=None,
                   help="training-set sizes [NARX samples] (overrides the grid's)")
    p.add_argument("--datasets", "--replicas", dest="datasets", type=argtypes.count, default=None,
                   help="datasets per size (overrides the grid's)")
    p.add_argument("--models", nargs="+", default=list(KINDS), choices=KINDS)
    p.add_argument("--out-dir", default=os.path.join(ROOT, "out", "cs2"), help="results, study manifest "
                   "and (without --store) the artifacts (default out/cs2)")
    p.add_argument("--store", default="", help="where the artifacts live: a directory or an fsspec URL "
                   "(default: --out-dir); shared by every worker")
    p.add_argument("--scheduler", default="", help="tcp://HOST:PORT of a running Dask scheduler "
                   "(default: a LocalCluster on this machine)")
    p.add_argument("--workers", type=argtypes.int_in(0, 4096), default=0,
                   help="LocalCluster worker processes (default: one "
                   "per CPU core)")
    p.add_argument("--graph", action="store_true", help="run every closed loop through the real ROS node "
                   "graph (each worker on its own ROS domain) instead of in-process")
    p.add_argument("--force", action="store_true", help="use --out-dir even if it holds another study "
                   "(finished tasks with unchanged inputs are still reused)")
    p.add_argument("--scenario", default="case_study_1", help="closed-loop scenario (name or YAML path)")
    p.add_argument("--steps", type=argtypes.count, default=None, help="control steps per closed loop (default: the "
                   "scenario's, 150)")
    p.add_argument("--warmup-steps", type=argtypes.int_in(0, 10**9), default=None, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=argtypes.seed, default=None, help="plant seed (default: the scenario's)")
    p.add_argument("--d90-max-um", type=argtypes.positive_float, default=None,
                   help="d90 bound [um] (default: the scenario's)")
    p.add_argument("--lockstep-timeout", type=argtypes.positive_float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--max-epochs", type=argtypes.count, default=None, help="cap on training epochs (default: "
                   "sfc train's; for quick looks)")
    p.add_argument("--train-time-budget", type=argtypes.positive_float, default=3600.0,
                   help="wall s per network before training stops (default 3600: large, so that a model "
                        "is a function of its seed and data, not of the machine's load)")
    p.add_argument("--inject-failure", action="append", default=[], metavar="TASK:[MODEL:]SIZE:REPLICA",
                   help="fault injection: that task raises (e.g. run:bll:300:1, generate:300:0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    t0 = time.monotonic()
    args = build_parser().parse_args(argv)
    try:
        return _main(args, t0)
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return int(Exit.CONFIG)


def _main(args, t0: float) -> int:
    if args.scheduler and "://" not in args.scheduler:
        raise ConfigError(f"--scheduler {args.scheduler!r}: expected tcp://HOST:PORT")
    scenario = scenario_from_args(args)          # ConfigError: the scenario or an override
    out_dir = os.path.abspath(args.out_dir)
    store_url = args.store or out_dir
    try:
        store = Store(store_url)
    except (ImportError, ValueError, OSError) as exc:
        raise ConfigError(f"--store {store_url}: {type(exc).__name__}: {exc}") from None
    digests = code_digests()
    p = plan(args, scenario, digests, store_url)
    manifest = manifest_of(p, digests)
    check_manifest(out_dir, manifest, args.force)
    try:
        done = resolve(store, p)
    except (OSError, ValueError) as exc:   # an unreachable remote store (fsspec: OSError, ConnectionError, ...)
        raise ConfigError(f"--store {store_url}: cannot read it ({type(exc).__name__}: {exc})") from None
    need = estimate_bytes(p, done)
    free = store.free_bytes()
    if free is not None and need > 0.9 * free:
        raise ConfigError(f"the grid needs about {_human(need)} in the store {store_url} but only {_human(free)} "
                       f"are free ({len(p['generate'])} datasets of up to {max(p['sizes'])} samples, "
                       f"{len(p['train'])} models, {len(p['run'])} runs): choose fewer or smaller sizes or "
                       "another --store")
    n_tasks = len(p["generate"]) + len(p["train"]) + len(p["run"])
    n_cached = sum(len(v) for v in done.values())
    print(f"case study 2: sizes {p['sizes']}, {p['datasets']} dataset(s) each, models {p['models']}; "
          f"{scenario.control_steps} control steps, plant seed {scenario.seed}, "
          f"{'ROS graph' if args.graph else 'in-process'} closed loops", flush=True)
    print(f"  {n_tasks} tasks, {n_cached} already in the store {store_url}; results in {out_dir}"
          + (f"; about {_human(need)} to write" if need else ""), flush=True)
    workers: Dict[str, dict] = {}
    errors: Dict[tuple, str] = {}
    counts = {"generate": 0, "train": 0, "run": 0, "cached_in_worker": 0, "failed": 0}
    cluster = client = None
    t_exec = time.monotonic()
    try:
        if n_cached < n_tasks:
            client, cluster, what = connect(args)
            workers = probe_workers(client, digests, args.graph)
            link = client.dashboard_link
            print(f"  Dask: {what}, {len(workers)} worker(s); dashboard {link}", flush=True)
            t_exec = time.monotonic()
            write_manifest(out_dir, manifest)
            futs = submit(client, p, done)
            errors, counts = execute(client, futs, done, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; finished tasks are in the store, run the same command to resume",
              file=sys.stderr)
        return int(Exit.INTERRUPTED)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    wall_exec = time.monotonic() - t_exec
    write_manifest(out_dir, manifest)
    rows = make_rows(p, done, errors)
    write_csv(os.path.join(out_dir, "results.csv"), rows)
    table = format_table(rows, p["sizes"], p["models"], p["datasets"])
    write_text(os.path.join(out_dir, "table.txt"), table + "\n")
    plot(os.path.join(out_dir, "figure.png"), rows, p["sizes"], p["models"], p["datasets"])
    write_versions(out_dir, workers, digests)
    wall = time.monotonic() - t0
    executed = counts["generate"] + counts["train"] + counts["run"]
    stats = {"tasks": n_tasks, "cached_before": n_cached, "submitted": n_tasks - n_cached,
             "executed": executed, "executed_generate": counts["generate"], "executed_train": counts["train"],
             "executed_run": counts["run"], "cached_in_worker": counts["cached_in_worker"],
             "failed": counts["failed"], "rows_failed": sum(r["status"] != "ok" for r in rows),
             "wall_s": wall, "execute_wall_s": wall_exec, "workers": len(workers),
             "runner": p["runner"], "client_imported_torch": "torch" in sys.modules}
    write_text(os.path.join(out_dir, "sweep.json"), json.dumps(stats, indent=1))
    print()
    print(table)
    print(f"\n{counts['generate']} dataset(s) generated, {counts['train']} model(s) trained, {counts['run']} "
          f"closed loop(s) run, {n_cached + counts['cached_in_worker']} cached, {counts['failed']} failed; "
          f"{wall:.0f} s wall")
    print(f"results: {os.path.join(out_dir, 'results.csv')}, table.txt, figure.png, versions.txt")
    return int(Exit.FAILED if stats["rows_failed"] else Exit.OK)
