"""The loop across two hosts (sfc_cli.two_hosts): steps per 10 s without and with packet loss, and
what a 20 s outage of the link costs. Needs root (network namespaces); elsewhere it reports
nothing and says why.

Two loops, each measured on one host and across the veth pair in the same run:

* ``lockstep_steps_per_10s_*``: the graph of ``sfc_bench.graph``'s ``lockstep_steps_per_10s``
  (plant in lockstep + estimator + sfc_testing's instant ``responder``, no MPC): the plant on host
  A, the estimator and the responder on host B; lockstep timeout 2 s. ``..._one_host`` is that
  benchmark's measurement repeated here, so that the ratios come from one machine state.
* ``closed_loop_steps_per_10s_*``: ``sfc run``'s graph (case study 1 with CQR, the real MPC,
  the recorder), as in the issue's hand measurement; lockstep timeout 10 s (the scenario's).

Each is the plant's own throughput line (steps from step 0 to the last over the wall time, 10 N / s).
``*_loss10`` / ``*_loss30``: that share of the packets dropped both ways (nftables); with the
shipped Fast DDS profile (sfc_bringup/config/fastdds_two_hosts.xml) unless the name ends in
``_fastdds_defaults`` (no profile: Fast DDS's 3 s heartbeat period). ``*_misses``: steps the plant
held because no answer came within the timeout. ``two_hosts_outage_20s_*``: sfc run --two-hosts
with the link down for 20 s mid-run: the plant's misses, the held steps in the bag, and the
messages missing from the bag (sfc_experiments.completeness, every kind and step).
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile

from sfc_bench.graph import PLANT_COMMON, _plant_report
from sfc_bench.graph import measure as measure_one_host
from sfc_cli import two_hosts
from sfc_contract.paths import bringup_file
from sfc_ros.launcher import Graph, allocate_domain, release_domain

_THROUGHPUT = re.compile(r"throughput: (\d+) steps in ([0-9.]+) s wall")
_MISSES = re.compile(r"\(misses (\d+), refused (\d+)\)")


def measure(n_steps: int, loss_pct: float = 0.0, profile=None, timeout_s: float = 600.0) -> dict:
    """The responder loop across two hosts: steps, wall_s, steps_per_10s, misses, refused, logs."""
    domain = allocate_domain()
    logs = tempfile.mkdtemp(prefix="sfc-bench-two-hosts-")
    try:
        with two_hosts.TwoHosts(profile=profile) as hosts, Graph(domain, logs) as graph:
            if loss_pct:
                hosts.set_loss(loss_pct)
            graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                        params_files=[str(bringup_file("config", "estimator.yaml"))],
                        **hosts.placement("estimator"))
            graph.start("responder", "sfc_testing", "responder",
                        {"trigger": "narx_state", "source": "mpc", "use_sim_time": True},
                        **hosts.placement("responder"))
            plant = graph.start("plant", "sfc_plant", "plant_node",
                                dict(PLANT_COMMON, max_steps=int(n_steps), mode="lockstep",
                                     lockstep_timeout_s=2.0, startup_timeout_s=120.0,
                                     startup_min_input_subscribers=1),
                                params_files=[str(bringup_file("config", "plant.yaml"))],
                                **hosts.placement("plant"))
            r = _plant_report(plant, timeout_s)
    finally:
        release_domain(domain)
    return dict(r, steps_per_10s=10.0 * r["steps"] / r["wall_s"], logs=logs)


def closed_loop(steps: int, *extra: str, timeout_s: float = 900.0) -> dict:
    """``sfc run`` (case study 1, CQR, recorded) with ``extra`` options: the plant's throughput,
    misses, the KPIs (held steps, completeness)."""
    domain = allocate_domain()
    work = tempfile.mkdtemp(prefix="sfc-bench-two-hosts-run-")
    out = os.path.join(work, "bag")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p and os.path.isdir(p)))
    try:
        proc = subprocess.run([sys.executable, "-m", "sfc_cli", "run", "--model", "cqr", "--steps", str(steps),
                               "--domain-id", str(domain), "--out", out, "--json", "--quiet",
                               "--allow-holds", "--allow-incomplete", *extra],
                              capture_output=True, text=True, timeout=timeout_s, env=env)
    finally:
        release_domain(domain)
    try:
        text = open(out + ".logs/plant.log", errors="replace").read()
    except OSError:
        text = ""
    m, mm = _THROUGHPUT.search(text), _MISSES.search(text)
    if m is None or "{" not in proc.stdout:
        raise RuntimeError(f"bench_two_hosts: sfc run {' '.join(extra)} gave no result (exit {proc.returncode}):"
                           f"\n{proc.stderr[-2000:]}")
    kpis = json.loads(proc.stdout[proc.stdout.index("{"): proc.stdout.rindex("}") + 1])
    return {"steps": int(m.group(1)), "wall_s": float(m.group(2)),
            "steps_per_10s": 10.0 * int(m.group(1)) / float(m.group(2)),
            "misses": int(mm.group(1)), "refused": int(mm.group(2)),
            "held": int(kpis.get("applied_hold_steps", -1)),
            "missing": int(sum(kpis.get("missing", {}).values())) if isinstance(kpis.get("missing"), dict) else -1,
            "complete": bool(kpis.get("complete")), "bag": out}


def run(quick: bool = False) -> list[tuple[str, float, str]]:
    why = two_hosts.unavailable() or ("" if two_hosts.loss_tool() else "no nftables / iptables")
    if why:
        print(f"# sfc_bench.two_hosts: skipped: {why}", flush=True)
        return []
    rows = []
    n = 100 if quick else 300
    n_defaults = 10 if quick else 20      # at the default 3 s heartbeat most lossy steps time out
    rows.append(("lockstep_steps_per_10s_one_host", round(measure_one_host(n)["steps_per_10s"], 1), "steps"))
    for loss in (0, 10, 30):
        r = measure(n, loss)
        suffix = f"_loss{loss}" if loss else ""
        rows += [(f"lockstep_steps_per_10s_two_hosts{suffix}", round(r["steps_per_10s"], 1), "steps"),
                 (f"lockstep_misses_two_hosts{suffix}", float(r["misses"]), "steps")]
    for loss in (0, 10, 30):
        r = measure(n if not loss else n_defaults, loss, profile="")
        suffix = f"_loss{loss}" if loss else ""
        rows += [(f"lockstep_steps_per_10s_two_hosts{suffix}_fastdds_defaults", round(r["steps_per_10s"], 1),
                  "steps"),
                 (f"lockstep_misses_two_hosts{suffix}_fastdds_defaults", float(r["misses"]), "steps")]
    steps = 30 if quick else 80
    one = closed_loop(steps)
    rows.append(("closed_loop_steps_per_10s_one_host", round(one["steps_per_10s"], 1), "steps"))
    for loss in (0, 10, 30):
        r = closed_loop(steps, "--two-hosts", *(("--loss", str(loss)) if loss else ()))
        suffix = f"_loss{loss}" if loss else ""
        rows += [(f"closed_loop_steps_per_10s_two_hosts{suffix}", round(r["steps_per_10s"], 1), "steps"),
                 (f"closed_loop_misses_two_hosts{suffix}", float(r["misses"]), "steps")]
    r = closed_loop(60, "--two-hosts", "--link-down", "5:20")
    rows += [("two_hosts_outage_20s_misses", float(r["misses"]), "steps"),
             ("two_hosts_outage_20s_held_steps", float(r["held"]), "steps"),
             ("two_hosts_outage_20s_missing_msgs", float(r["missing"]), "msgs")]
    return rows


if __name__ == "__main__":
    for name, value, unit in run(quick="--quick" in sys.argv):
        print(f"{name}: {value} {unit}")
