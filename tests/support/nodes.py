"""Helpers for tests that run node processes through sfc_ros.launcher."""
from __future__ import annotations

import signal


def stop_clean(node, timeout_s: float = 10.0) -> str:
    """Stop a node process (SIGINT; it may have exited already) and check that it exited 0
    without a traceback; its output (stdout and stderr)."""
    rc = node.stop(signal.SIGINT, timeout_s=timeout_s)
    text = node.output()
    assert rc != -signal.SIGKILL, f"{node.name} did not exit within {timeout_s} s of SIGINT:\n{text[-3000:]}"
    assert "Traceback" not in text, f"{node.name} printed a traceback:\n{text[-3000:]}"
    assert rc == 0, f"{node.name} exited with {rc}:\n{text[-3000:]}"
    return text


def scenario_file(directory, switch_after: int, name: str = "test_short") -> str:
    """case study 1's scenario (sfc_bringup/scenarios/case_study_1.yaml) with the w_cryst step
    after ``switch_after`` control steps, written to ``directory``; its path (for --scenario)."""
    import os

    import yaml

    from sfc_contract.paths import bringup_file
    from sfc_contract.scenario import load_scenario

    doc = yaml.safe_load(bringup_file("scenarios", "case_study_1.yaml").read_text())
    doc["name"] = name
    doc["description"] = f"case study 1 with the w_cryst step after {switch_after} control steps"
    doc["w_cryst_schedule"][0]["after_control_steps"] = int(switch_after)
    path = os.path.join(str(directory), f"{name}.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump(doc, fh, sort_keys=False)
    load_scenario(path)           # valid
    return path


class ControllerProbe:
    """What stands around a controller node (mpc_node, open_loop_node) in these tests: an rclpy node
    in its own context on ``domain`` that publishes NarxState and FeedCondition and collects the
    FlowSetpoints (``sps``) and MpcDiagnostics (``diags``) the controller answers with, on the
    graph's topics and QoS. ``proc``: the controller's NodeProcess (its output goes into a failure)."""

    def __init__(self, domain: int, name: str, proc, state_type=None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from sfc_contract import topics
        from sfc_interfaces.msg import FeedCondition, FlowSetpoint, MpcDiagnostics, NarxState
        from sfc_ros import topics as qos

        self.proc = proc
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.sps, self.diags = [], []
        self.node.create_subscription(FlowSetpoint, topics.SETPOINT, self.sps.append, qos.latched(10))
        self.node.create_subscription(MpcDiagnostics, topics.MPC_DIAGNOSTICS, self.diags.append,
                                      qos.volatile(10))
        self.pub = self.node.create_publisher(state_type or NarxState, topics.NARX_STATE, qos.volatile(10))
        self.feed = self.node.create_publisher(FeedCondition, topics.FEED, qos.latched(10))

    def publish_feed(self, w_cryst: float) -> None:
        """The plant's feed condition: ``w_cryst`` and the nominal inlet (0.19 kg/kg, 323.15 K)."""
        from sfc_interfaces.msg import FeedCondition

        fm = FeedCondition()
        fm.w_cryst, fm.c_in_kgkg, fm.t_pm_in_k, fm.t_tm_in_k = float(w_cryst), 0.19, 323.15, 323.15
        self.feed.publish(fm)

    def spin_until(self, pred, timeout: float, what: str) -> None:
        """Spin until ``pred()``; AssertionError naming ``what`` (and the controller's output) when
        the controller exits first or the budget ``timeout`` [s] is spent (a budget, not a figure)."""
        import time

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)
            if pred():
                return
            if not self.proc.alive():
                break
        raise AssertionError(f"no {what}; node output:\n{self.proc.tail()}")

    def close(self) -> None:
        import rclpy

        self.ex.shutdown(timeout_sec=0.1)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def start_signed_plant(graph, scenario, key_file: str, keyring_file: str, lockstep_timeout_s: float):
    """The plant of an authenticated-loop test (estimator, MPC and a recorder named sfc_recorder
    beside it): the scenario's parameters, the command authority and key ring, and step 0 only once
    the estimator and the recorder are subscribed by name (a rogue reading the outlet makes a count
    of subscribers too)."""
    from sfc_contract.graph import plant_startup_gate
    from sfc_contract.paths import bringup_file

    return graph.start("plant", "sfc_plant", "plant_node",
                       dict(scenario.plant_parameters(), **plant_startup_gate(["recorder"]),
                            startup_timeout_s=120.0,
                            startup_settle_s=1.0, exit_linger_s=1.5, lockstep_timeout_s=lockstep_timeout_s,
                            authority_key_file=key_file, authority_keyring_file=keyring_file),
                       params_files=[str(bringup_file("config", "plant.yaml"))])
