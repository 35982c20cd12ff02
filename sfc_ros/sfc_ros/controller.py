"""The base of every controller node of the loop: write ``compute(state) -> flows``, the rest is here.

Subscribes  /sfc/estimator/narx_state  NarxState      reliable, keep all, volatile (verified before
                                                      use with authority_keyring_file; the trigger:
                                                      ``trigger = "outlet"`` answers
                                                      /sfc/plant/outlet instead)
            /sfc/plant/feed            FeedCondition  reliable, keep all, transient local (verified)
Publishes   /sfc/setpoint              FlowSetpoint   reliable, transient local, depth 100: the answer
                                                      to step k carries step = k and the state's
                                                      stamp, source mpc (the controller's own
                                                      answer) or fallback; signed with
                                                      authority_key_file under the node's name
            /sfc/mpc/diagnostics       MpcDiagnostics reliable, transient local, depth 1000, one per
                                                      answer (signed with the key ring)

A subclass gives ``compute`` (and, if it wants, ``fallback``); the base does:

* the subscriptions, their QoS and the verification of every input (sfc_ros.input_auth);
* lockstep: one answer per step, to the newest state queued (a stale backlog is skipped), never
  two answers to one state; a step whose authenticated feed came while only forged / replayed
  states arrived is answered with the fallback after ``state_wait_timeout_s``;
* the fallback, marked ``fallback`` with its reason in the diagnostics, counted per category
  (``fallbacks``) and logged, whenever the controller's own answer cannot go out: ``compute``
  raised, returned something that is not three finite flows inside the operating window, took
  longer than ``compute_deadline_s`` (then it runs in a worker thread and the step is answered at
  the deadline), or the estimator's state is not valid (its warm-up; a subclass that handles
  invalid states itself sets ``handles_invalid_state``);
* signing, the start-up readiness (inputs subscribed once the outputs' readers are matched,
  sfc_ros.readiness), the parameters (declared from the config dataclass, read-only at run time,
  unknown names refused) and a clean shutdown on SIGINT / SIGTERM (:func:`main`).

See docs/controllers.md for the contract and an example (sfc_pid_controller).
"""
from __future__ import annotations

import math
import sys
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Dict, Optional, Sequence

from rclpy.node import Node
from rclpy.parameter import Parameter

from sfc_contract import controller as cc
from sfc_contract import loop_auth as la
from sfc_contract.narx import OUTPUT_NAMES, WIRE_FLOW_NAMES
from sfc_contract.units import m3s_to_ml_min
from sfc_interfaces.msg import FeedCondition, FlowSetpoint, MpcDiagnostics, NarxState, OutletMeasurement
from sfc_ros import topics
from sfc_ros.authority import setpoint_signer, sign_setpoint
from sfc_ros.input_auth import NodeAuth
from sfc_ros.params import declare_config
from sfc_ros.readiness import WhenMatched

TRIGGERS = ("narx_state", "outlet")
#: the diagnostics fields the base fills itself (a controller's diagnostics may override them)
_DIAG_FIELDS = frozenset(MpcDiagnostics.get_fields_and_field_types()) - {"header", "signer_id", "signer_sequence",
                                                                         "signer_tag"}


class ControllerNode(Node):
    """See the module docstring. Class attributes a subclass may change:

    ``kind``                   its diagnostics' model_kind (what Table 2 calls it)
    ``trigger``                "narx_state" (default) or "outlet" (the plant's raw measurement)
    ``uses_feed``              subscribe /sfc/plant/feed (w_cryst; the missing-state fallback)
    ``publishes_diagnostics``  one MpcDiagnostics per answer (the bag's KPIs need them)
    ``signs_diagnostics``      sign them with the key ring's controller key
    ``handles_invalid_state``  compute() gets the estimator's invalid states too
    ``checks_window``          refuse flows outside the operating window (sfc_contract.window)
    ``answer_source``          the source of the controller's own answers
    ``frame_id``               the setpoints' header.frame_id ('' = the node's name)
    """

    kind = "controller"
    trigger = "narx_state"
    uses_feed = True
    publishes_diagnostics = True
    signs_diagnostics = True
    handles_invalid_state = False
    checks_window = True
    answer_source = FlowSetpoint.SOURCE_MPC
    frame_id = ""

    def __init__(self, node_name: str, *, config=cc.ControllerConfig, also: Sequence[type] = (), **kwargs):
        """``config``: the node's config dataclass (a ControllerNodeConfig); ``also``: further config
        dataclasses of a subclass (the MPC's MpcConfig), declared right after it and kept in
        ``self.configs`` by class. With ``also`` given, the parameters end there: an unknown name
        is refused before anything is built (a key file read, an NLP)."""
        super().__init__(node_name, **kwargs)
        self.config = declare_config(self, config)
        self.configs = {config: self.config}
        for i, cls in enumerate(also):
            self.configs[cls] = declare_config(self, cls, last=i == len(also) - 1)
        cfg = self.config
        trigger = getattr(cfg, "trigger", self.trigger)
        if trigger not in TRIGGERS:
            raise ValueError(f"parameter trigger={trigger!r}: expected 'outlet' or 'narx_state'")
        self.trigger = trigger
        # every setpoint is signed (fallbacks too); a bad key file fails here, before anything is built
        self.signer = setpoint_signer(self, cfg.authority_key_file)
        self.window = cc.window_of()
        if trigger == "outlet":
            self._kind, self._msg_type, self._topic = la.OUTLET, OutletMeasurement, topics.OUTLET
            trusted = {la.OUTLET: (topics.OUTLET, cfg.authority_plant_id)}
        else:
            self._kind, self._msg_type, self._topic = la.NARX_STATE, NarxState, topics.NARX_STATE
            trusted = {la.NARX_STATE: (topics.NARX_STATE, cfg.authority_estimator_id)}
        if self.uses_feed:
            trusted[la.FEED] = (topics.FEED, cfg.authority_plant_id)
        sign = self.publishes_diagnostics and self.signs_diagnostics
        self.auth = NodeAuth(self, cfg.authority_keyring_file, la.MPC_ID if sign else None, sign=sign,
                             trusted=trusted)
        self.pub_sp = None
        self.pub_diag = None
        self.feed_w_cryst: Optional[float] = None
        self.fallbacks: Counter = Counter()       # per category (sfc_contract.controller)
        self.answers = 0
        self._answered_key = None
        self._answered_step = -1
        self._answered_step_was_fallback = False
        self._waiting = None                      # (step, stamp, monotonic) of the newest authenticated feed
        self._refused_at_answer = 0
        self._worker: Optional[ThreadPoolExecutor] = None
        self._busy = None                         # the future of a compute past its deadline
        self._last_good: Optional[cc.Flows] = None
        self._unknown_diag_warned: set = set()
        # the I/O opens at the first spin, once the subclass is built (an MPC builds its NLP first:
        # the plant's start-up waits for the setpoint writer)
        self._io_timer = self.create_timer(0.0, self._open_io, clock=self.auth.steady_clock)

    # ------------------------------------------------------------------------------ to override
    def compute(self, state: cc.ControllerState):
        """The flows for ``state``'s step: :class:`sfc_contract.controller.Flows`, three numbers in
        wire order (q_pm, q_air, q_tm) [m^3/s], a mapping by those names, or a
        :class:`sfc_contract.controller.Command` with diagnostics."""
        raise NotImplementedError

    def fallback(self, state: Optional[cc.ControllerState], step: int, reason: str):
        """The flows when the controller's own answer cannot go out (same types as ``compute``):
        the last answer of its own that went out, else the safe input (ControllerConfig)."""
        return self._last_good if self._last_good is not None else _safe(self.config)

    def on_feed(self, msg: FeedCondition) -> None:
        """Each authenticated feed (the base keeps its w_cryst in ``feed_w_cryst``)."""

    def diagnostics_defaults(self) -> Dict[str, Any]:
        """Diagnostics fields every answer carries unless compute's override them."""
        d90 = getattr(self.config, "d90_max_m", math.nan)
        return {"d90_max_m": float(d90), "n_scenarios": 1, "horizon": 0}

    # ------------------------------------------------------------------------------ the wiring
    def _open_io(self) -> None:
        self._io_timer.cancel()
        self.destroy_timer(self._io_timer)
        cfg = self.config
        self.pub_sp = self.create_publisher(FlowSetpoint, topics.SETPOINT, topics.latched(topics.LATCHED_PUBLISH_DEPTH))
        outputs = [(topics.SETPOINT, self.pub_sp, cfg.startup_min_setpoint_subscribers)]
        if self.publishes_diagnostics:
            self.pub_diag = self.create_publisher(MpcDiagnostics, topics.MPC_DIAGNOSTICS,
                                                  topics.latched(topics.PUBLISH_DEPTH))
            outputs.append((topics.MPC_DIAGNOSTICS, self.pub_diag, cfg.startup_min_diagnostics_subscribers))
        if self.uses_feed:
            self.auth.subscribe(FeedCondition, topics.FEED, self._on_feed, topics.latched_keep_all(), kind=la.FEED)
            self._missing_timer = self.create_timer(0.1, self._check_missing, clock=self.auth.steady_clock)
        # the trigger once the setpoint's and the diagnostics' readers are matched (sfc_ros.readiness)
        self._ready = WhenMatched(self, outputs, cfg.startup_match_timeout_s, self._subscribe_trigger,
                                  clock=self.auth.steady_clock)

    def _subscribe_trigger(self) -> None:
        self.auth.subscribe(self._msg_type, self._topic, self._on_states, topics.volatile_keep_all(),
                            kind=self._kind, batch=True)

    def _on_feed(self, msg: FeedCondition) -> None:
        if math.isfinite(msg.w_cryst):
            self.feed_w_cryst = float(msg.w_cryst)
        if int(msg.step) > self._answered_step:
            self._waiting = (int(msg.step), msg.header.stamp, time.monotonic())
        self.on_feed(msg)

    def _refused_states(self) -> int:
        v = self.auth.verifier
        if v is None:
            return 0
        return sum(n for (kind, cat), n in v.refused.items() if kind == self._kind and cat in la.ALARM_CATEGORIES)

    def _check_missing(self) -> None:
        """Answer the waited-for step with the fallback when nothing valid came for it (above)."""
        if self._waiting is None:
            return
        step, stamp, since = self._waiting
        if step <= self._answered_step:
            self._waiting = None
            return
        refused = self._refused_states() - self._refused_at_answer
        if refused <= 0 or time.monotonic() - since < self.config.state_wait_timeout_s:
            return
        # the executor runs timers first: take what the readers hold before deciding (a genuine state
        # queued behind a long compute is answered, not overtaken by the fallback)
        self.auth.poll_inputs(budget_s=0.0)
        if self._waiting is None or self._waiting[0] <= self._answered_step:
            self._waiting = None
            return
        refused = self._refused_states() - self._refused_at_answer
        self._waiting = None
        reason = (f"{la.NO_AUTHENTICATED_STATE} for step {step} within {self.config.state_wait_timeout_s:g} s "
                  f"({refused} forged / replayed refused)")
        self._answered_key = ("missing", step)
        cmd = self.missing_answer(step, reason)
        self._answered(step)
        self._send(step, stamp, cmd, fallback=True)

    def missing_answer(self, step: int, reason: str) -> cc.Command:
        """The Command of a step no usable state came for (the fallback, marked)."""
        return self._fallback_command(None, step, reason)

    @staticmethod
    def _key(msg):
        return (int(msg.step), msg.header.stamp.sec, msg.header.stamp.nanosec)

    def _on_states(self, queued) -> None:
        chosen, _skipped, line = cc.pick_newest([(int(m.step), self._key(m)) for m in queued], self._answered_key)
        if line:
            self.get_logger().warn(line)
        if chosen is None:
            return
        msg = queued[chosen]
        step = int(msg.step)
        if step <= self._answered_step and self._answered_step_was_fallback:
            self.get_logger().warn(f"{type(msg).__name__} of step {step} after its fallback answer: not answered again")
            return
        self._answered_key = self._key(msg)
        cmd, fallback = self._decide(msg)
        self._answered(step, fallback=False)
        self._send(step, msg.header.stamp, cmd, fallback)

    def state_of(self, msg) -> cc.ControllerState:
        """The ControllerState of a trigger message (ValueError when it is malformed)."""
        stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if self.trigger == "outlet":
            return cc.ControllerState.from_outputs(msg.step, stamp_s, {n: getattr(msg, n) for n in OUTPUT_NAMES},
                                                   message=msg, w_cryst=self._w_or_nan())
        from sfc_contract import narx

        st = narx.NarxState.from_flat(msg.y_history, msg.u_history, msg.w_cryst, list(msg.output_names),
                                      list(msg.input_names), lag=msg.lag, step=msg.step, valid=msg.valid,
                                      reason=msg.reason)
        if not math.isfinite(st.w_cryst) and self.feed_w_cryst is not None:
            st.w_cryst = self.feed_w_cryst
        return cc.ControllerState.from_narx(st, stamp_s, message=msg)

    def _w_or_nan(self) -> float:
        return self.feed_w_cryst if self.feed_w_cryst is not None else math.nan

    def _decide(self, msg):
        """(Command, fallback?) for a trigger message: the controller's answer or the fallback."""
        step = int(msg.step)
        try:
            state = self.state_of(msg)
        except ValueError as exc:
            return self._fallback_command(None, step, f"malformed {type(msg).__name__}: {exc}"), True
        if not state.valid and not self.handles_invalid_state:
            return self._fallback_command(state, step, f"{cc.INVALID_STATE}: {state.reason or 'no reason given'}"), True
        t0 = time.perf_counter()
        try:
            value = self._call_compute(state)
        except _Late as late:
            return self._fallback_command(state, step, str(late)), True
        except Exception as exc:         # the user's code: any error is a fallback, never the node's end
            return self._fallback_command(state, step, f"{cc.RAISED}: {type(exc).__name__}: {exc}"), True
        elapsed = time.perf_counter() - t0
        cmd, why = self._checked(value)
        if cmd is None:
            return self._fallback_command(state, step, why), True
        cmd.diagnostics.setdefault("solve_time_s", elapsed)
        _stage_cost(cmd, state)
        if cmd.fallback_reason:          # the controller fell back itself (the MPC's failed solve)
            self.fallbacks[cc.category(cmd.fallback_reason)] += 1
            return cmd, True
        self._last_good = cmd.flows
        return cmd, False

    def _checked(self, value):
        if self.checks_window:
            return cc.check_command(value, self.window)
        try:
            return cc.as_command(value), ""
        except TypeError as exc:
            return None, f"{cc.NOT_FLOWS}: {exc}"

    def _call_compute(self, state):
        deadline = float(getattr(self.config, "compute_deadline_s", 0.0) or 0.0)
        if deadline <= 0:
            return self.compute(state)
        if self._busy is not None:
            # the compute of an earlier step passed its deadline: it gets one more deadline to return
            # before this step's starts (one compute at a time), else this step is a fallback too
            try:
                self._busy.result(timeout=deadline)
            except FutureTimeout:
                raise _Late(f"{cc.BUSY}: the compute of an earlier step passed its deadline and has not "
                            f"returned {deadline:g} s later") from None
            except Exception:         # its result is dropped anyway (it was answered with the fallback)
                pass
            self._busy = None
        if self._worker is None:
            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="compute")
        future = self._worker.submit(self.compute, state)
        try:
            return future.result(timeout=deadline)
        except FutureTimeout:
            self._busy = future
            raise _Late(f"{cc.LATE}: compute took longer than compute_deadline_s = {deadline:g} s") from None

    def _fallback_command(self, state, step: int, reason: str) -> cc.Command:
        self.fallbacks[cc.category(reason)] += 1
        try:
            value = self.fallback(state, step, reason)
            cmd, why = self._checked(value)
        except Exception as exc:
            cmd, why = None, f"fallback() raised {type(exc).__name__}: {exc}"
        if cmd is None:                  # a fallback that cannot go out either: the safe input
            self.get_logger().error(f"step {step}: {why}; the safe input instead")
            cmd = cc.Command(_safe(self.config))
        if not cmd.fallback_reason:
            cmd.fallback_reason = reason
        if state is not None:
            _stage_cost(cmd, state)
        return cmd

    def _answered(self, step: int, fallback: bool = True) -> None:
        if step >= self._answered_step:
            self._answered_step = step
            self._answered_step_was_fallback = fallback
        self._refused_at_answer = self._refused_states()

    # ------------------------------------------------------------------------------ output
    def _send(self, step: int, stamp, cmd: cc.Command, fallback: bool) -> None:
        """Every setpoint of the node leaves through here (signed), with its diagnostics."""
        q = dict(zip(WIRE_FLOW_NAMES, (float(v) for v in cmd.flows)))
        sp = FlowSetpoint()
        sp.header.stamp = stamp
        sp.header.frame_id = self.frame_id or self.get_name()
        sp.step = int(step)
        sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s = (q[n] for n in WIRE_FLOW_NAMES)
        sp.source = FlowSetpoint.SOURCE_FALLBACK if fallback else self.answer_source
        self.pub_sp.publish(sign_setpoint(sp, self.signer))
        self.answers += 1
        if self.publishes_diagnostics:
            self._publish_diagnostics(step, stamp, cmd, fallback, sp)
        if fallback:
            self.log_fallback(step, cmd, sp)

    def log_fallback(self, step: int, cmd: cc.Command, sp) -> None:
        self.get_logger().warn(f"step {step}: fallback ({cmd.fallback_reason}) -> "
                               + "/".join(f"{m3s_to_ml_min(getattr(sp, n)):.2f}" for n in WIRE_FLOW_NAMES)
                               + " mL/min (pm/air/tm)")

    def _publish_diagnostics(self, step: int, stamp, cmd: cc.Command, fallback: bool, sp) -> None:
        dm = MpcDiagnostics()
        dm.header.stamp = stamp
        dm.header.frame_id = sp.header.frame_id
        values = dict(self.diagnostics_defaults(), step=int(step), model_kind=self.kind, success=not fallback,
                      fallback=bool(fallback), status="fallback" if fallback else "ok",
                      fallback_reason=cmd.fallback_reason if fallback else "",
                      solver_used="" if fallback else self.kind)     # as the MPC's: a fallback solved nothing
        values.update(cmd.diagnostics or {})
        values.update(q_pm_m3s=sp.q_pm_m3s, q_air_m3s=sp.q_air_m3s, q_tm_m3s=sp.q_tm_m3s)
        for name, value in values.items():
            if name not in _DIAG_FIELDS:
                if name not in self._unknown_diag_warned:
                    self._unknown_diag_warned.add(name)
                    self.get_logger().warn(f"diagnostics {name!r}: no field of sfc_interfaces/MpcDiagnostics, "
                                           "left out")
                continue
            try:
                setattr(dm, name, _diag_value(dm, name, value))
            except (TypeError, ValueError, AssertionError) as exc:
                self.get_logger().warn(f"diagnostics {name}={value!r}: {exc}; left out")
        self.auth.stamp_s = stamp.sec + stamp.nanosec * 1e-9
        self.pub_diag.publish(self.auth.sign(la.MPC_DIAGNOSTICS, dm))

    def destroy_node(self):
        if getattr(self, "_worker", None) is not None:
            self._worker.shutdown(wait=False, cancel_futures=True)
        if getattr(self, "answers", 0):
            counts = ", ".join(f"{c} {n}" for c, n in sorted(self.fallbacks.items())) or "none"
            self.get_logger().info(f"{self.answers} answers; fallbacks by reason: {counts}")
        return super().destroy_node()


def _stage_cost(cmd: cc.Command, state: cc.ControllerState) -> None:
    """Table 2's economic stage cost of the measured d50 and the flows, unless compute gave one."""
    if "stage_cost" not in cmd.diagnostics and math.isfinite(state.d50_m):
        f = cmd.flows
        cmd.diagnostics["stage_cost"] = cc.economic_stage_cost(state.d50_m, float(f.q_pm_m3s), float(f.q_tm_m3s))


class _Late(Exception):
    """compute() past its deadline (or still busy with an earlier one)."""


def _safe(config) -> cc.Flows:
    safe = getattr(config, "safe_flows", None)
    if safe is not None:
        return safe()
    from sfc_contract.window import NOMINAL_FLOWS_M3S

    return cc.Flows(*(NOMINAL_FLOWS_M3S[n] for n in WIRE_FLOW_NAMES))


def _diag_value(dm, name: str, value):
    """``value`` as the MpcDiagnostics field ``name`` takes it (ints for integers, a list of floats
    for predicted_d90_m, ...)."""
    current = getattr(dm, name)
    if isinstance(current, bool):
        return bool(value)
    if isinstance(current, int):
        return max(0, int(value)) if name in ("iterations", "n_scenarios", "horizon", "step") else int(value)
    if isinstance(current, float):
        return float(value)
    if isinstance(current, str):
        return str(value)
    return [float(v) for v in (value.reshape(-1) if hasattr(value, "reshape") else value)]


def sim_time_given(argv: Optional[Sequence[str]]) -> bool:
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


def main(node_class, args=None, *, sim_time: bool = True) -> int:
    """Run a controller node class as an executable (``ros2 run PKG EXE``): rclpy set up, the node
    built (a configuration error: one line, exit 2), spun until SIGINT / SIGTERM (exit 0), torn
    down cleanly. ``sim_time``: use_sim_time defaults to true (the plant owns /clock)."""
    from sfc_ros.run import run_node

    argv = sys.argv if args is None else args
    name = getattr(node_class, "node_name", None) or node_class.__name__

    def make_node():
        overrides = [] if (not sim_time or sim_time_given(argv)) else [Parameter("use_sim_time", value=True)]
        return node_class(parameter_overrides=overrides)

    return run_node(make_node, name, argv, hard_exit=True, config_errors=(ValueError, TypeError, OSError))
