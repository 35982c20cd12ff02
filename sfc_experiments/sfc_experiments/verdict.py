"""What a run is worth: the one :class:`Verdict`, computed in one place (:func:`judge`).

Items, each with its exit code (:mod:`sfc_experiments.exits`):

* ``controller_lost``: the plant ended the run, its controller was gone (exit 5);
* ``alarms``: an authority alarm on /diagnostics during the run (exit 4);
* ``complete``: every control step's messages are in the bag (:mod:`sfc_experiments.completeness`;
  exit 3 unless the request allows an incomplete bag, whose KPIs are then marked);
* ``held_steps`` / ``foreign_steps``: the plant held its previous setpoint (a lockstep miss) or
  applied flows from neither the MPC nor its fallback (exit 3; held steps are accepted with
  ``allow_holds``); ``unauthenticated_steps``: the MPC answered with its fallback because only
  forged / replayed states came (exit 3);
* ``deadline_passed_steps``: MPC answers that were fallbacks because the scenario's wall-clock
  ``deadline_s`` passed (exit 3: the result then depends on the machine's load; in lockstep there
  is no deadline unless the scenario sets one);
* ``unfinished_faults``: a fault the request asked for (``sfc run --two-hosts --link-down`` /
  ``--kill-side``, :class:`~sfc_experiments.request.Fault`) that the run ended before it had
  happened in full -- the link never went down, or was still down, or the side was never killed
  (exit 3: the run is not the experiment asked for);
* ``fallbacks`` / ``solver_fallbacks``: counted and shown, not a rejection by themselves (the
  paper's KPIs count fallback steps like any other);
* ``restarts``: a node that died and was restarted by its role's policy (sfc_contract.graph
  RestartPolicy), one line each, named and not a rejection; the steps the plant held while the
  restarted MPC or estimator was away (``restart_held_steps``, sfc_experiments.completeness) are
  the restarts' cost, counted and accepted. Any other held step still rejects.

``Verdict.reasons`` lists the rejecting items in priority order; ``accepted`` is true without any.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Tuple

from .exits import Exit


@dataclass(frozen=True)
class Verdict:
    complete: Optional[bool] = None          # None: no bag to check (--no-record, in-process)
    missing_lines: Tuple[str, ...] = ()       # what the bag misses (sfc_experiments.completeness)
    alarms: Tuple[str, ...] = ()              # one line per alarmed status (sfc_experiments.alarms)
    controller_lost: str = ""                 # the plant's line when it ended the run
    held_steps: int = 0                       # over the whole run, warm-up included
    foreign_steps: int = 0
    held_share: float = 0.0                   # of the control steps
    foreign_share: float = 0.0
    unauthenticated_steps: int = 0
    deadline_passed_steps: int = 0
    fallbacks: int = 0
    solver_fallbacks: int = 0
    unfinished_faults: Tuple[str, ...] = ()   # one line per fault the run did not complete
    restarts: Tuple[str, ...] = ()            # one line per restart of a node during the run
    restart_held_steps: int = 0               # held steps while a restarted node was away (of held_steps)
    allow_holds: bool = False
    allow_incomplete: bool = False
    reasons: Tuple[Tuple[Exit, str], ...] = field(default=())

    @property
    def accepted(self) -> bool:
        return not self.reasons

    @property
    def ok(self) -> bool:
        """The same as ``accepted`` (what a user's test asserts: ``assert run.verdict.ok``)."""
        return self.accepted

    @property
    def exit_code(self) -> Exit:
        return self.reasons[0][0] if self.reasons else Exit.OK

    @property
    def reason(self) -> str:
        """The rejecting items in one line ('' when accepted)."""
        return "; ".join(text for _, text in self.reasons)

    def label(self) -> str:
        """``accepted`` or ``rejected: <reason>`` (what a sweep's table shows)."""
        return "accepted" if self.accepted else f"rejected: {self.reason}"

    def to_dict(self) -> dict:
        return {"accepted": self.accepted, "exit_code": int(self.exit_code), "reasons": [t for _, t in self.reasons],
                "complete": self.complete, "alarms": list(self.alarms), "controller_lost": self.controller_lost,
                "held_steps": self.held_steps, "foreign_steps": self.foreign_steps,
                "unauthenticated_steps": self.unauthenticated_steps,
                "deadline_passed_steps": self.deadline_passed_steps, "fallbacks": self.fallbacks,
                "solver_fallbacks": self.solver_fallbacks, "unfinished_faults": list(self.unfinished_faults),
                "restarts": list(self.restarts), "restart_held_steps": self.restart_held_steps}

    def notes(self) -> Tuple[str, ...]:
        """What an accepted run still has to say: its restarts and what they cost."""
        out = tuple(f"restart: {line}" for line in self.restarts)
        if self.restart_held_steps:
            out += (f"{self.restart_held_steps} step(s) held while a restarted node was away (accepted)",)
        return out


def _reasons(v: Verdict) -> List[Tuple[Exit, str]]:
    out: List[Tuple[Exit, str]] = []
    if v.controller_lost:
        out.append((Exit.CONTROLLER_LOST, f"controller lost ({v.controller_lost})"))
    if v.alarms:
        out.append((Exit.ALARM, f"authority alarm ({len(v.alarms)} status(es) in ERROR)"))
    # first of the rejections: a fault cut short by the run's end explains the holds and gaps after it
    if v.unfinished_faults:
        out.append((Exit.REJECTED, f"{len(v.unfinished_faults)} fault(s) asked for did not happen in full: "
                                   + "; ".join(v.unfinished_faults)))
    if v.complete is False and not v.allow_incomplete:
        out.append((Exit.REJECTED, f"incomplete bag ({len(v.missing_lines)} kind(s) of message missing steps)"))
    if v.foreign_steps:
        out.append((Exit.REJECTED, f"{v.foreign_steps} step(s) applied flows that came neither from the MPC nor "
                                   f"from its fallback ({100 * v.foreign_share:.1f} % of the control steps; "
                                   "/sfc/plant/applied_setpoint source other than mpc / fallback)"))
    other_held = v.held_steps - v.restart_held_steps
    if other_held > 0 and not v.allow_holds:
        also = f", besides {v.restart_held_steps} while a restarted node was away" if v.restart_held_steps else ""
        out.append((Exit.REJECTED, f"{other_held} step(s) held the previous setpoint (lockstep misses{also}: "
                                   f"{100 * v.held_share:.1f} % of the control steps held); "
                                   "--allow-holds accepts them"))
    if v.unauthenticated_steps:
        out.append((Exit.REJECTED, f"{v.unauthenticated_steps} step(s) answered with the MPC's fallback: no "
                                   "authenticated NARX state came for them, only forged / replayed ones (refused; "
                                   "docs/authority.md)"))
    if v.deadline_passed_steps:
        out.append((Exit.REJECTED, f"{v.deadline_passed_steps} MPC answer(s) passed the scenario's deadline_s "
                                   "(a fallback that depends on the machine's load)"))
    return out


def _share(value) -> float:
    return 0.0 if value is None or value != value else float(value)


def judge(kpis: Optional[dict] = None, completeness=None, alarms=None, controller_lost: str = "",
          allow_holds: bool = False, allow_incomplete: bool = False, unfinished_faults=(),
          restarts=()) -> Verdict:
    """The verdict of one run from its KPIs (sfc_experiments.kpi), the completeness check of its
    bag (None without a bag), its alarm summary (sfc_experiments.alarms.AlarmSummary or None),
    the plant's controller-lost line ('' when it did not end the run so) and the lines of the
    request's faults that did not happen in full (its network's ``unfinished()``), the lines of the
    restarts during the run (sfc_experiments.api's supervision)."""
    k = kpis or {}
    v = Verdict(complete=None if completeness is None else bool(completeness.complete),
                missing_lines=tuple(completeness.lines()) if completeness is not None else (),
                alarms=tuple(alarms.lines()) if alarms is not None else (),
                controller_lost=controller_lost,
                held_steps=int(k.get("applied_hold_steps", 0) or 0),
                foreign_steps=int(k.get("applied_other_steps", 0) or 0),
                held_share=_share(k.get("applied_hold_share")), foreign_share=_share(k.get("applied_other_share")),
                unauthenticated_steps=int(k.get("unauthenticated_input_steps", 0) or 0),
                deadline_passed_steps=int(k.get("deadline_passed_steps", 0) or 0),
                fallbacks=int(k.get("fallbacks", 0) or 0), solver_fallbacks=int(k.get("solver_fallbacks", 0) or 0),
                unfinished_faults=tuple(unfinished_faults), allow_holds=allow_holds, allow_incomplete=allow_incomplete,
                restarts=tuple(restarts), restart_held_steps=int(k.get("restart_held_steps", 0) or 0))
    return Verdict(**{**v.__dict__, "reasons": tuple(_reasons(v))})
