"""Foxglove bridge benchmarks (registered with `sfc bench`). Every node is a process started
through sfc_ros.launcher on a private domain; the viewer is a real Foxglove WebSocket client over
localhost in a process of its own (``python -m sfc_foxglove.wsclient``), as Foxglove would be.

``bridge_msgs_per_s``: the synthetic publisher (``sfc_testing/demo_publisher``, rate mode) offers
OutletMeasurement at ``rate_hz`` (reliable, depth 1000) for ``duration_s``; the bridge
(``sfc_foxglove/bridge_node``) hands it to one client subscribed to that topic. The figure is what
the client received per second between its first and its last message; ``bridge_delivered_pct`` is
the share of the published messages it received (a bridge that cannot keep up loses the oldest
samples of its subscription queue; it never holds the publisher up).

``lockstep_steps_per_10s_bridge_none`` / ``_bridge_client``: the lockstep loop of
``sfc_bench.graph`` (plant + estimator + instant responder, the same parameters) with the bridge
running and subscribed to every topic, without and with a client subscribed to every channel: what
a Foxglove viewer costs the loop (the bridge is not in the loop; it shares the machine's cores).
Compare with ``lockstep_steps_per_10s`` of the same ``sfc bench`` run.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile

from sfc_bench import graph as bench_graph
from sfc_contract.paths import bringup_file
from sfc_ros.launcher import Graph, allocate_domain, release_domain

TOPIC = "/bench/outlet"


def _client(url: str, *args: str) -> subprocess.Popen:
    """The WebSocket client process (stdout: its JSON report)."""
    import sfc_foxglove

    src = os.path.dirname(os.path.dirname(os.path.abspath(sfc_foxglove.__file__)))
    path = [src] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(path))
    return subprocess.Popen([sys.executable, "-m", "sfc_foxglove.wsclient", url, "--json", *args],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)


def _report(proc: subprocess.Popen, timeout_s: float) -> dict:
    out, err = proc.communicate(timeout=timeout_s)
    lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"wsclient failed (rc {proc.returncode}): {err.decode()[-1500:]}")
    return json.loads(lines[-1])


def measure_bridge(duration_s: float, rate_hz: float, domain_id: int | None = None, **bridge_params) -> dict:
    """Publish ``rate_hz`` msg/s for ``duration_s`` through the bridge to one client."""
    from sfc_foxglove import process
    from sfc_testing.procs import run_publisher

    domain = allocate_domain() if domain_id is None else int(domain_id)
    logs = tempfile.mkdtemp(prefix="sfc-bench-foxglove-")
    try:
        with Graph(domain, logs) as graph:
            bridge, url = process.start_bridge(graph, **dict({"queue_depth": 1000}, **bridge_params))
            client = _client(url, "--topics", TOPIC, "--seconds", str(duration_s + 120.0), "--idle-s", "3")
            try:
                rep = run_publisher(domain, "--mode", "rate", "--rate-hz", str(rate_hz),
                                    "--duration-s", str(duration_s), "--topic", TOPIC,
                                    "--depth", "1000", "--wait-timeout-s", "60", timeout=duration_s + 120)
                got = _report(client, 60.0)
            finally:
                if client.poll() is None:
                    client.kill()
                    client.wait()
            if not bridge.alive():
                raise RuntimeError(f"bridge died:\n{bridge.tail()}")
    finally:
        if domain_id is None:
            release_domain(domain)
    n, received = rep["published"][TOPIC], got["counts"].get(TOPIC, 0)
    span = (got["last_s"] - got["first_s"]) if received > 1 else 0.0
    return {"published": n, "received": received,
            "publish_rate_hz": n / rep["elapsed_s"] if rep.get("elapsed_s") else 0.0,
            "received_rate_hz": (received - 1) / span if span > 0 else 0.0, "logs": logs}


def measure_lockstep(n_steps: int, client: bool, domain_id: int | None = None,
                     timeout_s: float = 180.0) -> dict:
    """bench_graph's lockstep loop with the bridge on every topic, and a client on every channel
    when ``client``; steps, wall_s, steps_per_10s, misses, client_messages."""
    from sfc_foxglove import process

    domain = allocate_domain() if domain_id is None else int(domain_id)
    logs = tempfile.mkdtemp(prefix="sfc-bench-foxglove-lockstep-")
    viewer, got = None, {"counts": {}}
    try:
        with Graph(domain, logs) as graph:
            bridge, url = process.start_bridge(graph)
            if client:
                viewer = _client(url, "--seconds", str(timeout_s + 60.0))
            try:
                graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                            params_files=[str(bringup_file("config", "estimator.yaml"))])
                graph.start("responder", "sfc_testing", "responder",
                            {"trigger": "narx_state", "source": "mpc", "use_sim_time": True})
                # the plant starts once the bridge is on its outlet too (estimator + bridge)
                plant = graph.start("plant", "sfc_plant", "plant_node",
                                    dict(bench_graph.PLANT_COMMON, max_steps=int(n_steps), mode="lockstep",
                                         lockstep_timeout_s=2.0, startup_min_outlet_subscribers=2),
                                    params_files=[str(bringup_file("config", "plant.yaml"))])
                r = bench_graph._plant_report(plant, timeout_s)
            finally:
                if viewer is not None and viewer.poll() is None:
                    viewer.send_signal(signal.SIGTERM)
            if viewer is not None:
                got = _report(viewer, 30.0)
            if not bridge.alive():
                raise RuntimeError(f"bridge died:\n{bridge.tail()}")
    finally:
        if viewer is not None and viewer.poll() is None:
            viewer.kill()
            viewer.wait()
        if domain_id is None:
            release_domain(domain)
    return dict(r, steps_per_10s=10.0 * r["steps"] / r["wall_s"],
                client_messages=sum(got["counts"].values()), logs=logs)


def run(quick: bool = False) -> list[tuple[str, float, str]]:
    b = measure_bridge(3.0 if quick else 10.0, 4000.0)
    n = 100 if quick else 400
    none = measure_lockstep(n, client=False)
    with_client = measure_lockstep(n, client=True)
    return [("bridge_msgs_per_s", round(b["received_rate_hz"], 1), "msg/s"),
            ("bridge_offered_msgs_per_s", round(b["publish_rate_hz"], 1), "msg/s"),
            ("bridge_delivered_pct", round(100.0 * b["received"] / max(b["published"], 1), 2), "%"),
            ("lockstep_steps_per_10s_bridge_none", round(none["steps_per_10s"], 1), "steps"),
            ("lockstep_steps_per_10s_bridge_client", round(with_client["steps_per_10s"], 1), "steps"),
            ("lockstep_bridge_client_msgs", float(with_client["client_messages"]), "msgs")]


if __name__ == "__main__":
    for name, value, unit in run(quick=False):
        print(f"{name}: {value} {unit}")
