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


def _proc(pid: int, what: str) -> str:
    try:
        with open(f"/proc/{pid}/{what}") as fh:
            return fh.read()
    except OSError:          # the process is gone
        return ""


def catches(pid: int, sig: int) -> bool:
    """Whether the process has a handler for ``sig`` (its SigCgt mask in /proc)."""
    for line in _proc(pid, "status").splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) & (1 << (sig - 1)))
    return False


def loaded(pid: int, library: str) -> bool:
    return library in _proc(pid, "maps")


RCLPY_EXTENSION = "_rclpy_pybind11"       # loaded by the node module's first rclpy import
RMW_LIBRARY = "librmw_fastrtps"           # loaded by rclpy.init (run_node)


def wait_in_imports(node, timeout_s: float = 120.0) -> None:
    """Until ``node``'s process is in its module's imports with sfc_ros.startup.guard_imports' handlers
    in place: SIGTERM caught (Python itself catches only SIGINT) while rclpy's extension is not loaded
    yet -- run_node needs rclpy, so nothing but the guard can have installed the handler. Fails when
    the process got past its imports without catching SIGTERM (no guard during the imports)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert node.alive(), f"{node.name} exited during its start-up:\n{node.tail()}"
        if catches(node.pid, signal.SIGTERM):
            assert not loaded(node.pid, RCLPY_EXTENSION), \
                f"{node.name} imported rclpy before its stop signals were caught: no guard during its imports"
            return
        time.sleep(0.0005)
    raise AssertionError(f"{node.name}: not in its imports within {timeout_s} s")


def wait_constructing(graph, timeout_s: float = 120.0) -> None:
    """Until every node has started rclpy (its rmw library loaded: run_node builds the node) while the
    MPC has not said "mpc ready" (it is building its NLP)."""
    end = time.monotonic() + timeout_s
    mpc = next(n for n in graph.nodes if n.name == "mpc")
    while not all(loaded(n.pid, RMW_LIBRARY) for n in graph.nodes):
        assert time.monotonic() < end, "the nodes did not start rclpy"
        assert all(n.alive() for n in graph.nodes), "a node exited during its start-up"
        time.sleep(0.002)
    assert "mpc ready" not in mpc.output(), "the MPC had built its NLP before every node was constructing"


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
        if moment == "imports":              # the last node started is in its heavy imports
            wait_in_imports(graph.nodes[-1])
        elif moment == "construction":       # the MPC builds its NLP, the plant its steady state
            wait_constructing(graph)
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


def solving(pid: int, polls: int = 20, period_s: float = 0.002) -> bool:
    """Whether the process' main thread runs without a break for ``polls`` polls ``period_s`` apart (a
    node between callbacks sleeps in rcl_wait: 'S'; its timers' callbacks take well under a period)."""
    for _ in range(polls):
        if main_thread_state(pid) != "R":
            return False
        time.sleep(period_s)
    return True


def test_ctrl_c_during_a_solve_publishes_the_answer_and_exits_0(tmp_path, ros_domain):
    """A SIGINT while the MPC solves (Ipopt to a tight tolerance over a long horizon makes the solve
    last; the test waits until the MPC runs it): the solve finishes, its setpoint goes out with the
    context still valid, then the node exits 0."""
    from rclpy.duration import Duration
    from test_mpc_node import _state_msg

    from sfc_contract import paths
    from sfc_contract.window import NOMINAL_W_CRYST
    from sfc_interfaces.msg import NarxState
    from sfc_mpc_node.surrogate import load_artifact

    art = load_artifact(paths.model_path("cqr"))
    graph = Graph(ros_domain, str(tmp_path / "logs"))
    mpc = graph.start("mpc", "sfc_mpc_node", "mpc_node", hold_signals=True,
                      params={"model_kind": "cqr", "horizon": 40, "use_sim_time": False, "solver": "ipopt",
                              "tol": 1e-12, "acceptable_tol": 1e-12, "max_iter": 3000,
                              "deadline_s": 4.0},
                      params_files=[str(paths.bringup_file("config", "mpc.yaml"))])
    probe = ControllerProbe(ros_domain, "sfc_test_solve_probe", mpc)
    sps, diags, pub, ex = probe.sps, probe.diags, probe.pub, probe.ex
    try:
        probe.spin_until(lambda: pub.get_subscription_count() >= 1 and probe.feed.get_subscription_count() >= 1,
                         120.0, "mpc node subscribed")
        probe.publish_feed(NOMINAL_W_CRYST)
        assert probe.feed.wait_for_all_acked(Duration(seconds=30)), "the MPC did not take the feed"
        pub.publish(_state_msg(NarxState, art, step=7))
        assert pub.wait_for_all_acked(Duration(seconds=30)), "the MPC did not take the state"
        probe.spin_until(lambda: diags or solving(mpc.pid), 60.0, "solve")
        assert not diags, f"the solve had ended before the test saw it running ({diags[0].solve_time_s:.3f} s)"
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


def main_thread_state(pid: int) -> str:
    """The scheduler state of a process' main thread ('R' running, 'S' sleeping, ...; '' when gone)."""
    stat = _proc(pid, f"task/{pid}/stat")
    return stat.rsplit(")", 1)[1].split()[0] if stat else ""


def test_an_idle_estimator_stops_at_once(tmp_path, ros_domain):
    """SIGINT to an estimator waiting for measurements (ready, its main thread asleep in rcl_wait): it
    exits 0 on that one signal, without a traceback. How long it takes (one 0.1 s slice and the
    teardown: 0.11 s at load 2.5) is no assertion here: a loaded machine would fail it; the 60 s
    wait is a budget against a stop that hangs (one once took 1.5 min)."""
    from sfc_contract.paths import bringup_file

    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        est = graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                          params_files=[str(bringup_file("config", "estimator.yaml"))])
        end = time.monotonic() + 120                    # a budget against a hang
        while not ("estimator ready" in est.output() and main_thread_state(est.pid) == "S"):
            assert est.alive() and time.monotonic() < end, est.tail()
            time.sleep(0.005)
        est.send_signal(signal.SIGINT)
        rc = est.wait(timeout=60)
    assert rc == 0 and "Traceback" not in est.output(), est.output()[-2000:]
    assert "further signal(s) ignored" not in est.output()      # one signal was enough


@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.3, 1.0, 2.5] + [      # the others slow (3 s each)
    pytest.param(d, marks=pytest.mark.slow) for d in (0.01, 0.02, 0.08, 0.15, 0.6, 1.5)])
def test_sigint_at_any_start_up_delay(tmp_path, ros_domain, delay_s):
    """A sweep over the start-up (interpreter, imports, rclpy.init, construction), each node."""
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        bag = start_graph(graph, tmp_path)
        time.sleep(delay_s)
        signal_all(graph, "double_sigint")
        codes = wait_all(graph)
    check_clean(graph, bag, codes)


#: node executables (package, executable) and the stop signal sent during their imports
NODE_EXECUTABLES = [("sfc_plant", "plant_node", signal.SIGTERM), ("sfc_estimator", "estimator_node", signal.SIGINT),
                    ("sfc_mpc_node", "mpc_node", signal.SIGTERM), ("sfc_mpc_node", "open_loop_node", signal.SIGINT),
                    ("sfc_bags", "recorder_node", signal.SIGTERM), ("sfc_testing", "responder", signal.SIGINT)]


@pytest.mark.parametrize("package,executable,sig", NODE_EXECUTABLES,
                         ids=[f"{e}-{signal.Signals(s).name}" for _, e, s in NODE_EXECUTABLES])
def test_a_stop_signal_during_a_node_executables_imports_exits_0(tmp_path, ros_domain, package, executable, sig):
    """Started as ros2 launch starts it (no signal held back), a node whose executable is in its heavy
    imports (the guard's handler in place, rclpy not loaded yet) exits 0 on SIGINT or SIGTERM, with
    no traceback and before it builds anything."""
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        node = graph.start(executable, package, executable, hold_signals=False)
        wait_in_imports(node)
        node.send_signal(sig)
        rc = node.wait(timeout=60)            # a budget against a hang
    assert rc == 0 and "Traceback" not in node.output(), (rc, node.output()[-2000:])
    assert "[INFO]" not in node.output() and "[WARN]" not in node.output(), node.output()[-2000:]


def test_importing_a_node_module_changes_no_signal_handler_nor_the_mask(tmp_path):
    """guard_imports installs its handlers only in a node's executable: a process importing the node
    modules (a test, the in-process runner) keeps its SIGINT / SIGTERM handlers and its signal mask,
    also with the signals blocked; a pip-style console script (``from <module> import main``) is guarded."""
    import os
    import sys

    from sfc_ros.launcher import default_stop_signals

    modules = ["sfc_plant.plant_node", "sfc_estimator.estimator_node", "sfc_mpc_node.mpc_node",
               "sfc_mpc_node.open_loop_node", "sfc_bags.recorder_node", "sfc_bags.replay_node",
               "sfc_foxglove.bridge_node", "sfc_testing.responder"]
    probe = ("import signal, sys\n"
             "before = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)], "
             "signal.pthread_sigmask(signal.SIG_BLOCK, [])\n"
             f"for m in {modules!r}:\n    __import__(m)\n"
             "after = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)], "
             "signal.pthread_sigmask(signal.SIG_BLOCK, [])\n"
             "print(before == after, sorted(int(s) for s in after[1]))\n")

    def hold():
        default_stop_signals()
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})

    for preexec, mask in ((default_stop_signals, "[]"), (hold, "[2, 15]")):
        out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300,
                             preexec_fn=preexec, env=os.environ)
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.strip() == f"True {mask}", out.stdout
    script = tmp_path / "responder_script"
    script.write_text("import signal\nfrom sfc_testing.responder import main\n"
                      "print(signal.getsignal(signal.SIGTERM).__name__)\n")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                         preexec_fn=default_stop_signals)
    assert out.stdout.strip() == "_interrupt_once", (out.stdout, out.stderr[-2000:])
