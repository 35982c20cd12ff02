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
    from sfc_mpc_node.inputs import controller_inputs, subscribe_state
    from sfc_mpc_node.mpc import MpcConfig
    from sfc_mpc_node.node_config import MpcNodeConfig
    from sfc_ros import topics
    from sfc_ros.authority import setpoint_signer, sign_setpoint
    from sfc_ros.params import declare_config
    from sfc_ros.readiness import WhenMatched
    from sfc_ros.run import run_node
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

# publishers keep more: a recorder stalled by a flood on /sfc/setpoint can recover the backlog
QOS_SETPOINT_PUB = topics.latched(topics.LATCHED_PUBLISH_DEPTH)
# transient local: a restarted recorder gets what it missed from the writer's history
QOS_DIAG_PUB = topics.latched(topics.PUBLISH_DEPTH)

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
        self.cfg = declare_config(self, MpcConfig, last=True)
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
        # (sfc_mpc_node.inputs, shared with open_loop_node: the callbacks see only what the
        # estimator / the plant signed; the states of one take come as one list)
        self.auth, self._state_sub = controller_inputs(self, self.node_cfg, self._on_states, self._on_feed,
                                                       state_later=True)

        def subscribe():
            self._state_sub = subscribe_state(self.auth, self._on_states)

        # the state once the setpoint's and the diagnostics' readers are matched (sfc_ros.readiness)
        nc = self.node_cfg
        self._ready = WhenMatched(self, [(TOPIC_SETPOINT, self.pub_sp, nc.startup_min_setpoint_subscribers),
                                         (TOPIC_DIAG, self.pub_diag, nc.startup_min_diagnostics_subscribers)],
                                  nc.startup_match_timeout_s, subscribe, clock=self.auth.steady_clock)
        # nothing valid: a step whose authenticated feed came, with forged / replayed states refused
        # but no authenticated state for it within state_wait_timeout_s, is answered with the
        # fallback (the step and stamp are the plant's feed's, never a refused sample's)
        self._waiting = None            # (step, stamp, steady time) of the newest authenticated feed
        self._answered_step = -1        # the highest step answered (a state or a fallback)
        self._solved_once = False       # the first solve of this process (a cold start) is logged
        self._answered_step_was_fallback = False
        self._refused_at_answer = 0     # refused states (alarm categories) when it was answered
        self._missing_timer = self.create_timer(0.1, self._check_missing, clock=self.auth.steady_clock)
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
        if int(msg.step) > self._answered_step:
            self._waiting = (int(msg.step), msg.header.stamp, time.monotonic())

    def _refused_states(self) -> int:
        v = self.auth.verifier
        if v is None:
            return 0
        return sum(n for (kind, cat), n in v.refused.items() if kind == la.NARX_STATE and cat in la.ALARM_CATEGORIES)

    def _check_missing(self):
        """Answer the waited-for step with the fallback when nothing valid came for it (above)."""
        if self._waiting is None:
            return
        step, stamp, since = self._waiting
        if step <= self._answered_step:
            self._waiting = None
            return
        refused = self._refused_states() - self._refused_at_answer
        if refused <= 0 or time.monotonic() - since < self.node_cfg.state_wait_timeout_s:
            return
        # the executor runs timers first: take what the readers hold before deciding (a genuine state
        # queued behind a long solve is answered, not overtaken by the fallback)
        self.auth.poll_inputs(budget_s=0.0)
        if self._waiting is None or self._waiting[0] <= self._answered_step:
            self._waiting = None
            return
        refused = self._refused_states() - self._refused_at_answer
        self._waiting = None
        reason = (f"{la.NO_AUTHENTICATED_STATE} for step {step} within {self.node_cfg.state_wait_timeout_s:g} s "
                  f"({refused} forged / replayed refused)")
        ans = self.answerer.answer_missing(("missing", step), step, reason)
        self._answered(step)
        self._publish(stamp, ans)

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
        if int(msg.step) <= self._answered_step and self._answered_step_was_fallback:
            self.get_logger().warn(f"NarxState of step {msg.step} after its fallback answer: not answered again")
            return
        ans = self.answerer.answer(self._key(msg), step=msg.step, y_history=msg.y_history,
                                   u_history=msg.u_history, w_cryst=msg.w_cryst,
                                   output_names=msg.output_names, input_names=msg.input_names,
                                   lag=msg.lag, valid=msg.valid, reason=msg.reason)
        self._answered(int(msg.step), fallback=False)
        self._publish(msg.header.stamp, ans)

    def _answered(self, step: int, fallback: bool = True) -> None:
        if step >= self._answered_step:
            self._answered_step = step
            self._answered_step_was_fallback = fallback
        self._refused_at_answer = self._refused_states()

    def _publish(self, stamp, ans):
        sp = FlowSetpoint()
        sp.header.stamp = stamp
        sp.header.frame_id = "sfc_mpc"
        sp.step = int(ans.step)
        sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s = ans.q_pm_m3s, ans.q_air_m3s, ans.q_tm_m3s
        sp.source = FlowSetpoint.SOURCE_FALLBACK if ans.source == "fallback" else FlowSetpoint.SOURCE_MPC
        self.pub_sp.publish(sign_setpoint(sp, self.signer))
        dm = MpcDiagnostics()
        dm.header.stamp = stamp
        dm.header.frame_id = "sfc_mpc"
        for name, value in ans.diagnostics.items():
            setattr(dm, name, value)
        self.auth.stamp_s = stamp.sec + stamp.nanosec * 1e-9
        self.pub_diag.publish(self.auth.sign(la.MPC_DIAGNOSTICS, dm))
        if ans.warning:
            self.get_logger().warn(ans.warning)
        if not self._solved_once and ans.source != "fallback" and dm.solver_used:
            # the process's first solve has no previous plan to start from (a restart's cost)
            self._solved_once = True
            self.get_logger().info(f"step {ans.step}: first solve of this process, a cold start "
                                   f"({dm.solver_used}, {dm.iterations} iterations, {1e3 * dm.solve_time_s:.1f} ms)")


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
