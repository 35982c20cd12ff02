"""ROS 2 node: the open-loop controller of the paper's third experiment (thin shell over
sfc_mpc_node.mpc.open_loop; no torch on its path).

It takes mpc_node's place in the graph, on the same topics:

Subscribes  /sfc/estimator/narx_state  NarxState      reliable, keep all (volatile)
            /sfc/plant/feed            FeedCondition  reliable, transient local, keep all
                                                      (both verified before use with
                                                      authority_keyring_file, as mpc_node's:
                                                      sfc_mpc_node.inputs)
Publishes   /sfc/setpoint              FlowSetpoint   reliable, transient local, depth 10
                                                      (header.stamp = the NarxState stamp,
                                                      step = its step, source mpc | fallback;
                                                      signed with authority_key_file under the
                                                      node's name sfc_open_loop, as mpc_node's)
            /sfc/mpc/diagnostics       MpcDiagnostics reliable, depth 10, one per answer

At the first valid NarxState the MPC problem (MpcConfig: the objective, weights, bounds and soft
d90 bound of the closed loop) is solved once with the horizon ``plan_steps`` and w_cryst held at
the value measured then; every later state, valid or not, is answered with the plan's input for
its step, whatever the measurements are.  Diagnostics: the planning answer carries the solver's
status, iterations and wall time; every later one ``status = "open_loop"``, solve time 0, the
plan's predicted d90 from that step on (horizon = the plan's remaining steps).  Warm-up answers
(before the plan) are the safe input, marked fallback, as mpc_node's.

Parameters: every field of ``MpcConfig`` (its ``horizon`` and ``deadline_s`` are replaced by
``plan_steps`` and ``plan_deadline_s``) and of ``OpenLoopNodeConfig`` (sfc_mpc_node.open_loop_config:
model_kind, model_path, w_cryst_source, plan_steps, plan_deadline_s, authority_key_file,
authority_keyring_file, authority_estimator_id, authority_plant_id);
sfc_bringup/config/open_loop.yaml lists them at their defaults. use_sim_time defaults to true.
"""
from __future__ import annotations

import math
import sys
import time

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from sfc_contract.narx import DECISION_NAMES, WIRE_FLOW_NAMES
    from sfc_contract.units import m3s_to_ml_min
    from sfc_interfaces.msg import FeedCondition, FlowSetpoint, MpcDiagnostics, NarxState
    from sfc_mpc_node.answer import narx_state
    from sfc_mpc_node.inputs import controller_inputs
    from sfc_mpc_node.mpc import MpcConfig, build_mpc
    from sfc_mpc_node.mpc.open_loop import OpenLoopController
    from sfc_mpc_node.mpc_node import _sim_time_given
    from sfc_mpc_node.node_config import check_artifact
    from sfc_mpc_node.open_loop_config import OpenLoopNodeConfig
    from sfc_mpc_node.surrogate import load_artifact
    from sfc_ros import topics
    from sfc_ros.authority import setpoint_signer, sign_setpoint
    from sfc_ros.params import declare_config
    from sfc_ros.run import run_node
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

QOS_STATE = topics.latched(topics.PUBLISH_DEPTH)   # history for a restarted recorder
QOS_LATCHED = topics.latched(10)
NODE_NAME = "sfc_open_loop"


def setpoint_message(answering: NarxState, q, fallback: bool) -> FlowSetpoint:
    """The FlowSetpoint answering a NarxState message with flows q (decision order, DECISION_NAMES)."""
    sp = FlowSetpoint()
    sp.header.stamp = answering.header.stamp
    sp.header.frame_id = NODE_NAME
    sp.step = int(answering.step)
    for name, value in zip(DECISION_NAMES, q):       # by name: no index order
        setattr(sp, name, float(value))
    sp.source = FlowSetpoint.SOURCE_FALLBACK if fallback else FlowSetpoint.SOURCE_MPC
    return sp


class OpenLoopNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.node_cfg = declare_config(self, OpenLoopNodeConfig)
        mpc_cfg = declare_config(self, MpcConfig, last=True)
        self.cfg = mpc_cfg.replace(horizon=self.node_cfg.plan_steps, deadline_s=self.node_cfg.plan_deadline_s)
        kind, path = self.node_cfg.model_kind, self.node_cfg.artifact_path()
        art = load_artifact(path)
        check_artifact(art, kind, self.node_cfg.sample_time_s, path)
        self.kind = kind
        self.w_source = self.node_cfg.w_cryst_source
        self.signer = setpoint_signer(self, self.node_cfg.authority_key_file)   # docs/authority.md
        t0 = time.perf_counter()
        self.mpc = build_mpc(art, self.cfg)
        self.ctrl = OpenLoopController(self.mpc)
        self.feed_w = None
        self.pub_sp = self.create_publisher(FlowSetpoint, topics.SETPOINT, QOS_LATCHED)
        self.pub_diag = self.create_publisher(MpcDiagnostics, topics.MPC_DIAGNOSTICS, QOS_STATE)
        # the state and the feed verified before use, as mpc_node's (sfc_mpc_node.inputs; docs/authority.md)
        self.auth, _ = controller_inputs(self, self.node_cfg, self._on_state, self._on_feed, own_id=None,
                                         batch=False)
        self.get_logger().info(
            f"open loop ready: {kind} model {path}, {self.mpc.n_branches} scenario(s), plan of "
            f"{self.cfg.horizon} steps, {self.mpc.n_variables} variables, objective {self.cfg.objective}, "
            f"built in {time.perf_counter() - t0:.2f} s")

    # ------------------------------------------------------------------------------------------
    def _on_feed(self, msg: FeedCondition):
        if math.isfinite(msg.w_cryst):
            self.feed_w = float(msg.w_cryst)

    def _on_state(self, msg: NarxState):
        try:
            st = narx_state(step=msg.step, y_history=msg.y_history, u_history=msg.u_history,
                            w_cryst=msg.w_cryst, output_names=msg.output_names,
                            input_names=msg.input_names, lag=msg.lag, valid=msg.valid,
                            reason=msg.reason, w_cryst_source=self.w_source, feed_w=self.feed_w)
        except ValueError as exc:
            st = None
            self.get_logger().warn(f"bad NarxState at step {msg.step}: {exc}")
        had_plan = self.ctrl.plan is not None
        dec = self.ctrl.step(st, step=msg.step)
        if st is None and dec.fallback:
            dec.fallback_reason = "malformed NarxState"
        if not had_plan and self.ctrl.plan is not None:
            self.get_logger().info(
                f"open-loop plan: {self.ctrl.plan_steps} steps from step {self.ctrl.plan_step}, w_cryst "
                f"held at {self.ctrl.w_cryst_plan:g}, {dec.status} in {dec.iterations} iterations, "
                f"{dec.solve_time_s:.2f} s")
        self._publish(msg, dec)

    def _send_setpoint(self, sp: FlowSetpoint) -> None:
        """Every FlowSetpoint of this node leaves through here (signed)."""
        self.pub_sp.publish(sign_setpoint(sp, self.signer))

    def _publish(self, msg: NarxState, dec):
        q = self.ctrl.clip(dec.q_m3s)          # clip again: never out of bounds, never NaN
        sp = setpoint_message(msg, q, dec.fallback)
        self._send_setpoint(sp)
        dm = MpcDiagnostics()
        dm.header.stamp = msg.header.stamp
        dm.header.frame_id = NODE_NAME
        dm.step = int(msg.step)
        dm.model_kind = self.kind
        dm.success = bool(dec.success)
        dm.fallback = bool(dec.fallback)
        dm.status = str(dec.status)
        dm.fallback_reason = str(dec.fallback_reason)
        dm.solve_time_s = float(dec.solve_time_s)
        dm.iterations = max(0, int(dec.iterations))
        dm.cost = float(dec.cost)
        dm.stage_cost = float(dec.stage_cost)
        d90 = dec.predicted_d90_m
        dm.n_scenarios = int(d90.shape[0]) if d90.size else int(self.mpc.n_branches)
        dm.horizon = int(d90.shape[1]) if d90.size else 0
        dm.predicted_d90_m = [float(v) for v in d90.reshape(-1)] if d90.size else []
        dm.d90_max_m = float(self.cfg.d90_max_m)
        dm.backoff_m = float(dec.backoff_m)
        dm.q_pm_m3s, dm.q_tm_m3s, dm.q_air_m3s = sp.q_pm_m3s, sp.q_tm_m3s, sp.q_air_m3s
        self.pub_diag.publish(dm)
        if dec.fallback and self.ctrl.plan is not None:
            self.get_logger().warn(f"step {msg.step}: fallback ({dec.fallback_reason}) -> "
                                   + "/".join(f"{m3s_to_ml_min(getattr(sp, n)):.2f}" for n in WIRE_FLOW_NAMES)
                                   + " mL/min (pm/air/tm)")


def main(args=None):
    argv = sys.argv if args is None else args

    def make_node():
        overrides = [] if _sim_time_given(argv) else [Parameter("use_sim_time", value=True)]
        return OpenLoopNode(parameter_overrides=overrides)

    return run_node(make_node, NODE_NAME, argv, hard_exit=True, config_errors=(ValueError, TypeError, OSError))


if __name__ == "__main__":
    sys.exit(main())
