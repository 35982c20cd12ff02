"""`ros2 run` compatibility: executables under <prefix>/lib/<pkg>/, packages in the ament index,
and each installed executable starts as a real node (through sfc_ros.launcher, on a private domain)
and stops cleanly on SIGINT."""
from __future__ import annotations

import os
import subprocess
import time

import pytest
from conftest import INSTALL, ROOT

from sfc_ros.launcher import Graph, ros_env

EXECUTABLES = {
    "sfc_plant": ["plant_node"],
    "sfc_estimator": ["estimator_node"],
    "sfc_mpc_node": ["mpc_node", "open_loop_node"],
    "sfc_bags": ["recorder_node", "replay_node"],
    "sfc_testing": ["responder", "demo_publisher", "make_reference", "rogue_publisher", "faulty_controller"],
    "sfc_pid_controller": ["pid_controller"],
}
#: the long-running ones, each a node on the graph (make_reference is a one-shot tool)
NODES = [(p, e) for p, exes in EXECUTABLES.items() for e in exes if e != "make_reference"]
PACKAGES = ["sfc_interfaces", "sfc_contract", "sfc_ros", "sfc_bringup", "sfc_training", *EXECUTABLES]


def test_packages_are_in_the_ament_index(ros_available):
    from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes

    found = get_packages_with_prefixes()
    for pkg in PACKAGES:
        assert pkg in found, f"{pkg} missing from the ament index"
        assert os.path.realpath(get_package_prefix(pkg)) == os.path.realpath(INSTALL)
        assert os.path.isfile(os.path.join(INSTALL, "share", "ament_index", "resource_index", "packages", pkg))
        assert os.path.isfile(os.path.join(INSTALL, "share", pkg, "package.xml"))


@pytest.mark.parametrize("pkg,exe", [(p, e) for p, exes in EXECUTABLES.items() for e in exes])
def test_executable_sits_where_ros2_run_looks(pkg, exe):
    path = os.path.join(INSTALL, "lib", pkg, exe)
    assert os.path.isfile(path) and os.access(path, os.X_OK), f"{path} missing or not executable"


def _node_names(domain: int, timeout: float, wanted: str) -> set[str]:
    """Discover node names on `domain` from a separate process (no shared state with the test)."""
    script = (
        "import sys, time, rclpy\n"
        "rclpy.init(); n = rclpy.create_node('sfc_test_probe'); end = time.monotonic() + %r; names = set()\n"
        "while time.monotonic() < end and %r not in names:\n"
        "    rclpy.spin_once(n, timeout_sec=0.1); names = set(n.get_node_names())\n"
        "print(','.join(sorted(names))); n.destroy_node(); rclpy.try_shutdown()\n" % (timeout, wanted)
    )
    out = subprocess.run(["python", "-c", script], env=ros_env(domain), capture_output=True, text=True,
                         timeout=timeout + 20)
    return set(filter(None, out.stdout.strip().split(",")))


#: what keeps a node running until the test stops it, however long discovery takes on a loaded
#: machine: the replay waits for subscribers to its topics before it plays (none come here; at
#: its recorded pace the 3 s reference bag could otherwise end before the probe sees the node),
#: and so do the demo and rogue publishers (by default they give up after 20 s, exit 3)
PARAMS = {
    "recorder_node": lambda tmp: {"output_dir": f"{tmp}/bag"},
    "replay_node": lambda tmp: {"bag": f"{ROOT}/bags/reference", "wait_for_subscribers_s": 3600.0},
}
ARGS = {"demo_publisher": ["--wait-timeout-s", "3600"], "rogue_publisher": ["--wait-timeout-s", "3600"]}
NODE_NAMES = {"plant_node": "sfc_plant", "estimator_node": "sfc_estimator", "mpc_node": "sfc_mpc_node",
              "open_loop_node": "sfc_open_loop",
              "recorder_node": "sfc_recorder", "replay_node": "sfc_replay", "responder": "sfc_responder",
              "demo_publisher": "sfc_demo_publisher", "rogue_publisher": "sfc_rogue",
              "pid_controller": "sfc_pid", "faulty_controller": "faulty_controller"}
#: exit code on SIGINT: a node stops (0); the demo and rogue publishers had not finished (130)
SIGINT_CODE = {"demo_publisher": 130, "rogue_publisher": 130}


@pytest.mark.parametrize("pkg,exe", NODES)
def test_installed_executable_starts_and_stops_cleanly(ros_available, ros_domain, tmp_path, pkg, exe):
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        node = graph.start(exe, pkg, exe, PARAMS.get(exe, lambda tmp: {})(str(tmp_path)),
                           args=ARGS.get(exe, ()))
        names = _node_names(ros_domain, 120.0, NODE_NAMES[exe])
        assert node.alive(), f"{exe} exited early: {node.tail()}"
        assert NODE_NAMES[exe] in names, f"{exe} not discovered on the graph (saw {names})"
        time.sleep(0.5)
        rc = node.stop(timeout_s=20)
    out = node.output()
    assert rc == SIGINT_CODE.get(exe, 0), f"{exe} exit code {rc}: {out[-2000:]}"
    assert "Traceback" not in out, out[-3000:]
