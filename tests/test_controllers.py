"""Bring your own controller: the controller base (sfc_ros.controller), the example PID, `sfc run
--controller`, `sfc new-controller`, the command authority with two controllers on the domain, and
the pytest plugin used from a project outside the repository."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sfc_contract import controller as cc
from sfc_contract.narx import INPUT_NAMES, LAG, OUTPUT_NAMES, NarxState
from sfc_contract.window import FLOW_WINDOW_M3S, NOMINAL_FLOWS_M3S

ROOT = Path(__file__).resolve().parents[1]
SFC = str(ROOT / "bin" / "sfc")
GOOD = cc.Flows(NOMINAL_FLOWS_M3S["q_pm_m3s"], NOMINAL_FLOWS_M3S["q_air_m3s"], NOMINAL_FLOWS_M3S["q_tm_m3s"])
WINDOW = cc.window_of()


# ------------------------------------------------------------------------------ the ROS-free contract
def test_check_command_lets_three_finite_flows_inside_the_window_through():
    for value in (GOOD, tuple(GOOD), list(GOOD), dict(GOOD._asdict()), cc.Command(GOOD, {"status": "x"})):
        cmd, why = cc.check_command(value, WINDOW)
        assert why == "" and cmd.flows == GOOD
    cmd, _ = cc.check_command(cc.Command(GOOD, {"cost": 1.0}, "its own fallback"), WINDOW)
    assert cmd.diagnostics == {"cost": 1.0} and cmd.fallback_reason == "its own fallback"


@pytest.mark.parametrize("value, category", [
    ((math.nan, GOOD[1], GOOD[2]), cc.NOT_FINITE),
    ((GOOD[0], math.inf, GOOD[2]), cc.NOT_FINITE),
    ((GOOD[0], GOOD[1], 1.0), cc.OUTSIDE_WINDOW),
    ((0.0, GOOD[1], GOOD[2]), cc.OUTSIDE_WINDOW),
    ("twenty", cc.NOT_FLOWS),
    ((GOOD[0], GOOD[1]), cc.NOT_FLOWS),
    ((GOOD[0], GOOD[1], "600"), cc.NOT_FLOWS),
    ((GOOD[0], GOOD[1], True), cc.NOT_FLOWS),
    ({"q_pm_m3s": GOOD[0]}, cc.NOT_FLOWS),
    (None, cc.NOT_FLOWS),
])
def test_check_command_refuses_what_may_not_go_out_and_says_why(value, category):
    cmd, why = cc.check_command(value, WINDOW)
    assert cmd is None and why.startswith(category) and cc.category(why) == category


def test_pick_newest_answers_the_newest_state_once():
    assert cc.pick_newest([(3, "a"), (5, "b"), (4, "c")], None)[:2] == (1, [3, 4])
    chosen, skipped, line = cc.pick_newest([(5, "b")], "b")
    assert chosen is None and skipped == [5] and "already answered" in line
    assert cc.pick_newest([(6, "d")], "b") == (0, [], None)


def test_the_state_a_controller_gets_names_the_latest_outputs_and_applied_flows():
    y = [[float(10 * i + j) for j in range(len(OUTPUT_NAMES))] for i in range(LAG)]
    u = [[float(100 * i + j) for j in range(len(INPUT_NAMES))] for i in range(LAG)]
    st = cc.ControllerState.from_narx(NarxState(y, u, 0.004, step=7), stamp_s=350.0)
    assert st.step == 7 and st.d90_m == y[0][OUTPUT_NAMES.index("d90_m")] and st.w_cryst == 0.004
    assert st.applied["q_tm_m3s"] == u[0][INPUT_NAMES.index("q_tm_m3s")]
    assert st.applied["q_air_m3s"] == u[0][INPUT_NAMES.index("q_air_m3s")]


def test_table2_stage_cost_weights_are_the_mpcs_defaults():
    from sfc_mpc_node.mpc import MpcConfig

    d = MpcConfig()
    assert dict(cc.ECONOMIC_WEIGHTS) == {k: getattr(d, k) for k in cc.ECONOMIC_WEIGHTS}


def test_a_user_config_refuses_a_safe_input_outside_the_window():
    with pytest.raises(ValueError, match="safe_q_tm_m3s"):
        cc.ControllerConfig(safe_q_tm_m3s=FLOW_WINDOW_M3S["q_tm_m3s"][1] * 2)


# ------------------------------------------------------------------------------ the graph with a user's controller
def test_the_graph_puts_a_users_controller_in_the_mpcs_place():
    from sfc_contract.graph import closed_loop_graph, controller_label, controller_target
    from sfc_contract.scenario import load_scenario

    assert controller_target("pid") == ("sfc_pid_controller", "pid_controller", "sfc_pid")
    assert controller_target("my_pkg/my_ctl") == ("my_pkg", "my_ctl", "my_ctl")
    assert controller_label("my_pkg/my_ctl") == "my_ctl"
    for bad in ("", "pid2", "a/b/c", "/x", "p/1x", "p/x y"):
        with pytest.raises(ValueError, match="PACKAGE/EXECUTABLE"):
            controller_target(bad)
    spec = closed_loop_graph(load_scenario("case_study_1"), "cqr", controller="pid", authority_key_file="/k",
                             authority_keyrings={"mpc": "/r/mpc.keyring", "plant": "/r/plant.keyring"})
    assert spec.roles == ("recorder", "estimator", "controller", "plant") and spec.model_kind == "pid"
    node = spec.controller
    assert (node.package, node.executable, node.name, node.remap_name) == ("sfc_pid_controller", "pid_controller",
                                                                           "sfc_pid", True)
    assert node.parameters["authority_keyring_file"] == "/r/mpc.keyring"
    assert node.parameters["d90_max_m"] == 6e-4 and "horizon" not in node.parameters
    assert spec.node("plant").parameters["authority_controller"] == "sfc_pid"


def test_run_requests_with_a_controller_that_cannot_run_are_refused_up_front(tmp_path):
    from sfc_experiments import ConfigError, RunRequest
    from sfc_experiments.api import check_request

    for changes, match in (({"controller": "pid", "open_loop": True}, "one of the two"),
                           ({"controller": "pid", "runner": "inprocess"}, "node graph"),
                           ({"controller": "no_such_pkg/ctl"}, "no executable no_such_pkg/ctl"),
                           ({"controller": "p/q/r"}, "PACKAGE/EXECUTABLE"),
                           ({"controller": "pid", "controller_params_file": str(tmp_path / "none.yaml")},
                            "--controller-params")):
        with pytest.raises(ConfigError, match=match):
            check_request(RunRequest(out=str(tmp_path / "bag"), **changes))


@pytest.mark.ros
def test_a_controller_parameter_file_its_node_refuses_is_exit_2_before_anything_starts(ros_available, tmp_path):
    """`sfc run --controller pid --controller-params F`: a misspelt name (with the nearest one), a
    node key that is not the controller's node, a value outside its range are the node's own one
    line, exit 2, and neither the bag nor its logs directory is created; the node is built once,
    alone, to find that out. A file it takes passes the same check."""
    from sfc_experiments.api import check_controller_node

    for body, match in (("sfc_pid:\n  ros__parameters:\n    kp_m3s_per_mm: 0.03\n",
                         "unknown parameter 'kp_m3s_per_mm' (did you mean 'kp_m3s_per_m'?)"),
                        ("sfc_pidd:\n  ros__parameters:\n    kp_m3s_per_m: 0.03\n",
                         "node key 'sfc_pidd' applies to no node (did you mean 'sfc_pid'?)"),
                        ("sfc_pid:\n  ros__parameters:\n    kp_m3s_per_m: 100.0\n", "out of range")):
        params = tmp_path / "ctl.yaml"
        params.write_text(body)
        out = tmp_path / "bag"
        proc = subprocess.run([SFC, "run", "--controller", "pid", "--controller-params", str(params), "--steps", "5",
                               "--out", str(out)], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and match in lines[0] and "--controller-params" in lines[0], proc.stderr
        assert not out.exists() and not Path(str(out) + ".logs").exists()
    params.write_text("sfc_pid:\n  ros__parameters:\n    kp_m3s_per_m: 0.03\n")
    check_controller_node("pid", str(params))


# ------------------------------------------------------------------------------ sfc new-controller
def test_new_controller_writes_the_example_under_a_new_name(tmp_path):
    from sfc_cli.new_controller import write_package

    pkg = write_package("my_pi", str(tmp_path))
    files = sorted(str(p.relative_to(pkg)) for p in pkg.rglob("*") if p.is_file())
    assert files == ["my_pi/__init__.py", "my_pi/my_pi.py", "package.xml", "resource/my_pi", "setup.cfg",
                     "setup.py", "test/test_my_pi.py"]
    code = (pkg / "my_pi" / "my_pi.py").read_text()
    assert "class MyPi(ControllerNode)" in code and 'node_name = "my_pi"' in code and 'kind = "my_pi"' in code
    assert "pid" not in code.replace("PI controller", "")
    assert "my_pi = my_pi.my_pi:main" in (pkg / "setup.py").read_text()
    assert "<name>my_pi</name>" in (pkg / "package.xml").read_text()
    for name, match in (("my_pi", "exists"), ("Bad-Name", "package name"), ("sfc_mine", "project's own")):
        with pytest.raises(ValueError, match=match):
            write_package(name, str(tmp_path))
    with pytest.raises(ValueError, match="inside the sfc checkout"):
        write_package("mine", str(ROOT / "bags"))


# ------------------------------------------------------------------------------ through the real graph
def _by_step(bag, topic, keep=lambda m: True):
    from sfc_bags.reader import open_bag

    out = {}
    for _, m in open_bag(bag).decoded([topic]):
        if keep(m):
            out[int(m.step)] = m
    return out


@pytest.mark.ros
def test_sfc_run_with_the_pid_closes_the_loop(ros_available, ros_domain, tmp_path):
    """`sfc run --controller pid`: exit 0, every control step applied from the PID's own answers
    (signed as sfc_pid, not a fallback), the bag complete, the PID in the KPI table."""
    out = tmp_path / "pid"
    proc = subprocess.run([SFC, "run", "--controller", "pid", "--steps", "40", "--out", str(out),
                           "--domain-id", str(ros_domain)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "PID ours" in proc.stdout and "applied from controller          100.0 %" in proc.stdout
    applied = _by_step(out, "/sfc/plant/applied_setpoint")
    control = [a for k, a in sorted(applied.items()) if k >= 4]
    assert len(control) >= 39 and sorted(applied) == list(range(len(applied)))
    assert all(a.controller_id == "sfc_pid" and a.source == "mpc" and not a.held for a in control)
    q_tm = {round(a.q_tm_m3s, 12) for a in control}
    assert len(q_tm) > 5, "the PID moves Q_TM"
    diag = _by_step(out, "/sfc/mpc/diagnostics")
    assert {d.model_kind for d in diag.values()} == {"pid"}
    assert all(math.isfinite(d.stage_cost) and d.stage_cost < 0 for k, d in diag.items() if k >= 4)


@pytest.mark.ros
def test_a_misbehaving_controller_gets_marked_fallbacks_and_a_second_controller_is_refused(ros_available, ros_domain,
                                                                                            tmp_path):
    """A user's controller that raises, returns NaN, a flow outside the window, no flows, or passes
    its deadline: each of those steps goes out as the base's fallback, marked and counted with its
    reason, signed by that controller; the loop goes on and its good answers go out as its own.
    Meanwhile the MPC, up on the same domain before the run with a key of its own, answers every
    NARX state on /sfc/setpoint too: the plant applies only the controller it names, refuses the
    MPC's (unknown_controller) and raises the authority alarm, which rejects the run."""
    from sfc_bags.reader import open_bag
    from sfc_contract.authority import fresh_key_file
    from sfc_experiments import RunRequest, run_experiment
    from sfc_ros.launcher import Graph

    params = tmp_path / "faulty.yaml"
    params.write_text(textwrap.dedent("""\
        faulty_controller:
          ros__parameters:
            faults: raise,nan,outside,not_flows,slow,ok,ok,ok
            fault_from_step: 6
            slow_s: 1.5
            compute_deadline_s: 0.5
        """))
    with Graph(ros_domain, str(tmp_path / "second")) as graph:
        mpc = graph.start("mpc", "sfc_mpc_node", "mpc_node", {"authority_key_file": fresh_key_file(str(tmp_path / "k")),
                                                              "deadline_s": 0.0, "horizon": 5},
                          params_files=[str(ROOT / "sfc_bringup" / "config" / "mpc.yaml")], hold_signals=True)
        deadline = time.monotonic() + 120
        while "mpc ready" not in mpc.output() and mpc.alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "mpc ready" in mpc.output(), mpc.output()[-2000:]
        result = run_experiment(RunRequest(controller="sfc_testing/faulty_controller",
                                           controller_params_file=str(params), control_steps=16,
                                           out=str(tmp_path / "bag"), domain_id=ros_domain, quiet=True))
    assert result.completeness.complete, result.completeness.lines()
    diag = _by_step(result.bag, "/sfc/mpc/diagnostics", lambda m: m.model_kind == "faulty")   # not the MPC's
    applied = _by_step(result.bag, "/sfc/plant/applied_setpoint")
    want = {6: cc.RAISED, 7: cc.NOT_FINITE, 8: cc.OUTSIDE_WINDOW, 9: cc.NOT_FLOWS, 10: cc.LATE,
            14: cc.RAISED, 15: cc.NOT_FINITE, 16: cc.OUTSIDE_WINDOW, 17: cc.NOT_FLOWS, 18: cc.LATE}
    for step, category in want.items():
        d = diag[step]
        assert d.fallback and d.fallback_reason.startswith(category), (step, d.fallback_reason)
        assert applied[step].source == "fallback" and not applied[step].held, step
        assert (applied[step].q_pm_m3s, applied[step].q_air_m3s, applied[step].q_tm_m3s) == pytest.approx(GOOD)
    assert "a bug in compute at step 6" in diag[6].fallback_reason
    for step in (4, 5, 12, 13):       # good answers go out as the controller's own
        assert not diag[step].fallback and applied[step].source == "mpc", step
    # step 11 may find the slow compute of step 10 still running: then it is marked busy, never sent as its own
    assert (not diag[11].fallback) or diag[11].fallback_reason.startswith(cc.BUSY)
    assert result.kpis["fallbacks"] >= len(want) and result.kpis["deadline_passed_steps"] >= 2
    # the second controller: refused, every applied setpoint the named one's, the alarm raised
    assert {a.controller_id for a in applied.values()} == {"faulty_controller"} and len(applied) >= 19
    senders = [m.controller_id for _, m in open_bag(result.bag).decoded(["/sfc/setpoint"])]
    assert senders.count("sfc_mpc_node") >= 5, senders
    plant_log = (Path(result.logs) / "plant.log").read_text()
    assert "unknown_controller" in plant_log and "controller_id 'sfc_mpc_node'" in plant_log, plant_log[-2000:]
    assert not result.verdict.ok
    # the alarm's first report is the graph check (a second writer on /sfc/setpoint) or a refused setpoint
    assert any("command authority" in line and ("unknown_controller" in line or "sfc_mpc_node" in line)
               for line in result.verdict.alarms), result.verdict.alarms


@pytest.mark.ros
def test_the_pytest_plugin_runs_a_users_tests_outside_the_repository(ros_available, tmp_path):
    """A user's project: `sfc new-controller` writes and builds a package in a directory of its
    own; a test file there uses only the installed plugin's fixtures (no conftest, no import of the
    repository's tests) and passes under pytest: the PID through sfc_graph, the user's own
    controller, and the plant alone through sfc_plant driven by hand."""
    project = tmp_path / "my_project"
    project.mkdir()
    made = subprocess.run([SFC, "new-controller", "my_ctl", "--dir", str(project), "--build"], capture_output=True,
                          text=True, timeout=600)
    assert made.returncode == 0, made.stdout + made.stderr
    assert (project / "install" / "setup.bash").is_file()
    (project / "tests").mkdir()
    (project / "tests" / "test_my_loop.py").write_text(textwrap.dedent("""\
        import rclpy
        from rclpy.node import Node
        from sfc_interfaces.msg import FlowSetpoint, OutletMeasurement
        from sfc_ros import topics


        def test_pid_keeps_d90(sfc_graph):
            assert sfc_graph(controller="pid", steps=40).verdict.ok


        def test_my_controller_closes_the_loop(sfc_graph):
            run = sfc_graph(controller="my_ctl/my_ctl", steps=8)
            assert run.verdict.ok, run.verdict.reasons
            assert run.kpis["applied_mpc_share"] == 1.0


        def test_the_plant_alone_driven_by_hand(sfc_plant):
            plant = sfc_plant(steps=3, controller_name="by_hand")
            rclpy.init()
            node = Node("by_hand")
            pub = node.create_publisher(FlowSetpoint, topics.SETPOINT, topics.latched(10))

            def answer(msg):
                sp = FlowSetpoint()
                sp.header.stamp, sp.step, sp.source = msg.header.stamp, msg.step, "mpc"
                sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s = 3.3e-7, 3.3e-7, 1e-5
                pub.publish(sp)

            node.create_subscription(OutletMeasurement, topics.OUTLET, answer, topics.volatile(10))
            while plant.alive():
                rclpy.spin_once(node, timeout_sec=0.1)
            node.destroy_node()
            rclpy.shutdown()
            assert plant.wait() == 0 and "misses 0" in plant.output(), plant.output()[-2000:]
        """))
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    cmd = (f"source {project / 'install' / 'setup.bash'} && cd {project} && "
           f"{sys.executable} -m pytest -q -p no:cacheprovider tests my_ctl/test")
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "4 passed" in proc.stdout, proc.stdout[-2000:]


@pytest.mark.slow     # 16 s, two runs: a sweep of the MPC runs in the default suite (tests/test_experiments_verdict.py)
@pytest.mark.ros
def test_sweep_puts_the_pid_beside_the_mpcs_in_table2(ros_available, ros_domain, tmp_path):
    """`sfc sweep --controllers nn pid`: one Table 2 column per controller, each with its verdict."""
    import json

    out = tmp_path / "sweep"
    proc = subprocess.run([SFC, "sweep", "--controllers", "nn", "pid", "--steps", "6", "--out-dir", str(out),
                           "--domain-id", str(ros_domain)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    head = next(ln for ln in proc.stdout.splitlines() if ln.startswith("case study 1"))
    assert "NN ours" in head and "PID ours" in head and head.index("NN ours") < head.index("PID ours")
    verdict = next(ln for ln in proc.stdout.splitlines() if ln.startswith("verdict"))
    assert verdict.split()[1:] == ["accepted", "-", "accepted", "-"]
    table = json.loads((out / "table2.json").read_text())
    assert set(table) == {"nn", "pid"} and all(t["verdict"]["accepted"] for t in table.values())
    assert table["pid"]["solver_used"] == {"pid": 6}
    refused = subprocess.run([SFC, "sweep", "--controllers", "nn", "p/q/r", "--out-dir", str(tmp_path / "x")],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "--controllers 'p/q/r'" in refused.stderr and not (tmp_path / "x").exists()


@pytest.mark.slow     # 20 s: restarts of every role are in tests/test_restarts.py
@pytest.mark.ros
def test_a_killed_users_controller_is_restarted_and_the_run_completes(ros_available, ros_domain, tmp_path):
    out = tmp_path / "bag"
    proc = subprocess.run([SFC, "run", "--controller", "pid", "--steps", "30", "--out", str(out), "--domain-id",
                           str(ros_domain), "--kill", "controller:12"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "restart: controller died (killed by SIGKILL)" in proc.stdout
    applied = _by_step(out, "/sfc/plant/applied_setpoint")
    assert {a.controller_id for a in applied.values()} == {"sfc_pid"} and len(applied) >= 33
