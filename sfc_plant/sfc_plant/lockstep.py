"""The plant node's state machine, without ROS: startup gating, lockstep waiting (timeouts, misses,
held setpoints), realtime ageing, max_steps and the exit linger, driven by explicit events and an
injected clock.

The node (``plant_node.py``) turns its timers and messages into the events of :class:`PlantLoop`
and carries out the actions the loop returns (publish, log, start or reset a timer, exit):

=====================================  =====================================================
event                                  when the node calls it
=====================================  =====================================================
``on_startup_tick(subs, pubs)``        every 20 ms until step 0 is out (counts of outlet
                                       subscribers and setpoint publishers)
``on_setpoint(Setpoint)``              a FlowSetpoint arrived
``on_report_tick(publishers)``         every ``authority_report_period_s`` (the node names of the
                                       /sfc/setpoint publishers the graph shows)
``set_command_mode(mode, who)``        the ``command_mode`` parameter was set
``on_timeout()``                       lockstep: the ``lockstep_timeout_s`` timer fired
``on_realtime_tick()``                 realtime: the sample timer fired (sample_time_s / RTF)
``on_realtime_clock()``                realtime: the /clock interpolation timer fired
``on_linger_done()``                   the exit linger timer fired after max_steps
=====================================  =====================================================

Lockstep: y_k is published (:class:`PublishSample`), the loop waits for the setpoint answering step k;
a valid one is applied at once (:class:`PublishApplied`, the simulator advances one sample,
y_{k+1} is published). A timeout after ``lockstep_timeout_s`` of wall time without a valid answer is
a miss: the last applied setpoint is held for the step. Wrong, late or early answers are refused
with a reason (:class:`RefuseSetpoint`, counted per category) and do not end the wait. Realtime: the
sample timer advances with the latest valid setpoint (or holds the applied one, counted as a held
step); setpoints may be up to ``realtime_max_setpoint_age_steps`` samples old. After ``max_steps``
samples the loop finishes (:class:`Finish`: stop the step timers, linger) and then asks the node to
exit (:class:`Exit`).

Command authority (docs/authority.md): which setpoint is applied and from whom, the refusals and
their counts, the alarm and the command mode are decided by the loop's
:class:`sfc_plant.command_authority.CommandAuthority`; the loop asks it about every setpoint it
receives and adds what is about steps and time (the answered step, the lockstep wait, a controller
gone for ``controller_lost_timeout_s``). The events and actions are :mod:`sfc_plant.actions`,
exported here too.

Every wall-time decision reads the injected ``clock`` (seconds, monotonic), so the tests drive the
loop with a fake clock and a real simulator, without processes.
"""
from __future__ import annotations

import math
import time
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from sfc_contract import authority as au
from sfc_contract.narx import OUTPUT_NAMES
from sfc_plant.actions import (
    Exit,
    Finish,
    Log,
    PublishApplied,
    PublishAuthority,
    PublishClock,
    PublishSample,
    RefuseSetpoint,
    RestartTimeout,
    Setpoint,
    StartTimers,
)
from sfc_plant.command_authority import MAX_MESSAGE_CHARS, CommandAuthority, bounded, name_matches
from sfc_plant.config import PlantNodeConfig, build_verifier
from sfc_plant.plant_core import Feed, Flows, PlantRunner, classify_setpoint

__all__ = [    # the node's vocabulary: the loop, its events' and actions' types, what it reports with
    "EXIT_CONTROLLER_LOST", "MAX_MESSAGE_CHARS", "STARTUP_TICK_S", "CommandAuthority", "Exit", "Finish",
    "Log", "PlantLoop", "PublishApplied", "PublishAuthority", "PublishClock", "PublishSample",
    "RefuseSetpoint", "RestartTimeout", "Setpoint", "StartTimers", "name_matches",
]

#: the startup poll period [s] the node's startup timer uses
STARTUP_TICK_S = 0.02
#: the plant's exit code when its controller was lost (controller_lost_timeout_s)
EXIT_CONTROLLER_LOST = 4


def _of_authority(name: str) -> property:
    """A read-only attribute of the loop that is its :class:`CommandAuthority`'s ``name``."""
    return property(lambda self: getattr(self.authority, name), doc=f"``authority.{name}``")


# ------------------------------------------------------------------------------------------ loop
class PlantLoop:
    """The plant's stepping logic around a :class:`PlantRunner` (see the module docstring).

    Each event returns the actions it produced, in order. ``on_action``, if given, is also called
    with each action the moment it is produced (the node publishes through it, so the applied
    setpoint goes out before the simulator advances, as the timing convention says).
    """

    def __init__(self, config: PlantNodeConfig, runner: PlantRunner,
                 clock: Callable[[], float] = time.monotonic,
                 on_action: Optional[Callable[[object], None]] = None,
                 verifier: Optional[au.Verifier] = None):
        """``verifier``: the keys of the command authority; None builds it from the configuration's
        key files (:func:`sfc_plant.config.build_verifier`; none when authority_key_file is '')."""
        self.config = config
        self.runner = runner
        self.clock = clock
        self._on_action = on_action
        self.lockstep = config.lockstep
        self.authority = CommandAuthority(
            config, verifier if verifier is not None else build_verifier(config), clock())
        self.last_hold_reason = ""
        self.phase = "startup"          # startup | running | done
        self.finished = False
        self.controller_lost = ""        # why the run ended early: the controller was gone
        self._commander_seen: Optional[float] = None    # wall time it was last on /sfc/setpoint
        # counters (reported on /diagnostics)
        self.misses = 0
        self.held_steps = 0
        self.last_accepted_step = -1
        self.k_published = -1
        self.pending: Optional[Flows] = None     # realtime: latest valid setpoint not yet applied
        self.step_event = ""                     # what happened at this step (for /diagnostics)
        # checkpoint and resume (sfc_plant.checkpoint): called with the loop before each sample
        self.checkpointer: Optional[Callable[["PlantLoop"], None]] = None
        self.resumed_step: Optional[int] = None  # the step a restarted plant resumed at
        self._resume_answer: Optional[Setpoint] = None   # a setpoint for it, received in start-up
        self._resume_skipped = 0                 # older setpoints (the writers' history) skipped
        # wall times
        self.wait_started: Optional[float] = None
        self.started_wall = clock()
        self.ready_since: Optional[float] = None
        self.first_sample_wall: Optional[float] = None
        self.sample_wall = clock()               # wall time of the newest sample's publication
        self.last_clock_s = -math.inf
        self.last_feed: Optional[Feed] = None

    # the authority's state, as the node and the tests read it
    verifier = _of_authority("verifier")
    command_mode = _of_authority("command_mode")
    operator_id = _of_authority("operator_id")
    refused = _of_authority("refused")
    accepted = _of_authority("accepted")
    refusals = _of_authority("refusals")
    last_refusal = _of_authority("last_refusal")

    def commanding_id(self) -> str:
        return self.authority.commanding_id()

    # ------------------------------------------------------------------------------ plumbing
    def _emit(self, out: list, action) -> None:
        out.append(action)
        if self._on_action is not None:
            self._on_action(action)

    def current_valid(self) -> Flows:
        """The setpoint that would be applied now: the pending valid one, else the applied one."""
        return self.pending if self.pending is not None else self.runner.applied

    def steps_per_10s_wall(self) -> float:
        """Samples advanced per 10 s of wall time since step 0 was published."""
        done = self.runner.step - (self.resumed_step or 0)
        if self.first_sample_wall is None or done == 0:
            return 0.0
        return 10.0 * done / max(self.clock() - self.first_sample_wall, 1e-9)

    def step_diagnostics(self) -> Tuple[Tuple[str, str], ...]:
        """The key/value pairs of the step status."""
        r = self.runner
        walls = r.step_wall_s
        kv = dict(
            mode=self.config.mode, step=r.step, sim_time_s=f"{r.t_s:.3f}", misses=self.misses,
            held_steps=self.held_steps, refused_setpoints=self.refused,
            accepted_setpoints=self.accepted, last_refusal=self.last_refusal,
            refused_by_reason=self.authority.refusals_text(), command_mode=self.command_mode,
            command_authority="on" if self.verifier is not None else "off (development)",
            hold_reason=self.last_hold_reason,
            step_wall_ms=f"{1e3 * walls[-1]:.3f}" if walls else "",
            mean_step_wall_ms=f"{1e3 * float(np.mean(walls)):.3f}" if walls else "",
            max_step_wall_ms=f"{1e3 * float(np.max(walls)):.3f}" if walls else "",
            applied_q_pm_m3s=repr(r.applied.q_pm_m3s), applied_q_air_m3s=repr(r.applied.q_air_m3s),
            applied_q_tm_m3s=repr(r.applied.q_tm_m3s), applied_source=r.applied.source,
            applied_answered_step=r.applied.step,
            steps_per_10s_wall=f"{self.steps_per_10s_wall():.2f}")
        return tuple((k, str(v)) for k, v in kv.items())

    def _clock_at_sample(self, out: list) -> None:
        t = self.runner.t_s
        if t >= self.last_clock_s:       # /clock never goes backwards
            self.last_clock_s = t
            self._emit(out, PublishClock(t))

    def _sample(self, out: list) -> None:
        """Publish /clock, feed, outlet, PSD and the status of the current step k."""
        r = self.runner
        k = r.step
        self._clock_at_sample(out)
        self.sample_wall = self.clock()
        feed = r.feed_at_step(k)
        if self.last_feed is not None and feed != self.last_feed:
            self._emit(out, Log("info", f"feed change at step {k} (t={r.t_s:.0f} s): w_cryst "
                                        f"{self.last_feed.w_cryst:g} -> {feed.w_cryst:g}"))
        self.last_feed = feed
        if not np.all(np.isfinite(r.y)):
            bad = [n for n, v in zip(OUTPUT_NAMES, r.y) if not math.isfinite(v)]
            self.step_event = (self.step_event + "; " if self.step_event else "") + (
                f"outlet of step {k} has non-finite {', '.join(bad)} (no slug or no crystals at the "
                f"outlet yet?); published as is")
            self._emit(out, Log("warn", self.step_event))
        if self.checkpointer is not None:    # before y_k goes out: a restart publishes it again
            self.checkpointer(self)
        self.k_published = k
        diagnostics = self.step_diagnostics()
        event, self.step_event = self.step_event, ""
        self._emit(out, PublishSample(
            step=k, t_s=r.t_s, feed=feed, y=np.array(r.y, dtype=float),
            particle_count=int(r.outlet.particle_count),
            psd_edges_m=np.asarray(r.outlet.psd_edges_m, dtype=float),
            psd_counts=np.asarray(r.outlet.psd_counts, dtype=float),
            warn=bool(event), message=event or f"step {k} ok", diagnostics=diagnostics))

    def _refuse(self, out: list, sp: Setpoint, category: str, reason: str) -> List:
        """Count a refusal (:meth:`CommandAuthority.refuse`). The RefuseSetpoint is returned, not
        passed to ``on_action``."""
        out.append(self.authority.refuse(sp, category, reason))
        return out

    def _advance(self, out: list, flows: Flows, held: bool = False, hold_reason: str = "") -> List:
        """Publish the applied input u_k, advance the simulator one sample, publish y_{k+1}."""
        r = self.runner
        self.last_hold_reason = hold_reason
        self._emit(out, PublishApplied(step=r.step, t_s=r.t_s, flows=flows, held=held, hold_reason=hold_reason))
        self.pending = None
        r.advance(flows)
        self._sample(out)
        max_steps = self.config.max_steps
        if max_steps and r.step >= max_steps:
            self._finish(out)
            return out
        if self.lockstep:
            self.wait_started = self.clock()
            self._emit(out, RestartTimeout())
        return out

    def _finish(self, out: list) -> None:
        self.phase = "done"
        wall = self.clock() - self.first_sample_wall
        self._emit(out, Log("info", (
            f"max_steps={self.config.max_steps} reached at t={self.runner.t_s:.1f} s (misses "
            f"{self.misses}, refused {self.refused}); throughput: {self.runner.step} steps in "
            f"{wall:.3f} s wall = {self.steps_per_10s_wall():.1f} steps per 10 s; exiting")))
        out += self.on_report_tick(self.authority.publishers)      # the last period's refusals, before the exit
        self._emit(out, Finish(max(self.config.exit_linger_s, 1e-3)))

    # -------------------------------------------------------------------------------- events
    def on_startup_tick(self, outlet_subscribers: int, setpoint_publishers: int,
                        diagnostics_subscribers: int = 0, missing_nodes: Sequence[str] = ()) -> List:
        """Startup: publish /clock; once the graph is ready (or the startup timeout passed) and
        settled, publish step 0 and start the step timers. ``missing_nodes``: the named subscribers
        (startup_*_subscriber_nodes) the graph does not show yet, as 'node on topic'."""
        out: list = []
        if self.phase != "startup":
            return out
        cfg = self.config
        self._clock_at_sample(out)
        waited = self.clock() - self.started_wall
        ready = (outlet_subscribers >= cfg.startup_min_outlet_subscribers
                 and setpoint_publishers >= cfg.startup_min_setpoint_publishers
                 and diagnostics_subscribers >= cfg.startup_min_diagnostics_subscribers
                 and not missing_nodes)
        if not ready and waited < cfg.startup_timeout_s:
            return out
        if not ready and self.ready_since is None:
            self._emit(out, Log("warn", (
                f"startup: after {waited:.1f} s only {outlet_subscribers} outlet subscribers / "
                f"{setpoint_publishers} setpoint publishers / {diagnostics_subscribers} diagnostics "
                f"subscribers (wanted {cfg.startup_min_outlet_subscribers} / "
                f"{cfg.startup_min_setpoint_publishers} / {cfg.startup_min_diagnostics_subscribers})"
                + (f", not yet subscribed: {', '.join(missing_nodes)}" if missing_nodes else "")
                + "; starting anyway")))
        if self.ready_since is None:
            self.ready_since = self.clock()
        if self.clock() - self.ready_since < cfg.startup_settle_s:
            return out
        self.phase = "running"
        self.first_sample_wall = self.clock()
        self._sample(out)
        if self.lockstep:
            self.wait_started = self.clock()
            self._emit(out, StartTimers(timeout_s=cfg.lockstep_timeout_s))
        else:
            clock_period = cfg.realtime_clock_period_s if cfg.realtime_clock_period_s > 0.0 else None
            self._emit(out, StartTimers(realtime_period_s=self.runner.sample_time_s / cfg.real_time_factor,
                                        clock_period_s=clock_period))
        if self.resumed_step is not None:
            self._resumed(out, waited)
        elif self.lockstep:
            self._emit(out, Log("info", f"step 0 at t={self.runner.t_s:.1f} s after {waited:.1f} s of start-up"))
        return out

    def _resumed(self, out: list, waited: float) -> None:
        """A restarted plant published the step of its checkpoint again: say so, then apply the
        answer to it that came in the start-up (the controller's latched setpoint), if any."""
        k = self.resumed_step
        self._emit(out, Log("info", (
            f"resumed from the checkpoint at step {k} (t={self.runner.t_s:.1f} s) after {waited:.1f} s of "
            f"start-up; {self._resume_skipped} older setpoints from the writers' history skipped")))
        max_steps = self.config.max_steps
        if max_steps and self.runner.step >= max_steps:
            self._finish(out)
            return
        answer, self._resume_answer = self._resume_answer, None
        if answer is not None:
            out += self.on_setpoint(answer)

    def on_setpoint(self, sp: Setpoint) -> List:
        """A setpoint arrived: refuse it with a reason, or accept it (lockstep: advance now;
        realtime: apply at the next sample tick)."""
        out: list = []
        bad = self.authority.screen(sp)     # lengths only
        if bad is not None:
            return self._refuse(out, sp, *bad)
        if self.phase != "running":
            if self.phase == "startup" and self.resumed_step is not None:
                # a restarted plant: the setpoint writers' history; the answer to its step is kept
                if int(sp.step) == self.resumed_step:
                    self._resume_answer = sp
                else:
                    self._resume_skipped += 1
                return out
            if self.phase == "startup":
                # nothing is published yet, so nothing can be answered
                self._refuse(out, sp, "not_started", "plant not started yet (no sample published)")
            return out
        bad = self.authority.check(sp)
        if bad is not None:
            return self._refuse(out, sp, *bad)
        r = self.runner
        bad = classify_setpoint(sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s, sp.source, sp.step, sp.stamp_s,
                                current_step=r.step, current_t_s=r.t_s, lockstep=self.lockstep,
                                last_accepted_step=self.last_accepted_step,
                                max_age_steps=self.config.realtime_max_setpoint_age_steps,
                                sample_time_s=r.sample_time_s)
        if bad is not None:
            return self._refuse(out, sp, *bad)
        self.authority.accept(sp)
        flows = Flows(float(sp.q_pm_m3s), float(sp.q_air_m3s), float(sp.q_tm_m3s), source=sp.source,
                      step=int(sp.step), controller_id=sp.controller_id, sequence=int(sp.sequence))
        self.last_accepted_step = int(sp.step)
        self.pending = flows
        if self.lockstep:
            self._advance(out, flows)
        return out

    def on_unreadable(self, step: int, reason: str, category: str = au.OVERSIZED) -> List:
        """A sample the node could not read within the bounds (a string over its bound, truncated):
        refused and counted like a setpoint, its content neither copied nor quoted."""
        out: list = []
        return self._refuse(out, Setpoint(math.nan, math.nan, math.nan, "", int(step), 0.0), category, reason)

    def on_timeout(self) -> List:
        """Lockstep: no valid setpoint for step k within lockstep_timeout_s: a miss, the applied
        setpoint is held for the step."""
        out: list = []
        if self.phase != "running" or self.wait_started is None:
            return out
        timeout = self.config.lockstep_timeout_s
        if self.clock() - self.wait_started < timeout * 0.999:
            return out
        self.misses += 1
        held = self.runner.applied
        self.step_event = (f"missed step {self.runner.step}: no valid setpoint within "
                           f"{timeout:g} s; holding {held.as_ml_min()}")
        self._emit(out, Log("warn", self.step_event))
        return self._advance(out, held, held=True,
                             hold_reason=f"lockstep miss: no valid setpoint within {timeout:g} s")

    def on_realtime_tick(self) -> List:
        """Realtime: advance one sample with the latest valid setpoint (or hold the applied one)."""
        out: list = []
        if self.phase != "running":
            return out
        if self.pending is None:
            self.held_steps += 1
            return self._advance(out, self.runner.applied, held=True,
                                 hold_reason="realtime: no new valid setpoint since the last sample")
        return self._advance(out, self.pending)

    def on_realtime_clock(self) -> List:
        """Realtime: interpolated sim time between samples, t_k + elapsed wall x RTF, below t_k+1."""
        out: list = []
        if self.phase != "running":
            return out
        r = self.runner
        ahead = min((self.clock() - self.sample_wall) * self.config.real_time_factor,
                    r.sample_time_s * (1.0 - 1e-6))
        t = r.t_s + max(ahead, 0.0)
        if t > self.last_clock_s:
            self.last_clock_s = t
            self._emit(out, PublishClock(t))
        return out

    def set_command_mode(self, mode: str, who: str = "") -> List:
        """``command_mode`` changed (a parameter set): log who/when as a warning and report at once.
        ValueError for a mode that is not one of COMMAND_MODES."""
        out: list = []
        log = self.authority.set_mode(mode, who, self.runner.step, self.runner.t_s)
        if log is None:
            return out
        self._emit(out, log)
        out += self.on_report_tick(self.authority.publishers, restart_window=False)
        return out

    def on_report_tick(self, publishers: Sequence[str] = (), restart_window: bool = True) -> List:
        """The command authority report (:meth:`CommandAuthority.report`: one
        :class:`PublishAuthority`, a log line when something was refused and one when the
        unauthorized publishers change), then the check for a lost controller."""
        out: list = []
        now = self.clock()
        for action in self.authority.report(publishers, now, self.runner.t_s, self.current_valid(),
                                            restart_window=restart_window):
            self._emit(out, action)
        out += self._check_controller(self.authority.publishers, self.authority.commander_node(), now)
        return out

    def _check_controller(self, names: Sequence[str], commander: str, now: float) -> List:
        """Lockstep: once the commanding node, seen on /sfc/setpoint before, has been missing
        from its publishers for ``controller_lost_timeout_s``, the run ends (exit code
        :data:`EXIT_CONTROLLER_LOST`): one line saying so, then the usual linger."""
        out: list = []
        timeout = self.config.controller_lost_timeout_s
        if not self.lockstep or timeout <= 0 or self.phase != "running":
            return out
        if any(name_matches(n, commander) for n in names):
            self._commander_seen = now
        elif self._commander_seen is not None and now - self._commander_seen >= timeout:
            self.controller_lost = bounded(
                f"controller {commander!r} lost: gone from /sfc/setpoint for {now - self._commander_seen:.1f} s "
                f"(controller_lost_timeout_s {timeout:g}) at step {self.runner.step}, t={self.runner.t_s:.1f} s "
                f"(misses {self.misses}, the setpoint {self.runner.applied.as_ml_min()} held)", MAX_MESSAGE_CHARS)
            self.phase = "done"
            self._emit(out, Log("warn", f"{self.controller_lost}; ending the run (exit code "
                                        f"{EXIT_CONTROLLER_LOST})"))
            self._emit(out, Finish(max(self.config.exit_linger_s, 1e-3)))
        return out

    def on_linger_done(self) -> List:
        """The exit linger after max_steps is over."""
        out: list = []
        if self.phase == "done" and not self.finished:
            self.finished = True
            self._emit(out, Exit())
        return out
