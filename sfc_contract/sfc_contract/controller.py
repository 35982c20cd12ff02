"""What a controller of the loop gets, returns and promises, without ROS (docs/controllers.md).

A controller answers the NARX state of plant step k with three flows for step k. The ROS base
:class:`sfc_ros.controller.ControllerNode` does the wire side (subscriptions, verification,
signing, lockstep, readiness); this module holds what can be tested without a middleware:

* :class:`ControllerState`: what ``compute`` gets (the step, its stamp, the NARX state with the
  latest outputs and the flows applied last by name, the feed's w_cryst), SI units;
* :class:`Flows` and :class:`Command`: what ``compute`` returns;
* :func:`check_command`: whether a returned value may go out as the controller's answer (three
  finite numbers inside the operating window), else why not;
* :func:`pick_newest`: of the states queued at one wake-up, the one to answer;
* :class:`ControllerNodeConfig` / :class:`ControllerConfig`: the parameters every controller node
  declares (the base's plumbing; and for a user's controller the d90 limit and the safe input).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Dict, Hashable, List, Mapping, NamedTuple, Optional, Sequence, Tuple

from .config import check_value, param, param_specs
from .narx import INPUT_NAMES, OUTPUT_NAMES, WIRE_FLOW_NAMES, NarxState
from .window import D90_MAX_M, FLOW_WINDOW_M3S, NOMINAL_FLOWS_M3S

#: why an answer is a fallback (the first word of ``fallback_reason``; counted per category)
RAISED = "compute raised"
NOT_FLOWS = "not three flows"
NOT_FINITE = "not finite"
OUTSIDE_WINDOW = "outside the window"
LATE = "past the deadline"
BUSY = "previous compute still running"
INVALID_STATE = "state not valid"
MALFORMED = "malformed"
NO_STATE = "no authenticated"        # sfc_contract.loop_auth.NO_AUTHENTICATED_STATE: "no authenticated NarxState ..."
FALLBACK_CATEGORIES = (RAISED, NOT_FLOWS, NOT_FINITE, OUTSIDE_WINDOW, LATE, BUSY, INVALID_STATE, MALFORMED, NO_STATE)
#: the category of any other reason (a controller's own fallback with a reason of its own)
OTHER = "other"


class Flows(NamedTuple):
    """The three manipulated flows [m^3/s], in wire order (FlowSetpoint)."""

    q_pm_m3s: float
    q_air_m3s: float
    q_tm_m3s: float


@dataclass
class Command:
    """What ``compute`` may return instead of bare :class:`Flows`: the flows, diagnostics
    (fields of sfc_interfaces/MpcDiagnostics by name: ``status``, ``cost``, ``predicted_d90_m``,
    ...), and ``fallback_reason``: non-empty when the controller itself fell back (its flows go out
    marked ``fallback`` with that reason, as the MPC's own fallbacks)."""

    flows: Flows
    diagnostics: Dict[str, Any] = field(default_factory=dict)
    fallback_reason: str = ""


@dataclass(frozen=True)
class ControllerState:
    """What a controller's ``compute`` gets for plant step ``step``.

    ``narx``: the estimator's state (y_history [y_k .. y_{k-3}], u_history [u_{k-1} ..], SI, NARX
    order); None when the trigger is the outlet measurement or the message was malformed.
    ``outputs``: y_k by name (:data:`sfc_contract.narx.OUTPUT_NAMES`: ``d90_m``, ``t_pm_k``, ...);
    ``applied``: the flows applied during the last step by wire name (NaN before any);
    ``w_cryst``: the feed's crystal fraction (the state's, else the plant's latest feed).
    ``valid`` / ``reason``: the estimator's verdict (not valid during its warm-up)."""

    step: int
    stamp_s: float
    outputs: Mapping[str, float]
    applied: Mapping[str, float]
    w_cryst: float
    valid: bool = True
    reason: str = ""
    narx: Optional[NarxState] = None
    message: Any = None

    @property
    def d90_m(self) -> float:
        return float(self.outputs.get("d90_m", math.nan))

    @property
    def d50_m(self) -> float:
        return float(self.outputs.get("d50_m", math.nan))

    @property
    def d10_m(self) -> float:
        return float(self.outputs.get("d10_m", math.nan))

    @classmethod
    def from_narx(cls, st: NarxState, stamp_s: float, message: Any = None) -> "ControllerState":
        """The state of an estimator's NarxState (already parsed: sfc_contract.narx.NarxState)."""
        y0 = st.y_history[0] if st.y_history.size else [math.nan] * len(OUTPUT_NAMES)
        u0 = st.u_history[0] if st.u_history.size else [math.nan] * len(INPUT_NAMES)
        outputs = {n: float(v) for n, v in zip(OUTPUT_NAMES, y0)}
        by_name = {n: float(v) for n, v in zip(INPUT_NAMES, u0)}
        applied = {n: by_name.get(n, math.nan) for n in WIRE_FLOW_NAMES}
        return cls(step=int(st.step), stamp_s=float(stamp_s), outputs=MappingProxyType(outputs),
                   applied=MappingProxyType(applied), w_cryst=float(st.w_cryst), valid=bool(st.valid),
                   reason=str(st.reason), narx=st, message=message)

    @classmethod
    def from_outputs(cls, step: int, stamp_s: float, outputs: Mapping[str, float], message: Any = None,
                     w_cryst: float = math.nan) -> "ControllerState":
        """The state of a raw outlet measurement (a controller triggered by /sfc/plant/outlet)."""
        return cls(step=int(step), stamp_s=float(stamp_s), outputs=MappingProxyType(dict(outputs)),
                   applied=MappingProxyType({n: math.nan for n in WIRE_FLOW_NAMES}), w_cryst=float(w_cryst),
                   message=message)


#: Table 2's economic stage cost: the MPC's default weights (sfc_mpc_node.mpc.MpcConfig: gamma_d50 [1/m],
#: gamma_mpm / gamma_mtm [s/kg], the media's densities [kg/m^3]); tests/test_controllers.py checks them
ECONOMIC_WEIGHTS = MappingProxyType({"gamma_d50": 1e5, "gamma_mpm": 1e3, "gamma_mtm": 1e2,
                                     "rho_pm_kgm3": 1000.0, "rho_tm_kgm3": 1000.0})


def economic_stage_cost(d50_m: float, q_pm_m3s: float, q_tm_m3s: float) -> float:
    """-gamma_d50 d50_k - gamma_mpm mdot_PM + gamma_mtm mdot_TM at :data:`ECONOMIC_WEIGHTS`: the stage
    cost Table 2 averages, for a controller that reports none of its own (the MPC reports its objective's)."""
    w = ECONOMIC_WEIGHTS
    return float(-w["gamma_d50"] * d50_m - w["gamma_mpm"] * w["rho_pm_kgm3"] * q_pm_m3s
                 + w["gamma_mtm"] * w["rho_tm_kgm3"] * q_tm_m3s)


def window_of(lo_hi: Optional[Mapping[str, Tuple[float, float]]] = None) -> Mapping[str, Tuple[float, float]]:
    """The flows' window by wire name (default: the operating window, sfc_contract.window)."""
    return MappingProxyType(dict(lo_hi or FLOW_WINDOW_M3S))


def as_command(value: Any) -> Command:
    """A :class:`Command` of what ``compute`` returned: a Command, Flows, a sequence of three
    numbers (wire order: q_pm, q_air, q_tm) or a mapping by wire name. TypeError otherwise."""
    if isinstance(value, Command):
        return value
    if isinstance(value, Mapping):
        missing = [n for n in WIRE_FLOW_NAMES if n not in value]
        if missing:
            raise TypeError(f"a mapping without {', '.join(missing)}")
        return Command(Flows(*(value[n] for n in WIRE_FLOW_NAMES)))
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3:
        raise TypeError(f"{type(value).__name__} {_short(value)}, not three flows (q_pm_m3s, q_air_m3s, q_tm_m3s)")
    return Command(Flows(*value))


def check_command(value: Any, window: Mapping[str, Tuple[float, float]]) -> Tuple[Optional[Command], str]:
    """(the Command, '') when ``value`` may go out as the controller's answer, else (None, why):
    the why starts with its category (:data:`NOT_FLOWS`, :data:`NOT_FINITE`, :data:`OUTSIDE_WINDOW`)."""
    try:
        cmd = as_command(value)
    except TypeError as exc:
        return None, f"{NOT_FLOWS}: {exc}"
    flows = []
    for name, v in zip(WIRE_FLOW_NAMES, cmd.flows):
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            return None, f"{NOT_FLOWS}: {name} is {type(v).__name__} {_short(v)}"
        v = float(v)
        if not math.isfinite(v):
            return None, f"{NOT_FINITE}: {name} = {v}"
        lo, hi = window[name]
        if not lo <= v <= hi:
            return None, f"{OUTSIDE_WINDOW}: {name} = {v:.4g} m^3/s, the window is [{lo:.4g}, {hi:.4g}]"
        flows.append(v)
    return Command(Flows(*flows), dict(cmd.diagnostics or {}), str(cmd.fallback_reason or "")), ""


def category(reason: str) -> str:
    """The fallback category a reason starts with (:data:`FALLBACK_CATEGORIES`), else :data:`OTHER`."""
    text = str(reason).strip()
    return next((c for c in FALLBACK_CATEGORIES if text.startswith(c)), OTHER)


def _short(value: Any, n: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


def pick_newest(queued: Sequence[Tuple[int, Hashable]], answered: Optional[Hashable]
                ) -> Tuple[Optional[int], List[int], Optional[str]]:
    """Of the states queued at one wake-up, as (step, key) in arrival order: the index of the one
    to answer -- the newest (highest step; the later of equal steps), None when it is the state
    answered last (``answered``: its key) --, the steps skipped, and a log line when any were.
    After a stall several states may be queued; answering a stale one would cost the plant a miss."""
    best = 0
    for i in range(1, len(queued)):
        if queued[i][0] >= queued[best][0]:
            best = i
    skipped = [queued[i][0] for i in range(len(queued)) if i != best]
    chosen: Optional[int] = best
    if queued[best][1] == answered:
        skipped.append(queued[best][0])
        chosen = None
    line = None
    if skipped:
        line = (f"skipped {len(skipped)} stale NarxState(s) (steps {sorted(skipped)}): "
                + (f"answering the newest, step {queued[best][0]}" if chosen is not None else "already answered"))
    return chosen, skipped, line


# ------------------------------------------------------------------------------------------ parameters
@dataclass
class ControllerNodeConfig:
    """The parameters of every controller node (sfc_ros.controller.ControllerNode): keys, the
    start-up readiness, the wait for an authenticated state, the compute deadline."""

    authority_key_file: str = param(
        "", "the deployment's command authority key file (hex, mode 0600; docs/authority.md): every "
        "setpoint, fallbacks included, is signed with it under the node's name as controller_id. '' = "
        "unsigned (development: a plant with authority on refuses them)")
    authority_keyring_file: str = param(
        "", "key ring (sfc_contract.loop_auth, mode 0600; docs/authority.md): its own key signs the "
        "controller's diagnostics, the estimator's and the plant's keys verify the NARX state and the feed "
        "before use. '' = unverified (development)")
    authority_estimator_id: str = param("sfc_estimator", "the signer id of the only producer of the NARX state")
    authority_plant_id: str = param("sfc_plant", "the signer id of the only producer of the feed")
    startup_min_setpoint_subscribers: int = param(
        0, "subscribe the NARX state only once the setpoint writer has this many matched readers (the "
        "plant and the listeners: across a lossy link a late match loses the first setpoints; "
        "sfc_ros.readiness). 0 = at once", lo=0, hi=1000)
    startup_min_diagnostics_subscribers: int = param(
        0, "and the diagnostics writer this many (the listeners). 0 = at once", lo=0, hi=1000)
    startup_match_timeout_s: float = param(
        30.0, "longest wall wait for the startup_min_* readers before subscribing anyway", lo=0.0, hi=3600.0)
    state_wait_timeout_s: float = param(
        8.0, "wall seconds after the plant's authenticated feed of a step without an authenticated NARX "
        "state for it, while forged / replayed states were refused, before the step is answered with the "
        "fallback (docs/authority.md); keep it below the plant's lockstep timeout", lo=0.1, hi=3600.0)
    compute_deadline_s: float = param(
        0.0, "wall seconds compute() may take for one state; a later result is dropped and the step "
        "answered with the fallback, marked (0: no deadline: the lockstep plant waits for every answer)",
        lo=0.0, hi=3600.0)

    def __post_init__(self):
        self.check()

    def check(self) -> None:
        problems = [p for p in (check_value(s, getattr(self, s.name)) for s in param_specs(type(self))) if p]
        if problems:
            raise ValueError(f"{type(self).__name__}: " + "; ".join(problems))


@dataclass
class ControllerConfig(ControllerNodeConfig):
    """A user's controller's parameters (subclass it for your own): the base's, the run's d90 limit
    (``sfc run`` passes the scenario's) and the safe input the base falls back to before any answer
    of the controller's own went out."""

    d90_max_m: float = param(D90_MAX_M, "the run's d90 limit [m] (the scenario's; sfc run sets it)", lo=1e-6, hi=1e-2)
    safe_q_pm_m3s: float = param(NOMINAL_FLOWS_M3S["q_pm_m3s"], "safe (fallback) Q_PM [m^3/s]",
                                 lo=FLOW_WINDOW_M3S["q_pm_m3s"][0], hi=FLOW_WINDOW_M3S["q_pm_m3s"][1])
    safe_q_air_m3s: float = param(NOMINAL_FLOWS_M3S["q_air_m3s"], "safe (fallback) Q_air [m^3/s]",
                                  lo=FLOW_WINDOW_M3S["q_air_m3s"][0], hi=FLOW_WINDOW_M3S["q_air_m3s"][1])
    safe_q_tm_m3s: float = param(NOMINAL_FLOWS_M3S["q_tm_m3s"], "safe (fallback) Q_TM [m^3/s]",
                                 lo=FLOW_WINDOW_M3S["q_tm_m3s"][0], hi=FLOW_WINDOW_M3S["q_tm_m3s"][1])

    def safe_flows(self) -> Flows:
        return Flows(self.safe_q_pm_m3s, self.safe_q_air_m3s, self.safe_q_tm_m3s)
