"""`sfc bench`: run every benchmark the project ships and print one `name: value unit` line each.

Each benchmark module exposes `run(quick: bool) -> list[tuple[str, float, str]]`. The modules run
one after another in this process, so that their figures come from
one run on one machine state (compare figures as ratios within one run: the machines are shared).
"""
from __future__ import annotations

import argparse
import fnmatch
import importlib
import sys
import time
import traceback

MODULES = (
    "sfc_cli.bench_setup",
    "sfc_plant.sim.bench",
    "sfc_cli.bench_graph",
    "sfc_cli.bench_two_hosts",
    "sfc_cli.bench_authority",
    "sfc_cli.bench_bags",
    "sfc_cli.bench_soak",
    "sfc_cli.bench_foxglove",
    "sfc_cli.bench_sweep",
    "sfc_training.bench",
    "sfc_mpc_node.mpc.bench",
)


def format_value(value: float) -> str:
    if isinstance(value, (int,)) or (abs(value) >= 100 and float(value).is_integer()):
        return f"{int(value)}"
    if value == 0 or 1e-3 <= abs(value) < 1e6:
        return f"{value:.4g}"
    return f"{value:.3e}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sfc bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (CI smoke); figures are noisier")
    parser.add_argument("--only", default="*", help="glob on module names, e.g. '*mpc*'")
    parser.add_argument("--list", action="store_true", help="list the benchmark modules and exit")
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(MODULES))
        return 0
    failures = 0
    for name in MODULES:
        if not fnmatch.fnmatch(name, args.only):
            continue
        try:
            module = importlib.import_module(name)
        except ImportError as exc:
            print(f"# {name}: not available ({exc})", flush=True)
            continue
        t0 = time.perf_counter()
        try:
            rows = module.run(quick=args.quick)
        except Exception as exc:  # a broken benchmark must not hide the others
            failures += 1
            print(f"# {name}: FAILED: {exc}", flush=True)
            traceback.print_exc(file=sys.stderr)
            continue
        for row_name, value, unit in rows:
            print(f"{row_name}: {format_value(value)} {unit}", flush=True)
        print(f"# {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return 1 if failures else 0
