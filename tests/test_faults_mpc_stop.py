"""The MPC process stopped (SIGSTOP) and resumed (SIGCONT) in sfc run's closed loop: the plant
misses only the steps it waited through while the MPC was stopped, the MPC answers the newest
state after the resume instead of the stale backlog, and the bag is complete. Real processes;
the 30 s stop (longer than the DDS lease of 20 s: the MPC is matched anew) is the slow test."""
from __future__ import annotations

import re
import signal
import time

import pytest

from sfc_ros.launcher import Graph
from sfc_testing.bagwait import metadata_counts

pytestmark = pytest.mark.ros
_MISS = re.compile(r"\[WARN\] \[(\d+\.\d+)\] \[sfc_plant\]: missed step (\d+)")


#: long enough that the stop comes in the middle of the run: the condensed SQP runs a step in
#: tens of ms, so 40 steps could be over before the bag showed its 10th outlet on a loaded machine
STEPS = 300


def run_with_stopped_mpc(tmp_path, domain, stop_s: float, timeout_s: float, steps: int = STEPS):
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.completeness import check_bag

    scenario = load_scenario("case_study_1").with_overrides(control_steps=steps,
                                                            lockstep_timeout_s=timeout_s)
    bag = tmp_path / "bag"
    spec = closed_loop_graph(scenario, "cqr", output_dir=str(bag))
    with Graph(domain, str(tmp_path / "logs")) as graph:
        def start(name):
            return graph.start_spec(spec.node(name))

        start("recorder")
        start("estimator")
        mpc = start("mpc")
        plant = start("plant")
        end = time.monotonic() + 120
        while metadata_counts(bag).get("/sfc/plant/outlet", 0) < 10 and time.monotonic() < end:
            time.sleep(0.02)
        t_stop = time.time()
        mpc.send_signal(signal.SIGSTOP)
        assert plant.alive(), "the run ended before the MPC was stopped"
        time.sleep(stop_s)
        t_resume = time.time()
        mpc.send_signal(signal.SIGCONT)
        assert plant.wait(timeout=300) == 0, plant.tail()
        codes = graph.stop(last=("recorder",))
    assert set(codes.values()) == {0}, codes
    for node in graph.nodes:
        assert "Traceback" not in node.output(), node.output()[-3000:]
    misses = [(float(t), int(k)) for t, k in _MISS.findall(plant.output())]
    return misses, t_stop, t_resume, mpc.output(), check_bag(bag, scenario.max_steps)


def check(misses, t_stop, t_resume, timeout_s, mpc_log, completeness):
    """Behaviour and order, no time windows: the misses are one run of consecutive steps, each
    logged after the stop; a miss costs a whole lockstep timeout, so there are at most as many as
    fit into the time the MPC was stopped (measured), plus the step in flight; the bag is complete."""
    assert misses, "the plant missed nothing: the MPC was not stopped long enough"
    assert all(t_miss > t_stop for t_miss, _ in misses), (t_stop, misses)
    steps = [k for _, k in misses]
    assert steps == list(range(steps[0], steps[0] + len(steps))), misses
    assert len(misses) <= int((t_resume - t_stop) // timeout_s) + 1, (t_resume - t_stop, misses)
    assert completeness.complete, completeness.lines()


# slow (33 s, a 12 s stop): the MPC killed and restarted (tests/test_restarts.py) stays in the default suite
@pytest.mark.slow
def test_mpc_stopped_12s_misses_only_while_stopped(tmp_path, ros_domain):
    stop_s, timeout_s = 12.0, 4.0
    misses, t_stop, t_resume, log, comp = run_with_stopped_mpc(tmp_path, ros_domain, stop_s,
                                                               timeout_s)
    check(misses, t_stop, t_resume, timeout_s, log, comp)
    # the states queued while it was stopped were skipped: it answered the newest one
    assert "stale NarxState(s)" in log and "answering the newest" in log, log[-3000:]


@pytest.mark.slow
def test_mpc_stopped_30s_longer_than_the_dds_lease(tmp_path, ros_domain):
    stop_s, timeout_s = 30.0, 10.0          # case study 1's lockstep timeout
    misses, t_stop, t_resume, log, comp = run_with_stopped_mpc(tmp_path, ros_domain, stop_s,
                                                               timeout_s)
    check(misses, t_stop, t_resume, timeout_s, log, comp)
