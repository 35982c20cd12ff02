"""ROS 2 node: the open-loop controller of the paper's third experiment (thin shell over
sfc_mpc_node.mpc.open_loop; no torch on its path).

It takes mpc_node's place in the graph, on the same topics, and is a
:class:`sfc_ros.controller.ControllerNode` as mpc_node is (the base's subscriptions, verification,
lockstep and signing; setpoints signed under the node's name sfc_open_loop; its diagnostics go out
unsigned, as before).

At the first valid NarxState the MPC problem (MpcConfig: the objective, weights, bounds and soft
d90 bound of the closed loop) is solved once with the horizon ``plan_steps`` and w_cryst held at
the value measured then; every later state, valid or not, is answered with the plan's input for
its step, whatever the measurements are.  Diagnostics: the planning answer carries the solver's
status, iterations and wall time; every later one ``status = "open_loop"``, solve time 0, the
plan's predicted d90 from that step on (horizon = the plan's remaining steps).  Warm-up answers
(before the plan) are the safe input, marked fallback, as mpc_node's.

Parameters: every field of ``MpcConfig`` (its ``horizon`` and ``deadline_s`` are replaced by
``plan_steps`` and ``plan_deadline_s``) and of ``OpenLoopNodeConfig`` (sfc_mpc_node.open_loop_config:
model_kind, model_path, w_cryst_source, plan_steps, plan_deadline_s, and the controller base's keys
and waits); sfc_bringup/config/open_loop.yaml lists them at their defaults. use_sim_time defaults
to true.
"""
from __future__ import annotations

import sys
import time

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    from sfc_contract.controller import Command, ControllerState, Flows
    from sfc_contract.narx import DECISION_NAMES, WIRE_FLOW_NAMES
    from sfc_mpc_node.answer import narx_state
    from sfc_mpc_node.mpc import MpcConfig, build_mpc
    from sfc_mpc_node.mpc.open_loop import OpenLoopController
    from sfc_mpc_node.node_config import check_artifact
    from sfc_mpc_node.open_loop_config import OpenLoopNodeConfig
    from sfc_mpc_node.surrogate import load_artifact
    from sfc_ros import controller
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

NODE_NAME = "sfc_open_loop"


class OpenLoopNode(controller.ControllerNode):
    """See the module docstring."""

    handles_invalid_state = True     # answered from the plan (or the safe input before it)
    checks_window = False            # clipped into MpcConfig's box
    signs_diagnostics = False
    node_name = NODE_NAME

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, config=OpenLoopNodeConfig, also=(MpcConfig,), **kwargs)
        self.node_cfg = self.config
        mpc_cfg = self.configs[MpcConfig]
        self.cfg = mpc_cfg.replace(horizon=self.node_cfg.plan_steps, deadline_s=self.node_cfg.plan_deadline_s)
        kind, path = self.node_cfg.model_kind, self.node_cfg.artifact_path()
        art = load_artifact(path)
        check_artifact(art, kind, self.node_cfg.sample_time_s, path)
        self.kind = kind
        t0 = time.perf_counter()
        self.mpc = build_mpc(art, self.cfg)
        self.ctrl = OpenLoopController(self.mpc)
        self.get_logger().info(
            f"open loop ready: {kind} model {path}, {self.mpc.n_branches} scenario(s), plan of "
            f"{self.cfg.horizon} steps, {self.mpc.n_variables} variables, objective {self.cfg.objective}, "
            f"built in {time.perf_counter() - t0:.2f} s")

    def state_of(self, msg):
        return ControllerState(step=int(msg.step), stamp_s=0.0, outputs={}, applied={}, w_cryst=float(msg.w_cryst),
                               valid=bool(msg.valid), reason=str(msg.reason), message=msg)

    def compute(self, state):
        msg = state.message
        try:
            st = narx_state(step=msg.step, y_history=msg.y_history, u_history=msg.u_history,
                            w_cryst=msg.w_cryst, output_names=msg.output_names,
                            input_names=msg.input_names, lag=msg.lag, valid=msg.valid,
                            reason=msg.reason, w_cryst_source=self.node_cfg.w_cryst_source, feed_w=self.feed_w_cryst)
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
        return self._command(dec)

    def fallback(self, state, step, reason):
        dec = self.ctrl.step(None, step=step)
        dec.fallback_reason = str(reason)
        return self._command(dec)

    def _command(self, dec) -> Command:
        q = self.ctrl.clip(dec.q_m3s)          # clip again: never out of bounds, never NaN
        flows = dict(zip(DECISION_NAMES, map(float, q)))       # by name: no index order
        d90 = dec.predicted_d90_m
        diagnostics = {
            "model_kind": self.kind, "success": bool(dec.success), "fallback": bool(dec.fallback),
            "status": str(dec.status), "solver_used": "", "fallback_reason": str(dec.fallback_reason),
            "solve_time_s": float(dec.solve_time_s), "iterations": max(0, int(dec.iterations)),
            "cost": float(dec.cost), "stage_cost": float(dec.stage_cost),
            "n_scenarios": int(d90.shape[0]) if d90.size else int(self.mpc.n_branches),
            "horizon": int(d90.shape[1]) if d90.size else 0,
            "predicted_d90_m": [float(v) for v in d90.reshape(-1)] if d90.size else [],
            "d90_max_m": float(self.cfg.d90_max_m), "backoff_m": float(dec.backoff_m)}
        return Command(Flows(*(flows[n] for n in WIRE_FLOW_NAMES)), diagnostics,
                       (str(dec.fallback_reason) or "fallback") if dec.fallback else "")

    def log_fallback(self, step, cmd, sp) -> None:
        if self.ctrl.plan is not None:          # warm-up answers (before the plan) are not logged
            super().log_fallback(step, cmd, sp)


def main(args=None):
    return controller.main(OpenLoopNode, args)


if __name__ == "__main__":
    sys.exit(main())
