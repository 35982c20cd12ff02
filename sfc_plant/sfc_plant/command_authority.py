"""The plant's command authority decisions, without ROS (docs/authority.md): which setpoint is
applied and from whom, what is refused and how refusals are counted and reported, when the alarm is
raised, and the command mode.

:class:`CommandAuthority` holds that state; :class:`sfc_plant.lockstep.PlantLoop` owns one and asks
it about every setpoint it receives. The loop keeps what is about time and steps: whether a
setpoint answers the step the plant waits for (``plant_core.classify_setpoint``), the lockstep wait,
and the end of a run whose controller is gone.

With a key (``authority_key_file``, a :class:`sfc_contract.authority.Verifier`) a setpoint is
applied only if its strings are within their bounds, its tag verifies under the key of the id that
commands in the current ``command_mode`` (``authority_controller``: mpc / fallback setpoints;
``authority_operator`` in manual mode: manual setpoints), its sequence number is above the last one
accepted from that id, and it answers the step the plant waits for. The cheap checks come first
(string lengths, then the tag), nothing of a refused setpoint is copied into a message or a log
line, and refusals are not reported one by one: they are counted per category and
:meth:`CommandAuthority.report` reports the counts of the period with the /sfc/setpoint publishers
(any but the commanding node is an alarm) as one :class:`PublishAuthority` and at most one log line
of each kind. Without a key (authority off, development) every valid setpoint of a contract source
is applied in controller mode; in manual mode only manual ones.
"""
from __future__ import annotations

from collections import Counter
from typing import List, Optional, Sequence, Tuple

from sfc_contract import authority as au
from sfc_plant.actions import Log, PublishAuthority, RefuseSetpoint, Setpoint
from sfc_plant.config import COMMAND_MODES, PlantNodeConfig, authority_id
from sfc_plant.plant_core import Flows

#: refusal categories that raise the authority alarm (someone who may not command tried)
ALARM_CATEGORIES = (au.OVERSIZED, au.UNSIGNED, au.UNKNOWN_CONTROLLER, au.BAD_TAG, au.REPLAYED)
#: bounds of what a report carries: publishers listed, characters of a name, of a detail, of a message
MAX_LISTED = 16
MAX_NAME_CHARS = 100
MAX_DETAIL_CHARS = 240
MAX_MESSAGE_CHARS = 480
#: sources each command mode applies when the authority is on
MODE_SOURCES = {"controller": ("mpc", "fallback"), "manual": ("manual",)}

Refusal = Tuple[str, str]           # (category, reason)


def bounded(text: str, n: int) -> str:
    """``text`` cut to at most ``n`` characters (an ellipsis marks a cut)."""
    return text if len(text) <= n else text[: n - 3] + "..."


def name_matches(full_name: str, wanted: str) -> bool:
    """Whether a publisher's fully qualified node name is ``wanted`` (a name with a leading '/'
    compares the fully qualified name, one without only the last part)."""
    if wanted.startswith("/"):
        return full_name == wanted
    return full_name.rsplit("/", 1)[-1] == wanted


def _detail(sp: Setpoint, category: str, reason: str) -> str:
    if category == au.OVERSIZED:        # never quote an oversized field
        return f"step {sp.step}: {reason}"
    if sp.controller_id:
        return f"step {sp.step} source {sp.source!r} controller_id {sp.controller_id!r}: {reason}"
    return f"step {sp.step} source {sp.source!r}: {reason}"


class CommandAuthority:
    """Who commands the plant, and the count of what it accepted and refused (module docstring).

    ``verifier``: the keys (None: authority off); ``now``: the wall time [s] the first report
    period starts at. Wall times are passed in by the caller, so the class reads no clock.
    """

    def __init__(self, config: PlantNodeConfig, verifier: Optional[au.Verifier], now: float):
        self.config = config
        self.verifier = verifier
        self.command_mode = config.command_mode
        self.controller_id = authority_id(config.authority_controller)
        self.operator_id = authority_id(config.authority_operator)
        self.refusals: Counter = Counter()       # per category, since the start
        self._window: Counter = Counter()        # per category, since the last report
        self._window_last: dict = {}             # category -> the last refusal's (setpoint, category, reason)
        self._window_started = now
        self._last_refused: Optional[Tuple[Setpoint, str, str]] = None
        self.publishers: Tuple[str, ...] = ()    # /sfc/setpoint publishers at the last report
        self.unauthorized: Tuple[str, ...] = ()  # of them, those that may not command
        self.alarm = False
        self.mode_changes = 0
        self.last_mode_change = ""
        self.refused = 0
        self.accepted = 0

    # ----------------------------------------------------------------------------- who commands
    def commanding_id(self) -> str:
        """The id whose setpoints the current command mode applies."""
        return self.controller_id if self.command_mode == "controller" else self.operator_id

    def allowed_nodes(self) -> Tuple[str, ...]:
        """The node names that may publish on /sfc/setpoint now; the last one commands."""
        return (self.config.authority_controller,) + (
            (self.config.authority_operator,) if self.command_mode == "manual" else ())

    def commander_node(self) -> str:
        """The node name of the commanding controller or operator (authority_controller / _operator)."""
        return self.allowed_nodes()[-1]

    # --------------------------------------------------------------------------- one setpoint
    @staticmethod
    def screen(sp: Setpoint) -> Optional[Refusal]:
        """The first check, before anything else reads the setpoint: its strings' lengths."""
        return au.check_bounds(sp.source, sp.controller_id, sp.auth_tag)

    def check(self, sp: Setpoint) -> Optional[Refusal]:
        """(category, reason) if the command authority refuses the (screened) setpoint, else None:
        its tag and sequence under the commanding id's key, then its source against the mode."""
        if self.verifier is not None:
            stamp_ns = sp.stamp_ns if sp.stamp_ns is not None else int(round(sp.stamp_s * 1e9))
            bad = self.verifier.check(sp.step, stamp_ns, sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s, sp.source,
                                      sp.sequence, sp.controller_id, sp.auth_tag,
                                      allowed=(self.commanding_id(),), bounds_checked=True)
            if bad is not None:
                return bad
            if sp.source not in MODE_SOURCES[self.command_mode]:
                return au.WRONG_MODE, (f"source {sp.source!r} is not applied in command_mode "
                                       f"{self.command_mode} (only {', '.join(MODE_SOURCES[self.command_mode])})")
        elif self.command_mode == "manual" and sp.source != "manual":
            return au.WRONG_MODE, f"source {sp.source!r} is not applied in command_mode manual (only manual)"
        return None

    def accept(self, sp: Setpoint) -> None:
        """The setpoint is applied: its sequence number becomes its signer's last, counted."""
        if self.verifier is not None:
            self.verifier.accept(sp.controller_id, int(sp.sequence))
        self.accepted += 1

    def refuse(self, sp: Setpoint, category: str, reason: str) -> RefuseSetpoint:
        """Count a refusal. Nothing is published and nothing formatted per refusal (a flood costs
        counts): :meth:`report` reports the counts of the period and the last of each category."""
        self.refused += 1
        self.refusals[category] += 1
        self._window[category] += 1
        self._last_refused = self._window_last[category] = (sp, category, reason)
        return RefuseSetpoint(sp, reason, category)

    def refusals_text(self) -> str:
        """The refusal counts per category since the start, e.g. ``bad_tag=12 stale_step=1``."""
        return " ".join(f"{c}={n}" for c, n in sorted(self.refusals.items()))

    @property
    def last_refusal(self) -> str:
        """The newest refusal: step, source, controller id and reason ('' before the first)."""
        return "" if self._last_refused is None else _detail(*self._last_refused)

    # ------------------------------------------------------------------------------ the mode
    def set_mode(self, mode: str, who: str, step: int, t_s: float) -> Optional[Log]:
        """``command_mode`` changed (a parameter set) at plant step ``step`` / time ``t_s``: the
        warning saying who and when, None if the mode stays. ValueError for a mode that is not one
        of COMMAND_MODES."""
        if mode not in COMMAND_MODES:
            raise ValueError(f"command_mode {mode!r} is not one of {', '.join(COMMAND_MODES)}")
        if mode == self.command_mode:
            return None
        old, self.command_mode = self.command_mode, mode
        self.mode_changes += 1
        self.last_mode_change = bounded(
            f"{old} -> {mode} at plant step {step} (sim t={t_s:.1f} s)" + (f", {who}" if who else ""),
            MAX_DETAIL_CHARS)
        return Log("warn", f"command_mode {self.last_mode_change}: now only the "
                           f"{'/'.join(MODE_SOURCES[mode])} setpoints of {self.commanding_id()!r} "
                           "are applied")

    # ---------------------------------------------------------------------------- the report
    def report(self, publishers: Sequence[str], now: float, t_s: float, keeping: Flows,
               restart_window: bool = True) -> List:
        """The report of the period up to wall time ``now`` (plant time ``t_s``): refusals per
        category, the /sfc/setpoint publishers (fully qualified node names from the graph; any but
        the commanding node, or more than one of it, is an alarm), the mode. Returns a log line
        when the unauthorized publishers change, one when something was refused (naming the
        setpoint ``keeping``, the one that stays applied) and one :class:`PublishAuthority`."""
        out: list = []
        window_s = now - self._window_started
        names = tuple(bounded(str(p), MAX_NAME_CHARS) for p in list(publishers)[:MAX_LISTED])
        extra = max(0, len(publishers) - MAX_LISTED)
        allowed = self.allowed_nodes()
        unauthorized = tuple(n for n in names if not any(name_matches(n, a) for a in allowed))
        commanders = sum(name_matches(n, allowed[-1]) for n in names)
        if unauthorized != self.unauthorized and unauthorized:
            out.append(Log("warn", bounded(
                f"unauthorized publisher(s) on /sfc/setpoint: {', '.join(unauthorized)}"
                + (f" (+{extra} more)" if extra else "") + f"; only {allowed[-1]!r} commands "
                f"(command_mode {self.command_mode})", MAX_MESSAGE_CHARS), throttled="publishers"))
        self.publishers, self.unauthorized = names, unauthorized
        window = self._window
        n_window = sum(window.values())
        alarm_refusals = sum(window[c] for c in ALARM_CATEGORIES)
        problems = []
        if unauthorized:
            problems.append(f"not the controller on /sfc/setpoint: {', '.join(unauthorized)}")
        if commanders > 1:
            problems.append(f"{commanders} publishers named {allowed[-1]!r} on /sfc/setpoint")
        self.alarm = bool(problems or alarm_refusals)
        ranked = sorted(window.items(), key=lambda kv: (-kv[1], kv[0]))
        by_cat = ", ".join(f"{c} {n}" for c, n in ranked)
        if n_window:
            problems.append(f"refused {n_window} in {window_s:.1f} s ({by_cat})")
            last = "; ".join(f"{c}: {_detail(*self._window_last[c])}" for c, _ in ranked[:3])
            out.append(Log("warn", bounded(
                f"refused {n_window} setpoints in the last {window_s:.1f} s ({by_cat}); last: {last}; "
                f"keeping {keeping.as_ml_min()}", MAX_MESSAGE_CHARS), throttled="refusals"))
        on = self.verifier is not None
        if self.alarm:
            level, head = "error", "ALARM"
        elif problems or self.command_mode == "manual" or not on:
            level, head = "warn", "command authority"
        else:
            level, head = "ok", "command authority ok"
        state = (f"{self.commanding_id()!r} commands (command_mode {self.command_mode}, authority "
                 f"{'on' if on else 'OFF'})")
        message = bounded(f"{head}: " + "; ".join(problems + [state]), MAX_MESSAGE_CHARS)
        kv = dict(command_mode=self.command_mode,
                  command_authority="on" if on else "off (development)",
                  commanding=self.commanding_id(), controller=self.config.authority_controller,
                  operator=self.config.authority_operator,
                  setpoint_publishers=", ".join(names) + (f" (+{extra} more)" if extra else ""),
                  unauthorized_publishers=", ".join(unauthorized), window_s=f"{window_s:.3f}",
                  refused_in_window=n_window, refused_total=self.refused, accepted_setpoints=self.accepted,
                  refused_by_reason=self.refusals_text(), mode_changes=self.mode_changes,
                  last_mode_change=self.last_mode_change)
        for c, n in sorted(window.items()):
            kv[f"window.{c}"] = n
            kv[f"last.{c}"] = bounded(_detail(*self._window_last[c]), MAX_DETAIL_CHARS)
        out.append(PublishAuthority(t_s, level, message, tuple((k, str(v)) for k, v in kv.items())))
        if restart_window:
            self._window = Counter()
            self._window_last = {}
            self._window_started = now
        return out
