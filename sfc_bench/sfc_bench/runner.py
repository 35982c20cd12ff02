"""`sfc bench`: run every benchmark the project ships and print one `name: value unit` line each.

Each benchmark module exposes `run(quick: bool) -> list[tuple[str, float, str]]`. The modules run
one after another in this process, so that their figures come from
one run on one machine state (compare figures as ratios within one run: the machines are shared).

A full run (not ``--quick``) also writes its figures into the committed results file
``docs/bench_results.csv`` (``--results FILE`` elsewhere, ``--no-results`` not at all), one row per
figure with the commit, the date, the machine's load and the command that produced it; README's
tables of figures are rendered from that file (``scripts/render_readme.py``). The file is merged:
a run replaces the rows of the figures it printed, after each module, and keeps every other row
(a run of some benchmarks, ``--only``, updates only their figures; a module that fails updates none).
"""
from __future__ import annotations

import argparse
import csv
import datetime
import fnmatch
import importlib
import os
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

MODULES = (
    "sfc_bench.install",
    "sfc_bench.plant_sim",
    "sfc_bench.graph",
    "sfc_bench.two_hosts",
    "sfc_bench.authority",
    "sfc_bench.restarts",
    "sfc_bench.bags",
    "sfc_bench.soak",
    "sfc_bench.foxglove",
    "sfc_bench.sweep",
    "sfc_bench.training",
    "sfc_bench.mpc",
)


def format_value(value: float) -> str:
    if isinstance(value, (int,)) or (abs(value) >= 100 and float(value).is_integer()):
        return f"{int(value)}"
    if value == 0 or 1e-3 <= abs(value) < 1e6:
        return f"{value:.4g}"
    return f"{value:.3e}"


#: the columns of the results file, in order (scripts/render_readme.py reads them)
COLUMNS = ("figure", "value", "unit", "module", "commit", "date", "load_avg", "source")
#: the results file of a checkout (repository-relative)
RESULTS_FILE = Path("docs") / "bench_results.csv"


def default_results_path() -> Path | None:
    """The checkout's committed results file, or None when not running from a checkout."""
    from sfc_contract.paths import source_root

    root = source_root()
    return root / RESULTS_FILE if root is not None else None


def read_results(path: Path) -> list[dict]:
    """The rows of a results file ([] when there is none); ValueError when its header is not
    :data:`COLUMNS` or a figure appears twice."""
    path = Path(path)
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ValueError(f"{path}: header {reader.fieldnames} is not {list(COLUMNS)}")
        rows = list(reader)
    names = [r["figure"] for r in rows]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"{path}: figures listed twice: {', '.join(twice)}")
    return rows


def merge_results(old: list[dict], new: list[dict]) -> list[dict]:
    """``old`` with each row of ``new`` in place of the row of its figure (in old's order); new
    figures appended in their order."""
    fresh = {r["figure"]: r for r in new}
    out = [fresh.pop(r["figure"], r) for r in old]
    return out + [r for r in new if r["figure"] in fresh]


def write_results(path: Path, rows: list[dict]) -> None:
    """Write ``rows`` under a temporary name beside ``path`` and rename it there."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, lineterminator="\n")
        w.writeheader()
        w.writerows({c: r.get(c, "") for c in COLUMNS} for r in rows)
    os.replace(tmp, path)


def git_commit(root: Path | None) -> str:
    """The checkout's HEAD (short), ``+dirty`` when tracked files differ from it; '' without git."""
    if root is None:
        return ""
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""
    return head + ("+dirty" if dirty else "")


class LoadSampler:
    """The machine's 1-minute load average, sampled every ``interval_s`` from start to stop (at
    least twice); ``mean`` of the samples."""

    def __init__(self, interval_s: float = 5.0):
        self.interval_s = interval_s
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.samples.append(os.getloadavg()[0])

    def __enter__(self) -> "LoadSampler":
        self.samples.append(os.getloadavg()[0])
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.samples.append(os.getloadavg()[0])

    @property
    def mean(self) -> float:
        return sum(self.samples) / len(self.samples)


def result_rows(module: str, rows, *, commit: str, load_avg: float, source: str,
                date: str | None = None) -> list[dict]:
    """The results-file rows of one module's figures (the value as printed)."""
    date = date or datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return [{"figure": name, "value": format_value(value), "unit": unit, "module": module,
             "commit": commit, "date": date, "load_avg": f"{load_avg:.2f}", "source": source}
            for name, value, unit in rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sfc bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (CI smoke); figures are noisier")
    parser.add_argument("--only", default="*", help="glob on module names, e.g. '*mpc*'")
    parser.add_argument("--list", action="store_true", help="list the benchmark modules and exit")
    parser.add_argument("--results", type=Path, default=None,
                        help=f"merge the figures into this results file (default: the checkout's {RESULTS_FILE} "
                             "for a full run, none for --quick)")
    parser.add_argument("--no-results", action="store_true", help="write no results file")
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(MODULES))
        return 0
    results = None if args.no_results else (args.results or (None if args.quick else default_results_path()))
    if results is not None:
        read_results(results)              # a broken file: before any benchmark runs
        from sfc_contract.paths import source_root

        commit = git_commit(source_root())
        source = " ".join(["sfc bench", *(["--quick"] if args.quick else []),
                           *(["--only", args.only] if args.only != "*" else [])])
    failures = 0
    for name in MODULES:
        if not fnmatch.fnmatch(name, args.only):
            continue
        try:
            module = importlib.import_module(name)
        except ImportError as exc:          # a benchmark that cannot run fails loudly (exit 1)
            failures += 1
            print(f"# {name}: FAILED: cannot import it ({exc})", flush=True)
            continue
        t0 = time.perf_counter()
        try:
            with LoadSampler() as load:
                rows = module.run(quick=args.quick)
        except Exception as exc:  # a broken benchmark must not hide the others
            failures += 1
            print(f"# {name}: FAILED: {exc}", flush=True)
            traceback.print_exc(file=sys.stderr)
            continue
        for row_name, value, unit in rows:
            print(f"{row_name}: {format_value(value)} {unit}", flush=True)
        print(f"# {name}: {time.perf_counter() - t0:.1f} s", flush=True)
        if results is not None:        # after each module: a later failure keeps these figures
            write_results(results, merge_results(read_results(results), result_rows(
                name, rows, commit=commit, load_avg=load.mean, source=source)))
            print(f"# {name}: {len(rows)} figures into {results}", flush=True)
    if results is not None:
        print(f"# README's tables of figures from {results}: python scripts/render_readme.py", flush=True)
    return 1 if failures else 0
