"""ROS 2 node: the multi-stage MPC (thin shell over sfc_mpc_node.mpc; no torch on its path).

A :class:`sfc_ros.controller.ControllerNode`: the base subscribes the NARX state and the feed
(verified), answers in lockstep, signs, publishes the setpoint and MpcDiagnostics and gives the
fallback when nothing usable came (its topics and QoS: sfc_ros.controller). What is answered is
:class:`sfc_mpc_node.answer.StateAnswerer`'s: one solve per NARX state; an invalid state, a failed /
non-finite / late solve gives the last good plan's next input (else the safe input), marked
source=fallback with the reason in the diagnostics. Setpoints are signed under the node's name
(sfc_mpc_node) and carry header.frame_id "sfc_mpc".

Parameters: every field of ``MpcConfig`` (sfc_mpc_node.mpc.config: horizon, tree, weights, bounds,
safe input, solver) and of ``MpcNodeConfig`` (sfc_mpc_node.node_config: model_kind, model_path,
w_cryst_source, force_failure, and the controller base's keys and waits), declared from the
dataclasses with their descriptions and ranges (sfc_ros.params.declare_config);
sfc_bringup/config/mpc.yaml lists them at their defaults. Every parameter is read-only at run time
(force_failure, the fault injection, included: sfc_ros.params.lock_parameters). use_sim_time
defaults to true.
"""
from __future__ import annotations

import sys
import time

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    from sfc_contract.controller import Command, ControllerState, Flows
    from sfc_mpc_node.answer import StateAnswerer
    from sfc_mpc_node.mpc import MpcConfig
    from sfc_mpc_node.node_config import MpcNodeConfig
    from sfc_ros import controller
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()


def _command(ans) -> Command:
    """The answerer's Answer as the base's Command (its own fallbacks keep their reason)."""
    reason = (ans.diagnostics.get("fallback_reason") or "fallback") if ans.source == "fallback" else ""
    return Command(Flows(ans.q_pm_m3s, ans.q_air_m3s, ans.q_tm_m3s), ans.diagnostics, reason)


class MpcNode(controller.ControllerNode):
    """See the module docstring."""

    handles_invalid_state = True     # the answerer falls back on them itself
    checks_window = False            # the answerer clips into MpcConfig's box
    frame_id = "sfc_mpc"
    node_name = "sfc_mpc_node"

    def __init__(self, **kwargs):
        super().__init__(self.node_name, config=MpcNodeConfig, also=(MpcConfig,), **kwargs)
        self.node_cfg = self.config
        self.cfg = self.configs[MpcConfig]
        t0 = time.perf_counter()
        self.answerer = StateAnswerer.build(self.cfg, self.node_cfg)
        self.mpc, self.ctrl, self.kind = self.answerer.mpc, self.answerer.ctrl, self.answerer.kind
        self._solved_once = False       # the first solve of this process (a cold start) is logged
        self.get_logger().info(
            f"mpc ready: {self.kind} model {self.node_cfg.artifact_path()}, {self.mpc.n_branches} "
            f"scenario(s), horizon {self.cfg.horizon}, {self.mpc.n_variables} variables, solver "
            f"{self.cfg.solver} ({self.cfg.shooting} shooting, {self.cfg.hessian} Hessian), built in "
            f"{time.perf_counter() - t0:.2f} s")

    @property
    def n_solves(self) -> int:
        return self.answerer.n_solves

    def on_feed(self, msg) -> None:
        self.answerer.on_feed(msg.w_cryst)

    def compute(self, state):
        m = state.message
        ans = self.answerer.answer(self._key(m), step=m.step, y_history=m.y_history, u_history=m.u_history,
                                   w_cryst=m.w_cryst, output_names=m.output_names, input_names=m.input_names,
                                   lag=m.lag, valid=m.valid, reason=m.reason)
        self._warning = ans.warning
        d = ans.diagnostics
        if not self._solved_once and ans.source != "fallback" and d["solver_used"]:
            # the process's first solve has no previous plan to start from (a restart's cost)
            self._solved_once = True
            self.get_logger().info(f"step {ans.step}: first solve of this process, a cold start "
                                   f"({d['solver_used']}, {d['iterations']} iterations, "
                                   f"{1e3 * d['solve_time_s']:.1f} ms)")
        return _command(ans)

    def fallback(self, state, step, reason):
        """The MPC's own fallback: the last good plan's next input, else the safe input; nothing solved."""
        ans = self.answerer.answer_missing(("missing", step), step, reason)
        self._warning = ans.warning
        return _command(ans)

    def log_fallback(self, step, cmd, sp) -> None:
        warning, self._warning = getattr(self, "_warning", None), None
        if warning:
            self.get_logger().warn(warning)

    def state_of(self, msg):
        # the answerer parses the state itself (a malformed one is its marked fallback)
        return ControllerState(step=int(msg.step), stamp_s=0.0, outputs={}, applied={}, w_cryst=float(msg.w_cryst),
                               valid=bool(msg.valid), reason=str(msg.reason), message=msg)


def main(args=None):
    return controller.main(MpcNode, args)


if __name__ == "__main__":
    sys.exit(main())
