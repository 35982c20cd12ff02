"""A node subscribes to what triggers it only once its outputs have their readers (sfc_ros.readiness):
the estimator subscribes to the outlet once its NARX state has the wanted matched readers, and the
MPC subscribes to the state once its setpoint and diagnostics have theirs. Without those readers, a
node subscribes after its timeout and names what was missing. sfc run sets the counts, from the
controller, the plant and the listeners (sfc_contract.graph). Across a lossy link, the recorder
otherwise missed host B's first samples (tests/test_two_hosts.py, 30 % loss). Real node processes on
a private domain."""
from __future__ import annotations

import time

import pytest

from sfc_contract import topics
from sfc_contract.paths import bringup_file, model_path
from sfc_ros.launcher import Graph

pytestmark = pytest.mark.ros


class _Graph:
    """An rclpy node in its own context on ``domain``, to look at the graph and to be a reader."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("sfc_test_readiness", context=self.ctx)

    def subscribed(self, topic: str, node_name: str) -> bool:
        return any(i.node_name == node_name for i in self.node.get_subscriptions_info_by_topic(topic))

    def wait(self, pred, timeout_s: float, what: str, proc) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if pred():
                return
            if not proc.alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"{what}; node output:\n{proc.tail()}")

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def test_estimator_subscribes_its_inputs_once_its_state_has_its_readers(tmp_path, ros_domain):
    from sfc_interfaces.msg import NarxState
    from sfc_ros import topics as qos

    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        est = graph.start("estimator", "sfc_estimator", "estimator_node",
                          {"startup_min_state_subscribers": 1, "startup_match_timeout_s": 600.0},
                          params_files=[str(bringup_file("config", "estimator.yaml"))])
        g = _Graph(ros_domain)
        try:
            g.wait(lambda: "estimator ready" in est.output(), 60, "estimator not started", est)
            # its state writer has no reader yet: it does not subscribe to the outlet (nor the feed)
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                assert not g.subscribed(topics.OUTLET, "sfc_estimator"), est.tail()
                assert not g.subscribed(topics.FEED, "sfc_estimator"), est.tail()
                time.sleep(0.1)
            g.node.create_subscription(NarxState, topics.NARX_STATE, lambda m: None, qos.volatile(10))
            g.wait(lambda: g.subscribed(topics.OUTLET, "sfc_estimator") and g.subscribed(topics.FEED, "sfc_estimator"),
                   60, "the estimator did not subscribe to its inputs once its state had a reader", est)
            assert "outputs matched their readers" in est.output()
            assert "/sfc/estimator/narx_state 1" in est.output()
        finally:
            g.close()


def test_mpc_subscribes_the_state_after_its_timeout_and_names_the_missing_readers(tmp_path, ros_domain):
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        mpc = graph.start("mpc", "sfc_mpc_node", "mpc_node",
                          {"model_kind": "nn", "model_path": str(model_path("nn")), "horizon": 6,
                           "startup_min_setpoint_subscribers": 1, "startup_min_diagnostics_subscribers": 1,
                           "startup_match_timeout_s": 2.0},
                          params_files=[str(bringup_file("config", "mpc.yaml"))])
        g = _Graph(ros_domain)
        try:
            g.wait(lambda: "mpc ready" in mpc.output(), 120, "mpc not started", mpc)
            g.wait(lambda: g.subscribed(topics.NARX_STATE, "sfc_mpc_node"), 60,
                   "the MPC did not subscribe to the state after its timeout", mpc)
            out = mpc.output()
            assert "without all the readers of its outputs" in out
            assert "/sfc/setpoint: 0 of 1 readers" in out and "/sfc/mpc/diagnostics: 0 of 1 readers" in out
        finally:
            g.close()
