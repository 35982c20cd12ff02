"""Signals at every moment of a node's life, as ``ros2 launch`` sends them (SIGINT to every node,
then again, SIGTERM): every process exits 0, no log holds a traceback, and the recorder's bag is
always finalised. Real processes of sfc run's graph, started as sfc run starts them."""
from __future__ import annotations

import signal
import subprocess
import time

import pytest
from support.nodes import ControllerProbe

from sfc_bags.reader import open_bag
from sfc_ros.launcher import Graph
from sfc_testing.bagwait import metadata_counts

pytestmark = pytest.mark.ros

#: ros2 launch's shutdown: SIGINT to every node, a second Ctrl-C; or SIGTERM, SIGINT and SIGTERM
PATTERNS = {
    "double_sigint": ((signal.SIGINT, 0.0), (signal.SIGINT, 0.03)),
    "sigterm_sigint_sigterm": ((signal.SIGTERM, 0.0), (signal.SIGINT, 0.03), (signal.SIGTERM, 0.3)),
}


def start_graph(graph, tmp_path, steps=40, hold=True):
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario

    scenario = load_scenario("case_study_1").with_overrides(control_steps=steps)
    spec = closed_loop_graph(scenario, "cqr", output_dir=str(tmp_path / "bag"))
    for node in spec.nodes:
        graph.start_spec(node, hold_signals=hold)
    return tmp_path / "bag"


def signal_all(graph, pattern):
    t0 = time.monotonic()
    for sig, at in PATTERNS[pattern]:
        while time.monotonic() - t0 < at:
            time.sleep(0.002)
        for node in reversed(graph.nodes):
            node.send_signal(sig)


def wait_all(graph, timeout=60.0) -> dict:
    codes = {}
    end = time.monotonic() + timeout
    for node in graph.nodes:
        try:
            codes[node.name] = node.popen.wait(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            node.popen.kill()
            codes[node.name] = f"hung ({node.popen.wait()})"
    return codes


def check_clean(graph, bag, codes):
    for node in graph.nodes:
        text = node.output()
        assert "Traceback" not in text, f"{node.name}:\n{text[-3000:]}"
        assert codes[node.name] == 0, f"{node.name} exited {codes[node.name]}:\n{text[-3000:]}"
    if bag.exists() and any(bag.iterdir()):
        meta = (bag / "metadata.yaml").read_text()
        assert "sfc_finalized: 'true'" in meta, meta[-500:]
        assert open_bag(bag).complete


@pytest.mark.parametrize("pattern", sorted(PATTERNS))
@pytest.mark.parametrize("moment", ["imports", "construction", "running"])
def test_launch_style_signals_at_every_moment(tmp_path, ros_domain, moment, pattern):
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        bag = start_graph(graph, tmp_path)
        if moment == "imports":
            time.sleep(0.03)                 # Python start-up, the entry point, the heavy imports
        elif moment == "construction":       # the MPC builds its NLP, the plant its steady state
            time.sleep(1.2)
        else:                                # the loop runs (solves, chunks being written)
            end = time.monotonic() + 120
            while metadata_counts(bag).get("/sfc/plant/outlet", 0) < 8 and time.monotonic() < end:
                time.sleep(0.02)
        signal_all(graph, pattern)
        codes = wait_all(graph)
    check_clean(graph, bag, codes)
    if moment == "running":
        r = open_bag(bag)
        assert r.topics["/sfc/plant/outlet"].count >= 8


def test_ctrl_c_during_a_solve_publishes_the_answer_and_exits_0(tmp_path, ros_domain):
    """A SIGINT while the MPC solves (a long horizon makes the solve last): the solve finishes,
    its setpoint goes out with the context still valid, then the node exits 0."""
    from test_mpc_node import _state_msg

    from sfc_contract import paths
    from sfc_contract.window import NOMINAL_W_CRYST
    from sfc_interfaces.msg import NarxState
    from sfc_mpc_node.surrogate import load_artifact

    art = load_artifact(paths.model_path("cqr"))
    graph = Graph(ros_domain, str(tmp_path / "logs"))
    mpc = graph.start("mpc", "sfc_mpc_node", "mpc_node", hold_signals=True,
                      params={"model_kind": "cqr", "horizon": 40, "use_sim_time": False,
                              "tol": 1e-12, "acceptable_tol": 1e-12, "max_iter": 3000,
                              "deadline_s": 4.0},
                      params_files=[str(paths.bringup_file("config", "mpc.yaml"))])
    probe = ControllerProbe(ros_domain, "sfc_test_solve_probe", mpc)
    sps, diags, pub, ex = probe.sps, probe.diags, probe.pub, probe.ex
    try:
        probe.spin_until(lambda: pub.get_subscription_count() >= 1, 120.0, "mpc node subscribed")
        probe.publish_feed(NOMINAL_W_CRYST)
        time.sleep(0.3)
        pub.publish(_state_msg(NarxState, art, step=7))
        time.sleep(0.4)                               # the solve is running now
        mpc.send_signal(signal.SIGINT)
        mpc.send_signal(signal.SIGINT)                # and a second Ctrl-C during it
        end = time.monotonic() + 90
        while mpc.alive() and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        rc = mpc.wait(timeout=30)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.05)
    finally:
        probe.close()
        graph.stop()
    text = mpc.output()
    assert "Traceback" not in text and "RCLError" not in text, text[-3000:]
    assert rc == 0, text[-3000:]
    assert [s.step for s in sps] == [7], text[-2000:]   # the answer of the interrupted solve
    assert diags and diags[0].step == 7                 # the solve that was running when the signals came


def test_an_idle_estimator_stops_at_once(tmp_path, ros_domain):
    """SIGINT to an estimator waiting for measurements (in rcl_wait): it exits within a slice."""
    from sfc_contract.paths import bringup_file

    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        est = graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                          params_files=[str(bringup_file("config", "estimator.yaml"))])
        end = time.monotonic() + 60
        while "estimator ready" not in est.output() and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.0)
        est.send_signal(signal.SIGINT)
        rc = est.wait(timeout=60)          # a budget (a hang is the defect), not a figure
    assert rc == 0 and "Traceback" not in est.output(), est.output()[-2000:]


@pytest.mark.parametrize("delay_s", [0.0, 0.01, 0.02, 0.05, 0.08, 0.15, 0.3, 0.6, 1.0, 1.5, 2.5])
def test_sigint_at_any_start_up_delay(tmp_path, ros_domain, delay_s):
    """A sweep over the start-up (interpreter, imports, rclpy.init, construction), each node."""
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        bag = start_graph(graph, tmp_path)
        time.sleep(delay_s)
        signal_all(graph, "double_sigint")
        codes = wait_all(graph)
    check_clean(graph, bag, codes)
