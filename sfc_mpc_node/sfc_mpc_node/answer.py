"""How the MPC node answers a NARX state (no ROS import): the node and the in-process closed loop
(sfc_experiments.inprocess) both run this.

Per state: take the newest of what is queued (a backlog after a stall is skipped, a repeat of the
state answered last is not answered again), rebuild the :class:`sfc_contract.narx.NarxState`,
take w_cryst from the state or the latest feed (``w_cryst_source``), let the controller decide
(:class:`sfc_mpc_node.mpc.MpcController`: a failed / late / invalid-state solve gives a marked
fallback), clip into the input box and give the setpoint in wire order with the diagnostics
(the fields of ``sfc_interfaces/MpcDiagnostics``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, Hashable, List, Optional, Sequence, Tuple

from sfc_contract import narx
from sfc_contract.controller import pick_newest
from sfc_contract.narx import DECISION_NAMES, WIRE_FLOW_NAMES
from sfc_contract.units import m3s_to_ml_min

from .mpc import MpcConfig, MpcController, build_mpc
from .node_config import MpcNodeConfig, check_artifact

SOURCE_MPC = "mpc"
SOURCE_FALLBACK = "fallback"


@dataclass
class Answer:
    """The setpoint of one step (flows in m^3/s) and its diagnostics."""

    step: int
    q_pm_m3s: float
    q_air_m3s: float
    q_tm_m3s: float
    source: str                      # mpc | fallback
    diagnostics: Dict[str, Any]      # MpcDiagnostics fields (no header)
    warning: Optional[str] = None    # a line for the log (fallbacks)


def narx_state(*, step: int, y_history, u_history, w_cryst: float, output_names: Sequence[str],
               input_names: Sequence[str], lag: int, valid: bool, reason: str, w_cryst_source: str,
               feed_w: Optional[float]) -> narx.NarxState:
    """The NarxState of a message's fields, w_cryst taken from the latest feed when
    ``w_cryst_source`` is 'feed' (or when the state's is not finite). ValueError when malformed."""
    st = narx.NarxState.from_flat(y_history, u_history, w_cryst, list(output_names), list(input_names),
                                  lag=lag, step=step, valid=valid, reason=reason)
    if feed_w is not None and (w_cryst_source == "feed" or not math.isfinite(st.w_cryst)):
        st.w_cryst = feed_w
    return st


class StateAnswerer:
    """The controller of one node with its state handling."""

    def __init__(self, mpc, cfg: MpcConfig, node_cfg: MpcNodeConfig):
        self.mpc = mpc
        self.cfg = cfg
        self.node_cfg = node_cfg
        self.kind = node_cfg.model_kind
        self.ctrl = MpcController(mpc)
        self.ctrl.force_failure = node_cfg.force_failure
        self.feed_w: Optional[float] = None
        self.answered: Optional[Hashable] = None     # key of the last state answered
        self.n_solves = 0
        self.stale_skipped = 0

    @classmethod
    def build(cls, cfg: MpcConfig, node_cfg: MpcNodeConfig, artifact=None) -> "StateAnswerer":
        """Load the artifact (unless given), check its kind, build the NLP once."""
        from .surrogate import load_artifact

        path = node_cfg.artifact_path()
        art = artifact if artifact is not None else load_artifact(path)
        check_artifact(art, node_cfg.model_kind, node_cfg.sample_time_s, path)
        return cls(build_mpc(art, cfg), cfg, node_cfg)

    # ------------------------------------------------------------------------------ inputs
    def on_feed(self, w_cryst: float) -> None:
        if math.isfinite(w_cryst):
            self.feed_w = float(w_cryst)

    def pick(self, queued: Sequence[Tuple[int, Hashable]]) -> Tuple[Optional[int], List[int], Optional[str]]:
        """Of the states queued now, as (step, key) in arrival order, the index of the one to
        answer: the newest (highest step; the later one of equal steps), None when it is the state
        answered last. Also the steps skipped and a log line when any were."""
        chosen, skipped, line = pick_newest(queued, self.answered)     # the one rule of every controller
        self.stale_skipped += len(skipped)
        return chosen, skipped, line

    # ------------------------------------------------------------------------------ answer
    def answer(self, key: Hashable, *, step: int, y_history, u_history, w_cryst: float,
               output_names: Sequence[str], input_names: Sequence[str], lag: int, valid: bool,
               reason: str) -> Answer:
        """The answer to one NarxState (its fields as on the wire; ``key`` identifies it)."""
        self.answered = key
        warnings = []
        try:
            st = narx_state(step=step, y_history=y_history, u_history=u_history, w_cryst=w_cryst,
                            output_names=output_names, input_names=input_names, lag=lag, valid=valid,
                            reason=reason, w_cryst_source=self.node_cfg.w_cryst_source,
                            feed_w=self.feed_w)
        except ValueError as exc:
            st = None
            warnings.append(f"bad NarxState at step {step}: {exc}")
        dec = self.ctrl.step(st, step=step)
        if st is None:
            dec.fallback_reason = "malformed NarxState"
        self.n_solves += 1
        return self._answer(step, dec, warnings)

    def answer_missing(self, key: Hashable, step: int, reason: str) -> Answer:
        """The answer of a step for which no state can be used (nothing authenticated arrived,
        docs/authority.md): the controller's fallback (the last good plan's next input, else the
        safe input) marked fallback with ``reason``; nothing is solved."""
        self.answered = key
        dec = self.ctrl.step(None, step=step)
        dec.fallback_reason = str(reason)
        return self._answer(step, dec, [])

    def _answer(self, step: int, dec, warnings: List[str]) -> Answer:
        q = self.ctrl.clip(dec.q_m3s)          # clip again: never out of bounds, never NaN
        flows = dict(zip(DECISION_NAMES, map(float, q)))              # by name: no index order
        q_pm, q_air, q_tm = (flows[n] for n in WIRE_FLOW_NAMES)
        d90 = dec.predicted_d90_m
        diagnostics = {
            "step": int(step), "model_kind": self.kind, "success": bool(dec.success),
            "fallback": bool(dec.fallback), "status": str(dec.status), "solver_used": str(dec.solver_used),
            "fallback_reason": str(dec.fallback_reason), "solve_time_s": float(dec.solve_time_s),
            "iterations": max(0, int(dec.iterations)), "cost": float(dec.cost),
            "stage_cost": float(dec.stage_cost), "n_scenarios": int(self.mpc.n_branches),
            "horizon": int(self.mpc.horizon),
            "predicted_d90_m": [float(v) for v in d90.reshape(-1)] if d90.size else [],
            "d90_max_m": float(self.cfg.d90_max_m), "backoff_m": float(dec.backoff_m),
            "q_pm_m3s": q_pm, "q_air_m3s": q_air, "q_tm_m3s": q_tm}
        if dec.fallback:
            warnings.append(f"step {step}: fallback ({dec.fallback_reason}) -> "
                            f"{m3s_to_ml_min(q_pm):.2f}/{m3s_to_ml_min(q_air):.2f}/{m3s_to_ml_min(q_tm):.2f} "
                            "mL/min (pm/air/tm)")
        return Answer(int(step), q_pm, q_air, q_tm, SOURCE_FALLBACK if dec.fallback else SOURCE_MPC,
                      diagnostics, "; ".join(warnings) or None)
