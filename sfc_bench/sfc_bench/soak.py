"""Soak benchmark (registered with `sfc bench`): 24 h of plant time in closed loop.

The scenario ``soak_24h`` (sfc_bringup/scenarios: 1728 control steps of 50 s, w_cryst alternating
every 6 h) with the CQR MPC through sfc run's graph (plant, estimator, MPC, recorder, the shipped
parameter files, every node a process started through sfc_ros.launcher); ``--quick`` runs the
same scenario shortened to 100 control steps. While it runs, the resident set size of every node
process is read from /proc/<pid>/status every ``SAMPLE_S`` seconds and written to
``<bag>.rss.csv`` (columns ``t_s`` and ``<node>_mb``) next to the bag.

Figures: ``soak_rss_growth_mb_<node>`` = RSS at the end minus RSS once the loop runs (the median of
the last / first three samples after step 5 is out: start-up allocations are not growth),
``soak_misses`` (the plant's lockstep misses, should be 0), ``soak_bag_complete`` (1 when every
step's outlet, NARX state, setpoint and applied setpoint is in the bag, sfc_experiments.completeness),
``soak_control_steps`` and ``soak_wall_s``. The full run keeps its bag and curve under
bags/runs/soak_<time>/; the quick one removes them.
"""
from __future__ import annotations

import csv
import re
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from sfc_ros.launcher import Graph, allocate_domain, release_domain

NODES = ("recorder", "estimator", "mpc", "plant")
SAMPLE_S = 2.0
QUICK_STEPS = 100
_MISSES = re.compile(r"\(misses (\d+), refused (\d+)\)")


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process [MB] (None once it has gone)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def measure(quick: bool, workdir: str | None = None, domain_id: int | None = None,
            sample_s: float = SAMPLE_S) -> dict:
    """Run the soak; its figures, the curve (list of rows) and where the bag and curve are."""
    from sfc_bags.reader import open_bag
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.paths import runs_dir
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.completeness import check_bag
    from sfc_testing.bagwait import metadata_counts

    scenario = load_scenario("soak_24h")
    if quick:
        scenario = scenario.with_overrides(control_steps=QUICK_STEPS)
    if workdir is not None:
        base = Path(workdir)
    elif quick:
        base = Path(tempfile.mkdtemp(prefix="sfc_bench_soak_"))
    else:
        base = runs_dir() / f"soak_{time.strftime('%Y%m%d-%H%M%S')}"
    base.mkdir(parents=True, exist_ok=True)
    bag = base / "bag"
    curve_path = base / "bag.rss.csv"
    spec = closed_loop_graph(scenario, "cqr", output_dir=str(bag))
    domain = allocate_domain() if domain_id is None else int(domain_id)
    rows: list[dict] = []
    loop_started = None
    t0 = time.monotonic()
    try:
        with Graph(domain, str(base / "logs")) as graph:
            def start(name):
                return graph.start_spec(spec.node(name))

            for name in ("recorder", "estimator", "mpc"):
                start(name)
            plant = start("plant")
            procs = {n.name: n for n in graph.nodes}
            next_sample = time.monotonic()
            deadline = time.monotonic() + 4 * 3600
            while plant.alive():
                if time.monotonic() > deadline:
                    raise TimeoutError("soak did not finish in 4 h")
                for node in graph.nodes:
                    if node is not plant and not node.alive():
                        raise RuntimeError(f"soak: {node.name} died (exit {node.popen.returncode})"
                                           f":\n{node.tail()}")
                if time.monotonic() >= next_sample:
                    next_sample += sample_s
                    row = {"t_s": round(time.monotonic() - t0, 3)}
                    row.update({f"{n}_mb": rss_mb(procs[n].pid) for n in NODES})
                    rows.append(row)
                    if loop_started is None and metadata_counts(bag).get(
                            "/sfc/plant/outlet", 0) >= 5:
                        loop_started = len(rows)
                time.sleep(0.1)
            codes = graph.stop(last=("recorder",))
        wall = time.monotonic() - t0
    finally:
        if domain_id is None:
            release_domain(domain)
    if codes.get("plant") != 0 or codes.get("recorder") != 0:
        raise RuntimeError(f"soak: exit codes {codes}")
    with open(curve_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=["t_s"] + [f"{n}_mb" for n in NODES])
        w.writeheader()
        w.writerows(rows)
    text = plant.output()
    m = _MISSES.search(text)
    misses = int(m.group(1)) if m else -1
    check = check_bag(bag, scenario.max_steps)
    steady = rows[(loop_started or 1) - 1:]
    growth, start_end = {}, {}
    for n in NODES:
        values = [r[f"{n}_mb"] for r in steady if r[f"{n}_mb"] is not None]
        if len(values) >= 2:
            first = statistics.median(values[:3])
            last = statistics.median(values[-3:])
            growth[n] = last - first
            start_end[n] = (first, last)
    result = {"control_steps": scenario.control_steps, "wall_s": wall, "misses": misses,
              "complete": check.complete, "missing": check.missing_counts(),
              "rss_growth_mb": growth, "rss_start_end_mb": start_end, "samples": len(rows),
              "bag": str(bag), "curve": str(curve_path),
              "bag_messages": open_bag(bag).message_count}
    if quick and workdir is None:
        shutil.rmtree(base, ignore_errors=True)
    return result


def run(quick: bool) -> list[tuple[str, float, str]]:
    res = measure(quick)
    out = [(f"soak_rss_growth_mb_{n}", round(res["rss_growth_mb"].get(n, float("nan")), 2), "MB")
           for n in NODES]
    out += [("soak_misses", float(res["misses"]), "steps"),
            ("soak_bag_complete", 1.0 if res["complete"] else 0.0, "bool"),
            ("soak_control_steps", float(res["control_steps"]), "steps"),
            ("soak_wall_s", round(res["wall_s"], 1), "s")]
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(measure(quick="--quick" in sys.argv), indent=1))
