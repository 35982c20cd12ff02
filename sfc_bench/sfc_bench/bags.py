"""Recorder throughput benchmark (registered with `sfc bench`).

The synthetic publisher (``sfc_testing/demo_publisher``) sends OutletMeasurement at 1000 msg/s
(reliable, depth 1000) for 30 s (quick: 10 s) to the real recorder node process
(``sfc_bags/recorder_node``), both started through ``sfc_ros.launcher`` on a private domain;
afterwards the bag is read back and every ``step`` 0..N-1 must be there exactly once. Reported: the
sustained recording rate = recorded messages / time between the first and last log time, and the
number of lost messages (must be 0); the full run also offers 8000 msg/s for 5 s and reports how
many per second the recorder kept (its capacity).

``recorder_lost_msgs_under_flood`` (must be 0): the closed loop of ``sfc run`` (plant, estimator,
CQR MPC, recorder with the shipped parameter files; case study 1 shortened to 30 control steps,
quick 12) while another publisher floods /sfc/setpoint with 5000 valid setpoints a second
(sfc_testing's ``rogue_publisher --kind valid --steps follow``: flows in the window answering the
step the plant waits for, faked source mpc and controller id, started before the plant and running
until it has finished; the plant's command authority refuses them). Lost = the plant's, the
estimator's and the MPC's messages missing from the bag, by step: outlet, PSD, NARX state, the
MPC's setpoint, applied setpoint, MPC diagnostics
(sfc_experiments.completeness and the same count for PSD and diagnostics). Also reported: the flood rate
actually offered and the share of the flood's own messages the bag kept.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from sfc_ros.launcher import Graph, allocate_domain, release_domain

TOPIC = "/bench/outlet"


def measure(duration_s: float, rate_hz: float = 1000.0, domain_id: int | None = None,
            workdir: str | None = None) -> dict:
    """Publish ``rate_hz`` msg/s for ``duration_s`` into a recorder; what the bag holds."""
    from sfc_bags.reader import open_bag
    from sfc_testing.bagwait import wait_for_counts
    from sfc_testing.procs import run_publisher

    tmp = Path(workdir or tempfile.mkdtemp(prefix="sfc_bench_bags_"))
    bag = tmp / "bench_bag"
    if bag.exists():
        shutil.rmtree(bag)
    domain = allocate_domain() if domain_id is None else int(domain_id)
    try:
        with Graph(domain, str(tmp / "logs")) as graph:
            rec = graph.start("recorder", "sfc_bags", "recorder_node",
                              {"output_dir": str(bag), "topics": [TOPIC], "flush_interval_s": 0.5})
            rep = run_publisher(domain, "--mode", "rate", "--rate-hz", str(rate_hz),
                                "--duration-s", str(duration_s), "--topic", TOPIC,
                                "--wait-timeout-s", "60", timeout=duration_s + 150)
            n = rep["published"][TOPIC]
            wait_for_counts(bag, {TOPIC: n}, timeout=15)
            rc = rec.stop()
        if rc != 0:
            raise RuntimeError(f"recorder exited with {rc}:\n{rec.tail()}")
    finally:
        if domain_id is None:
            release_domain(domain)
    r = open_bag(bag)
    steps = [r.decode(m).step for m in r.messages([TOPIC])]
    span = r.duration_ns / 1e9
    got = len(steps)
    unique = len(set(steps))
    result = {"published": n, "recorded": got, "unique": unique,
              "lost": n - unique, "duplicates": got - unique,
              "in_order": steps == sorted(steps),
              "publish_rate_hz": n / rep["elapsed_s"],
              "recorded_rate_hz": (got - 1) / span if span > 0 else 0.0,
              "bag_bytes": r.path.stat().st_size}
    if workdir is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return result


FLOOD_RATE_HZ = 5000.0


def measure_flood(control_steps: int, rate_hz: float = FLOOD_RATE_HZ, domain_id: int | None = None,
                  workdir: str | None = None, rogue_node_name: str = "sfc_rogue",
                  stall_recorder_s: float = 0.0) -> dict:
    """The closed loop under a setpoint flood (see the module docstring): what the bag lost.
    ``rogue_node_name``: the flood's node name (``sfc_mpc_node``: it takes the controller's);
    ``stall_recorder_s``: SIGSTOP the recorder that long once, right after the plant's step 0 (a
    recorder stalled by load mid-run, while the flood fills its reader; started by the run's
    progress, not a wall-clock delay: under the flood the start-up gate can take seconds)."""
    import signal
    import time

    from sfc_bags.reader import open_bag
    from sfc_contract.authority import fresh_key_file
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.completeness import check_bag

    tmp = Path(workdir or tempfile.mkdtemp(prefix="sfc_bench_flood_"))
    bag = tmp / "flood_bag"
    scenario = load_scenario("case_study_1").with_overrides(control_steps=control_steps)
    # command authority on, as sfc run has it: the plant applies only the MPC's signed setpoints
    (tmp / "logs").mkdir(parents=True, exist_ok=True)
    spec = closed_loop_graph(scenario, "cqr", output_dir=str(bag),
                             authority_key_file=fresh_key_file(str(tmp / "logs" / "authority.key")))
    domain = allocate_domain() if domain_id is None else int(domain_id)
    try:
        with Graph(domain, str(tmp / "logs")) as graph:
            def start(name):
                return graph.start_spec(spec.node(name))

            rec = start("recorder")
            start("estimator")
            start("mpc")
            flood = graph.start("flood", "sfc_testing", "rogue_publisher", args=[
                "--kind", "valid", "--steps", "follow", "--rate-hz", str(rate_hz),
                "--duration-s", "100000", "--wait-timeout-s", "120", "--node-name", rogue_node_name])
            time.sleep(1.0)
            t0 = time.monotonic()
            plant = start("plant")
            if stall_recorder_s > 0:
                end = time.monotonic() + 600.0
                while "step 0 at" not in plant.output() and plant.alive() and time.monotonic() < end:
                    time.sleep(0.05)
                rec.send_signal(signal.SIGSTOP)
                time.sleep(stall_recorder_s)
                rec.send_signal(signal.SIGCONT)
            plant.wait(timeout=1800)
            flood.send_signal(signal.SIGINT)
            flood.wait(timeout=60)
            elapsed = time.monotonic() - t0
            codes = graph.stop(last=("recorder",))
        if codes.get("recorder") != 0 or codes.get("plant") != 0:
            raise RuntimeError(f"bench_bags flood: exit codes {codes}:\n{rec.tail()}")
    finally:
        if domain_id is None:
            release_domain(domain)
    report = [ln for ln in flood.output().splitlines() if ln.startswith("{")]
    import json

    published = int(json.loads(report[-1]).get("published", 0)) if report else 0
    n = scenario.max_steps
    check = check_bag(bag, n)
    r = open_bag(bag)
    seen = {"/sfc/plant/psd": set(), "/sfc/mpc/diagnostics": set()}
    held, kept_flood = set(), 0
    for raw, msg in r.decoded(["/sfc/plant/psd", "/sfc/mpc/diagnostics", "/sfc/setpoint",
                               "/sfc/plant/applied_setpoint"]):
        if raw.topic == "/sfc/setpoint":
            kept_flood += msg.header.frame_id == "sfc_rogue"
        elif raw.topic == "/sfc/plant/applied_setpoint":
            if msg.held:
                held.add(int(msg.step))
        else:
            seen[raw.topic].add(int(msg.step))
    lost = dict(check.missing_counts())
    lost["psd"] = len(set(range(n + 1)) - seen["/sfc/plant/psd"])
    # a diagnostics message per MPC answer: every step but the held ones (a miss: no answer)
    lost["mpc_diagnostics"] = len(set(range(n)) - held - seen["/sfc/mpc/diagnostics"])
    result = {"control_steps": control_steps, "max_steps": n, "lost": lost,
              "lost_total": sum(lost.values()), "flood_published": published,
              "flood_rate_hz": published / elapsed if elapsed > 0 else 0.0,
              "flood_kept": kept_flood, "first_missing": check.to_dict()["first_missing"]}
    if workdir is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def run(quick: bool) -> list[tuple[str, float, str]]:
    flood = measure_flood(12 if quick else 30)
    flood_rows = [("recorder_lost_msgs_under_flood", float(flood["lost_total"]), "msgs"),
                  ("recorder_flood_offered_rate", round(flood["flood_rate_hz"], 1), "msg/s"),
                  ("recorder_flood_msgs_kept_share",
                   round(100.0 * flood["flood_kept"] / max(1, flood["flood_published"]), 2), "%")]
    res = measure(10.0 if quick else 30.0)
    out = [("recorder_msgs_per_s", round(res["recorded_rate_hz"], 1), "msg/s"),
           ("recorder_lost_msgs", float(res["lost"]), "msgs"),
           ("recorder_publish_rate", round(res["publish_rate_hz"], 1), "msg/s"), *flood_rows]
    if not quick:
        # capacity: overload the recorder (8000 msg/s offered for 5 s) and see what it keeps
        cap = measure(5.0, 8000.0)
        out.append(("recorder_capacity_msgs_per_s",
                    round(cap["recorded"] / (cap["published"] / cap["publish_rate_hz"]), 1),
                    "msg/s"))
    return out


if __name__ == "__main__":
    import json
    import sys
    print(json.dumps(measure(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)))
