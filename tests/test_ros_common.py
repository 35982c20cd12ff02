"""sfc_ros: the shared node plumbing (parameter descriptors, the main loop, time messages)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT

from sfc_ros.launcher import ros_env


def test_descriptors_carry_ranges_types_and_read_only(ros_available):
    from rcl_interfaces.msg import ParameterType

    from sfc_ros import params

    d = params.float_range(0.5, 10.0, "sample time [s]")
    assert d.read_only and d.description == "sample time [s]"
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (0.5, 10.0)
    i = params.int_range(1, 200, "horizon", read_only=False)
    assert not i.read_only and (i.integer_range[0].from_value, i.integer_range[0].to_value) == (1, 200)
    s = params.string("kind", choices=("nn", "cqr", "bll"))
    assert s.type == ParameterType.PARAMETER_STRING and "one of: nn, cqr, bll" in s.description
    assert params.boolean("flag").type == ParameterType.PARAMETER_BOOL
    assert params.dynamic_array("list").dynamic_typing


def test_time_messages_round_trip(ros_available):
    from sfc_ros.time import from_time_msg, time_msg_from_ns, to_time_msg

    for t in (0.0, 50.0, 1750.000000001, 123456.789):
        msg = to_time_msg(t)
        assert 0 <= msg.nanosec < 1_000_000_000
        assert from_time_msg(msg) == pytest.approx(t, abs=1e-9)
    assert from_time_msg(time_msg_from_ns(2_500_000_000)) == 2.5


SCRIPT = r"""
import sys, time
from rclpy.node import Node
from sfc_ros.run import run_node
mode = sys.argv[1]
def bad():
    raise ValueError("parameter x=-1 out of range")
class Ready(Node):
    def __init__(self):
        super().__init__("sfc_demo")
        print("ready", flush=True)
def slow():
    print("ready", flush=True)      # still building (a steady state, an NLP) when the signal comes
    time.sleep(3.0)
    return Node("sfc_demo")
class Finaliser:
    def __del__(self):                  # Python only reports what a finaliser raises
        time.sleep(10.0)
def swallowed():
    print("ready", flush=True)
    f = Finaliser()
    del f                               # the signal comes while __del__ sleeps: lost there
    print("built", flush=True)
    return Node("sfc_demo")
def closed(node):
    print("closed", flush=True)
if mode == "config":
    sys.exit(run_node(bad, "sfc_demo"))
if mode == "body":
    sys.exit(run_node(lambda: Node("sfc_demo"), "sfc_demo", body=lambda node: 7))
if mode == "until":
    calls = []
    sys.exit(run_node(lambda: Node("sfc_demo"), "sfc_demo", until=lambda node: calls.append(1) or len(calls) > 3,
                      on_exit=closed))
if mode == "spin":
    sys.exit(run_node(Ready, "sfc_demo", on_exit=closed))
if mode == "spin_until":
    sys.exit(run_node(Ready, "sfc_demo", until=lambda node: False, on_exit=closed))
if mode == "spin_hard":
    sys.exit(run_node(Ready, "sfc_demo", on_exit=closed, hard_exit=True))
if mode == "slow":
    sys.exit(run_node(slow, "sfc_demo"))
if mode == "swallowed":
    sys.exit(run_node(swallowed, "sfc_demo", on_exit=closed))
"""


def _script(mode, domain, **kw):
    env = ros_env(domain)
    env["PYTHONPATH"] = os.path.join(ROOT, "sfc_ros") + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-c", SCRIPT, mode], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.parametrize("mode,code,stdout,stderr", [
    ("config", 2, "", "sfc_demo: configuration error: parameter x=-1 out of range"),
    ("body", 7, "", ""),
    ("until", 0, "closed", ""),
])
def test_run_node_exit_codes_and_messages(ros_available, ros_domain, mode, code, stdout, stderr):
    p = _script(mode, ros_domain)
    out, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert out.strip() == stdout
    assert err.strip() == stderr
    assert "Traceback" not in err


@pytest.mark.parametrize("mode,closed", [("spin", True), ("spin_until", True), ("spin_hard", True),
                                         ("slow", False), ("swallowed", True)])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_run_node_stops_cleanly_on_a_signal(ros_available, ros_domain, mode, closed, sig):
    """SIGINT or SIGTERM while spinning (or while the node is still being built): exit 0, no
    output on stderr, and on_exit ran before the node was destroyed. "swallowed": the signal's
    KeyboardInterrupt lands where Python only reports it (a finaliser here; numba's compiler
    callback in the MPC node): the construction goes on, then the node stops unspun, no report."""
    p = _script(mode, ros_domain)
    try:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        p.send_signal(sig)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert err == ""
    want = ["built"] if mode == "swallowed" else []
    assert out.split() == want + (["closed"] if closed else [])


def test_topic_contract_names_and_qos_match_the_architecture_doc(ros_available):
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from sfc_ros import topics

    doc = open(os.path.join(ROOT, "docs", "architecture.md"), encoding="utf-8").read()
    names = [v for k, v in vars(topics).items() if k.isupper() and isinstance(v, str)]
    assert len(names) == 9 and set(topics.ALL) == set(names)
    for name in names:
        assert f"`{name}`" in doc, f"{name} missing from the topic table"
    v, lat = topics.volatile(7), topics.latched(3)
    assert (v.depth, v.durability, v.reliability) == (7, DurabilityPolicy.VOLATILE, ReliabilityPolicy.RELIABLE)
    assert (lat.depth, lat.durability, lat.reliability) == (3, DurabilityPolicy.TRANSIENT_LOCAL,
                                                             ReliabilityPolicy.RELIABLE)
