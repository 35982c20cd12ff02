"""ROS 2 node: the multi-stage MPC (thin shell over sfc_mpc_node.mpc; no torch on its path).

Subscribes  /sfc/estimator/narx_state  NarxState      reliable, depth 10 (volatile: matches the
                                                      estimator's publisher and any latched one)
            /sfc/plant/feed            FeedCondition  reliable, transient local
Publishes   /sfc/setpoint              FlowSetpoint   reliable, transient local, depth 10
                                                      (header.stamp = the NarxState stamp,
                                                      step = its step, source mpc | fallback;
                                                      signed with authority_key_file under the
                                                      node's name, docs/authority.md)
            /sfc/mpc/diagnostics       MpcDiagnostics reliable, depth 10

One solve per received NarxState.  The published flows are always finite and inside the input
box: an invalid state, a failed / non-finite / late solve gives the last good plan's next input
(else the safe input), marked source=fallback with the reason in the diagnostics.

Parameters: every field of ``MpcConfig`` (sfc_mpc_node.mpc.config: horizon, tree, weights, bounds,
safe input, solver) and of ``MpcNodeConfig`` (sfc_mpc_node.node_config: model_kind, model_path,
w_cryst_source, force_failure), declared from the dataclasses with their descriptions and ranges
(sfc_ros.params.declare_config); sfc_bringup/config/mpc.yaml lists them at their defaults.
Every parameter is read-only at run time (force_failure, the fault injection, included:
sfc_ros.params.lock_parameters). use_sim_time defaults to true.
"""
from __future__ import annotations

import sys
import time

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from sfc_contract import loop_auth as la
    from sfc_interfaces.msg import FeedCondition, FlowSetpoint, MpcDiagnostics, NarxState
    from sfc_mpc_node.answer import StateAnswerer
    from sfc_mpc_node.mpc import MpcConfig
    from sfc_mpc_node.node_config import MpcNodeConfig
    from sfc_ros import topics
    from sfc_ros.authority import setpoint_signer, sign_setpoint
    from sfc_ros.input_auth import NodeAuth
    from sfc_ros.params import declare_config
    from sfc_ros.run import run_node
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

# keep every sample: forged states / feeds from another writer are refused after verification and
# must not evict the producer's from the reader's history (docs/authority.md)
QOS_STATE = topics.volatile_keep_all()
QOS_LATCHED = topics.latched_keep_all()
# publishers keep more: a recorder stalled by a flood on /sfc/setpoint can recover the backlog
QOS_SETPOINT_PUB = topics.latched(topics.LATCHED_PUBLISH_DEPTH)
QOS_DIAG_PUB = topics.volatile(topics.PUBLISH_DEPTH)

TOPIC_STATE = topics.NARX_STATE
TOPIC_FEED = topics.FEED
TOPIC_SETPOINT = topics.SETPOINT
TOPIC_DIAG = topics.MPC_DIAGNOSTICS


class MpcNode(Node):
    """See the module docstring. What is answered and how is
    :class:`sfc_mpc_node.answer.StateAnswerer`'s; this node turns messages into its calls and its
    answers into signed messages."""

    def __init__(self, **kwargs):
        super().__init__("sfc_mpc_node", **kwargs)
        self.node_cfg = declare_config(self, MpcNodeConfig)
        self.cfg = declare_config(self, MpcConfig)
        # every setpoint is signed (fallbacks too); a bad key file fails here, before the NLP is built
        self.signer = setpoint_signer(self, self.node_cfg.authority_key_file)
        t0 = time.perf_counter()
        self.answerer = StateAnswerer.build(self.cfg, self.node_cfg)
        self.mpc, self.ctrl, self.kind = self.answerer.mpc, self.answerer.ctrl, self.answerer.kind
        self.pub_sp = self.create_publisher(FlowSetpoint, TOPIC_SETPOINT, QOS_SETPOINT_PUB)
        self.pub_diag = self.create_publisher(MpcDiagnostics, TOPIC_DIAG, QOS_DIAG_PUB)
        # producer authentication (docs/authority.md): the estimator's state and the plant's feed are
        # verified before use (a refused state is not answered: as if it had not arrived), the
        # diagnostics are signed with the node's own key
        nc = self.node_cfg
        self.auth = NodeAuth(self, nc.authority_keyring_file, la.MPC_ID,
                             trusted={la.NARX_STATE: (TOPIC_STATE, nc.authority_estimator_id),
                                      la.FEED: (TOPIC_FEED, nc.authority_plant_id)})
        # (the subscriptions verify: the callbacks see only what the estimator / the plant signed;
        # the states queued at a wake-up come as one list)
        self._state_sub = self.auth.subscribe(NarxState, TOPIC_STATE, self._on_states, QOS_STATE,
                                              kind=la.NARX_STATE, batch=True)
        self.auth.subscribe(FeedCondition, TOPIC_FEED, self._on_feed, QOS_LATCHED, kind=la.FEED)
        self.get_logger().info(
            f"mpc ready: {self.kind} model {self.node_cfg.artifact_path()}, {self.mpc.n_branches} "
            f"scenario(s), horizon {self.cfg.horizon}, {self.mpc.n_variables} variables, solver "
            f"{self.cfg.solver} ({self.cfg.shooting} shooting, {self.cfg.hessian} Hessian), built in "
            f"{time.perf_counter() - t0:.2f} s")

    @property
    def n_solves(self) -> int:
        return self.answerer.n_solves

    # ------------------------------------------------------------------------------------------
    def _on_feed(self, msg: FeedCondition):
        self.answerer.on_feed(msg.w_cryst)

    @staticmethod
    def _key(msg: NarxState):
        return (int(msg.step), msg.header.stamp.sec, msg.header.stamp.nanosec)

    def _on_states(self, queued):
        # after a stall (the node stopped, a long solve) several states may be queued, and
        # answering a stale one costs the plant a miss: of the verified states of this wake-up
        # (sfc_ros.input_auth: a forged / replayed one never gets here), answer the newest
        chosen, _skipped, line = self.answerer.pick([(int(m.step), self._key(m)) for m in queued])
        if line:
            self.get_logger().warn(line)
        if chosen is None:
            return
        msg = queued[chosen]
        ans = self.answerer.answer(self._key(msg), step=msg.step, y_history=msg.y_history,
                                   u_history=msg.u_history, w_cryst=msg.w_cryst,
                                   output_names=msg.output_names, input_names=msg.input_names,
                                   lag=msg.lag, valid=msg.valid, reason=msg.reason)
        self._publish(msg, ans)

    def _publish(self, msg: NarxState, ans):
        sp = FlowSetpoint()
        sp.header.stamp = msg.header.stamp
        sp.header.frame_id = "sfc_mpc"
        sp.step = int(ans.step)
        sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s = ans.q_pm_m3s, ans.q_air_m3s, ans.q_tm_m3s
        sp.source = FlowSetpoint.SOURCE_FALLBACK if ans.source == "fallback" else FlowSetpoint.SOURCE_MPC
        self.pub_sp.publish(sign_setpoint(sp, self.signer))
        dm = MpcDiagnostics()
        dm.header.stamp = msg.header.stamp
        dm.header.frame_id = "sfc_mpc"
        for name, value in ans.diagnostics.items():
            setattr(dm, name, value)
        self.auth.stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.pub_diag.publish(self.auth.sign(la.MPC_DIAGNOSTICS, dm))
        if ans.warning:
            self.get_logger().warn(ans.warning)


def _sim_time_given(argv) -> bool:
    """True when use_sim_time is set on the command line or in a --params-file."""
    argv = list(argv or [])
    for i, a in enumerate(argv):
        if "use_sim_time" in a:
            return True
        if a == "--params-file" and i + 1 < len(argv):
            try:
                with open(argv[i + 1]) as f:
                    if "use_sim_time" in f.read():
                        return True
            except OSError:
                pass
    return False


def main(args=None):
    argv = sys.argv if args is None else args

    def make_node():
        overrides = [] if _sim_time_given(argv) else [Parameter("use_sim_time", value=True)]
        return MpcNode(parameter_overrides=overrides)

    return run_node(make_node, "sfc_mpc_node", argv, hard_exit=True, config_errors=(ValueError, TypeError, OSError))


if __name__ == "__main__":
    sys.exit(main())
