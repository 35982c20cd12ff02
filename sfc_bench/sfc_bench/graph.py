"""Speed of the node graph, with every node a separate process started through sfc_ros.launcher.

``lockstep_steps_per_10s``: plant (lockstep, from a steady state, max_steps N) + estimator + an
instant responder (sfc_testing's ``responder``, trigger ``narx_state``) that answers every NARX
state with a fixed setpoint at once, so the loop plant -> outlet -> estimator -> narx_state ->
responder -> setpoint -> plant runs as fast as the nodes and DDS allow. The plant measures the wall
time from publishing step 0 to publishing step N and logs it; the figure is 10 N / that time.
Target (issue 4): >= 200 (10 000 s of plant time per 10 s of wall time).

``realtime_factor_achieved``: the plant free-running in realtime mode at
``realtime_factor_target`` (plus the responder answering each outlet), N samples; plant seconds
simulated per wall second, from the plant's own log (N x sample time / wall time). Equal to the
target when the plant keeps up.

The nodes read the bringup parameter files (sfc_bringup/config/plant.yaml, plant_realtime.yaml,
estimator.yaml) with the benchmark's values on top. Domain: $SFC_BENCH_DOMAIN_ID, else a free one
(sfc_ros.launcher.allocate_domain).
"""
from __future__ import annotations

import os
import re
import subprocess
import tempfile

from sfc_contract.narx import SAMPLE_TIME_S
from sfc_contract.paths import bringup_file
from sfc_ros.launcher import Graph, allocate_domain, release_domain

_THROUGHPUT = re.compile(r"throughput: (\d+) steps in ([0-9.]+) s wall")
_MISSES = re.compile(r"\(misses (\d+), refused (\d+)\)")

#: single values on top of the bringup parameter files, both runs
PLANT_COMMON = {"initial_state": "steady", "startup_min_outlet_subscribers": 1,
                "startup_min_setpoint_publishers": 1, "startup_settle_s": 1.0, "exit_linger_s": 0.2,
                "sample_time_s": SAMPLE_TIME_S}


def _domain(domain_id):
    if domain_id is not None:
        return int(domain_id), False
    if os.environ.get("SFC_BENCH_DOMAIN_ID"):
        return int(os.environ["SFC_BENCH_DOMAIN_ID"]), False
    return allocate_domain(), True


def _plant_report(plant, timeout_s: float) -> dict:
    """Wait for the plant to finish its max_steps; its throughput line, parsed."""
    try:
        plant.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:   # report what the log says
        pass
    text = plant.output()
    m = _THROUGHPUT.search(text)
    if m is None:
        raise RuntimeError(f"bench_graph: the plant did not report its throughput "
                           f"(log {plant.log_path}):\n{text[-2000:]}")
    mm = _MISSES.search(text)
    return {"steps": int(m.group(1)), "wall_s": float(m.group(2)),
            "misses": int(mm.group(1)) if mm else -1, "refused": int(mm.group(2)) if mm else -1}


def measure(n_steps: int, domain_id: int | None = None, timeout_s: float = 120.0) -> dict:
    """The lockstep loop for n_steps; steps, wall_s, steps_per_10s, misses, refused, logs."""
    domain, allocated = _domain(domain_id)
    logs = tempfile.mkdtemp(prefix="sfc-bench-graph-")
    try:
        with Graph(domain, logs) as graph:
            graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                        params_files=[str(bringup_file("config", "estimator.yaml"))])
            graph.start("responder", "sfc_testing", "responder",
                        {"trigger": "narx_state", "source": "mpc", "use_sim_time": True})
            plant = graph.start("plant", "sfc_plant", "plant_node",
                                dict(PLANT_COMMON, max_steps=int(n_steps), mode="lockstep",
                                     lockstep_timeout_s=2.0),
                                params_files=[str(bringup_file("config", "plant.yaml"))])
            r = _plant_report(plant, timeout_s)
    finally:
        if allocated:
            release_domain(domain)
    return dict(r, steps_per_10s=10.0 * r["steps"] / r["wall_s"], logs=logs)


def measure_realtime(n_steps: int, factor: float, domain_id: int | None = None,
                     timeout_s: float = 120.0) -> dict:
    """The plant in realtime mode at ``factor`` for n_steps samples; steps, wall_s,
    realtime_factor_achieved (plant seconds per wall second), misses, refused, logs."""
    domain, allocated = _domain(domain_id)
    logs = tempfile.mkdtemp(prefix="sfc-bench-realtime-")
    try:
        with Graph(domain, logs) as graph:
            graph.start("responder", "sfc_testing", "responder",
                        {"trigger": "outlet", "source": "mpc"})
            plant = graph.start("plant", "sfc_plant", "plant_node",
                                dict(PLANT_COMMON, max_steps=int(n_steps), mode="realtime",
                                     real_time_factor=float(factor)),
                                params_files=[str(bringup_file("config", "plant.yaml")),
                                              str(bringup_file("config", "plant_realtime.yaml"))])
            r = _plant_report(plant, timeout_s)
    finally:
        if allocated:
            release_domain(domain)
    return dict(r, realtime_factor_achieved=r["steps"] * SAMPLE_TIME_S / r["wall_s"], logs=logs)


def run(quick: bool = False) -> list[tuple[str, float, str]]:
    r = measure(100 if quick else 400)
    factor = 1000.0
    rt = measure_realtime(40 if quick else 200, factor)
    return [("lockstep_steps_per_10s", round(r["steps_per_10s"], 1), "steps"),
            ("lockstep_misses", float(r["misses"]), "steps"),
            ("realtime_factor_target", factor, "x"),
            ("realtime_factor_achieved", round(rt["realtime_factor_achieved"], 1), "x")]


if __name__ == "__main__":
    for name, value, unit in run(quick=False):
        print(f"{name}: {value} {unit}")
