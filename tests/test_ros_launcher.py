"""sfc_ros.launcher, the one process launcher: parameter formatting as rcl reads it, domain IDs
unique across processes, environment, and a real node started, observed and stopped."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from support.nodes import stop_clean

from sfc_ros import launcher
from sfc_ros.launcher import Graph, allocate_domain, release_domain, ros_args, ros_env

PARAMS = {
    "f": 1.0, "small": 1e-05, "i": 3, "b": True, "s": "1", "quote": "it's", "path": Path("/tmp/x y"),
    "floats": [0.05, 0.05, 1e-4, 2e-6, 2e-6, 0],      # an int among floats: a float list
    "ints": [150, 300], "strings": ["a", "1"], "inf": math.inf, "ninf": -math.inf,
    "np_f": np.float64(2.5), "np_i": np.int64(7), "np_arr": np.array([1.0, 2.0]), "np_b": np.bool_(False),
    # strings YAML 1.1 (yaml.safe_dump) leaves unquoted but rcl reads as doubles
    "s_exp": "1e5", "s_inf": "inf",
}


def test_ros_args_types_each_value_as_yaml_reads_it():
    args = ros_args(PARAMS, params_files=["a.yaml", Path("b.yaml")])
    assert args[:5] == ["--ros-args", "--params-file", "a.yaml", "--params-file", "b.yaml"]
    given = dict(a.split(":=", 1) for a in args[6::2])
    assert all(flag == "-p" for flag in args[5::2])
    assert given == {
        "f": "1.0", "small": "1e-05", "i": "3", "b": "true", "s": "'1'", "quote": "'it''s'",
        "path": "'/tmp/x y'", "floats": "[0.05, 0.05, 0.0001, 2e-06, 2e-06, 0.0]", "ints": "[150, 300]",
        "strings": "['a', '1']", "inf": ".inf", "ninf": "-.inf", "np_f": "2.5", "np_i": "7",
        "np_arr": "[1.0, 2.0]", "np_b": "false", "s_exp": "'1e5'", "s_inf": "'inf'"}
    assert ros_args({"n": math.nan}) == ["--ros-args", "-p", "n:=.nan"]
    with pytest.raises(TypeError, match="cannot be a node parameter"):
        ros_args({"d": {"a": 1}})


def test_rcl_parses_the_arguments_to_the_intended_types(ros_available, ros_domain):
    """The formatted arguments through rcl's own parser (an rclpy context in this process)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    rclpy.init(args=ros_args(PARAMS), context=ctx, domain_id=ros_domain,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("sfc_test_args", context=ctx,
                                 automatically_declare_parameters_from_overrides=True)
        got = {n: node.get_parameter(n) for n in PARAMS}
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    T = Parameter.Type
    assert {n: p.type_ for n, p in got.items()} == {
        "f": T.DOUBLE, "small": T.DOUBLE, "i": T.INTEGER, "b": T.BOOL, "s": T.STRING, "quote": T.STRING,
        "path": T.STRING, "floats": T.DOUBLE_ARRAY, "ints": T.INTEGER_ARRAY, "strings": T.STRING_ARRAY,
        "inf": T.DOUBLE, "ninf": T.DOUBLE, "np_f": T.DOUBLE, "np_i": T.INTEGER, "np_arr": T.DOUBLE_ARRAY,
        "np_b": T.BOOL, "s_exp": T.STRING, "s_inf": T.STRING}
    assert got["s"].value == "1" and got["quote"].value == "it's" and got["path"].value == "/tmp/x y"
    assert list(got["floats"].value) == [0.05, 0.05, 1e-4, 2e-6, 2e-6, 0.0]
    assert list(got["strings"].value) == ["a", "1"] and got["small"].value == 1e-05
    assert got["inf"].value == math.inf and got["ninf"].value == -math.inf
    assert got["s_exp"].value == "1e5" and got["s_inf"].value == "inf"


ALLOCATOR = r"""
import sys
from sfc_ros.launcher import allocate_domain
print(allocate_domain(), flush=True)
sys.stdin.readline()          # hold the ID until the test says so
"""


def _allocator():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.join(ROOT, "sfc_ros"), env.get("PYTHONPATH", "")])
    return subprocess.Popen([sys.executable, "-c", ALLOCATOR], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_two_processes_allocating_at_once_get_different_domains():
    procs = [_allocator() for _ in range(2)]          # both started before either answers
    try:
        ids = [int(p.stdout.readline()) for p in procs]
        assert ids[0] != ids[1]
        lo, hi = launcher.DOMAIN_RANGE
        assert all(lo <= d <= hi for d in ids)
        # this process gets a third one while both are held
        mine = allocate_domain()
        try:
            assert mine not in ids
        finally:
            release_domain(mine)
    finally:
        for p in procs:
            p.stdin.close()
            p.wait(timeout=20)
    assert [p.returncode for p in procs] == [0, 0], [p.stderr.read() for p in procs]
    # released at exit: held again by nobody, this process can take each of them
    taken = []
    try:
        while len(taken) < 50:
            d = allocate_domain()
            taken.append(d)
            if set(ids) <= set(taken):
                break
        assert set(ids) <= set(taken)
    finally:
        for d in taken:
            release_domain(d)


def test_allocate_in_one_process_is_unique_and_release_gives_it_back():
    a, b = allocate_domain(), allocate_domain()
    try:
        assert a != b
        release_domain(a)
        release_domain(a)                     # a no-op the second time
        c = allocate_domain()
        assert c == a                         # the lowest free one again
        release_domain(c)
    finally:
        release_domain(b)


def test_ros_env_private_domain_local_discovery():
    os.environ["ROS_LOCALHOST_ONLY"] = "1"
    try:
        env = ros_env(123, EXTRA="x")
    finally:
        os.environ.pop("ROS_LOCALHOST_ONLY")
    assert env["ROS_DOMAIN_ID"] == "123" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_LOCALHOST_ONLY" not in env and env["EXTRA"] == "x" and env["PYTHONUNBUFFERED"] == "1"
    for bad in (-1, 233):
        with pytest.raises(ValueError):
            ros_env(bad)


def test_executable_not_installed_is_named():
    with pytest.raises(FileNotFoundError, match="sfc_nothing/no_such_node"):
        launcher.executable("sfc_nothing", "no_such_node")


def test_graph_starts_a_node_waits_for_its_subscription_and_stops_it(ros_available, ros_domain, tmp_path):
    before = os.environ.get("ROS_DOMAIN_ID")
    with Graph(ros_domain, str(tmp_path)) as graph:
        node = graph.start("responder", "sfc_testing", "responder", {"trigger": "outlet"})
        assert graph.node("responder") is node and node.alive()
        counts = launcher.wait_for_subscribers(ros_domain, {"/sfc/plant/outlet": 1}, timeout_s=30.0)
        assert counts == {"/sfc/plant/outlet": 1}
        with pytest.raises(TimeoutError, match="/sfc/nobody"):
            launcher.wait_for_subscribers(ros_domain, {"/sfc/nobody": 1}, timeout_s=0.5)
        assert os.environ.get("ROS_DOMAIN_ID") == before     # the probe did not move this process
        stop_clean(node)
        assert graph.stop() == {"responder": 0}
    assert (tmp_path / "responder.log").is_file()


def test_graph_reports_a_configuration_error_of_a_node(ros_available, ros_domain, tmp_path):
    """A parameter a node refuses: it exits 2 with one line, which the node's log holds."""
    with Graph(ros_domain, str(tmp_path)) as graph:
        node = graph.start("responder", "sfc_testing", "responder", {"trigger": "sometimes"})
        assert node.wait(timeout=60) == 2
    assert "sfc_responder: configuration error: parameter trigger='sometimes'" in node.output()
    assert "Traceback" not in node.output()


def test_a_node_started_by_a_launcher_that_ignores_sigint_still_stops_on_it(tmp_path, ros_domain):
    """An ignored signal stays ignored across exec: the launcher gives its nodes the default
    SIGINT / SIGTERM back (a background `sfc run &` in a script ignores SIGINT), so Ctrl-C and
    Graph.stop reach them."""
    import signal

    from sfc_ros.launcher import Graph

    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with Graph(ros_domain, str(tmp_path / "logs")) as graph:
            for hold in (True, False):
                node = graph.start(f"estimator_{hold}", "sfc_estimator", "estimator_node",
                                   {"use_sim_time": True}, hold_signals=hold)
                if not hold:     # unheld, a signal before Python is up kills it as Python does
                    import time

                    end = time.monotonic() + 120         # a budget against a hang
                    while "estimator ready" not in node.output() and time.monotonic() < end:
                        time.sleep(0.05)
                node.send_signal(signal.SIGINT)
                assert node.wait(timeout=120) == 0, node.tail()
    finally:
        signal.signal(signal.SIGINT, old)
