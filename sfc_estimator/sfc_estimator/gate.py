"""When the estimator hands over a NARX state (no ROS import): the estimator node's logic per
message, which the node and the in-process closed loop (sfc_experiments.inprocess) both run.

The state of step k is released once the measurement y_k, the applied input u_{k-1} and (with
``wait_for_feed_each_sample``) the feed of t_k are in. A measurement that breaks the history is
released at once, not valid, with the reason; a stale or duplicate one is ignored. A newer sample
before the inputs of the pending one releases the pending one as it is ("forced"); so does the
node's wall-clock wait (``input_wait_timeout_s``), which the caller runs: :meth:`StateGate.on_outlet`
says when to start it (``Released.wait``) and the caller calls :meth:`StateGate.on_wait_timeout`
when it expires.

A restarted estimator primes (``priming``, :meth:`StateGate.end_priming`): the plant's writers keep
their history (outlet, applied setpoints, feed: transient local), which a new reader gets at once;
while priming, every sample is taken in and nothing is released, and at the end the state of the
newest step is released once (the one the plant may be waiting for), its history full: no LAG new
steps to wait for.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

from sfc_contract.narx import NarxState

from .narx import EstimatorConfig


@dataclass
class Release:
    """One state to publish, with the reason the message carries."""

    state: NarxState
    reason: str


@dataclass
class Released:
    """What one event gives: the states to publish (in order), warnings to log, whether the
    caller should (re)start the wall-clock wait for the pending state's inputs, and whether the
    measurement was ignored (stale or duplicate)."""

    states: List[Release] = field(default_factory=list)
    warnings: List[str] = field(default_factory=list)
    wait: bool = False
    ignored: bool = False


class StateGate:
    """The estimator (``cfg.estimator()``) and its release rule."""

    def __init__(self, cfg: EstimatorConfig):
        self.cfg = cfg
        self.core = cfg.estimator()
        self.pending_step: Optional[int] = None
        self.released = 0
        self.ignored = 0
        self.priming = False
        self.primed = 0          # samples taken in while priming

    def end_priming(self) -> Released:
        """The history is in: the newest step's state is released (if any sample came), at once
        when its inputs are in, else as a pending one (``Released.wait``)."""
        out = Released()
        if not self.priming:
            return out
        self.priming = False
        if self.core.newest_step is not None:
            # pending as if its outlet had just come: released now, or once its inputs are in (or
            # the caller's wait for them expires), as any state
            self.pending_step = self.core.newest_step
            out.wait = not self._try(out)
        return out

    # ------------------------------------------------------------------------------ events
    def on_feed(self, t_s: float, w_cryst: float) -> Released:
        out = Released()
        reason = self.core.add_feed(t_s, w_cryst)
        if reason is not None:
            out.warnings.append("feed refused: " + reason)
        self._try(out)
        return out

    def on_input(self, step: int, q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float) -> Released:
        out = Released()
        reason = self.core.add_applied_input(step, q_pm_m3s, q_air_m3s, q_tm_m3s)
        if reason is not None:
            out.warnings.append("input refused: " + reason)
        self._try(out)
        return out

    def on_outlet(self, step: int, t_s: float, y, particle_count: int) -> Released:
        out = Released()
        if self.pending_step is not None:
            # a newer sample arrived before the inputs of the pending one: release what we have
            self._release(out, forced=True)
        rej = self.core.add_measurement(step, t_s, y, particle_count)
        if rej is not None and not rej.breaks_history:
            self.ignored += 1
            out.ignored = True
            out.warnings.append(rej.reason)
            return out
        self.pending_step = step
        if rej is not None:
            out.warnings.append(rej.reason)
            self._release(out, forced=True)
            return out
        if self.priming:
            self.primed += 1
        if not self._try(out):
            out.wait = not self.priming
        return out

    def on_wait_timeout(self) -> Released:
        """The wall-clock wait for the pending state's inputs expired: release it as it is."""
        out = Released()
        if self.pending_step is not None:
            self._release(out, forced=True)
        return out

    # ------------------------------------------------------------------------------ rule
    def inputs_ready(self) -> bool:
        core = self.core
        k = core.newest_step
        if k is None:
            return False
        if k >= 1 and not core.has_input(k - 1):
            return False
        if self.cfg.wait_for_feed_each_sample:
            tf = core.newest_feed_time()
            if tf is None or tf < core.newest_t_s - core.time_tol_s:
                return False
        return True

    def _try(self, out: Released) -> bool:
        if self.pending_step is None or not self.inputs_ready():
            return False
        self._release(out, forced=False)
        return True

    def _release(self, out: Released, forced: bool) -> None:
        self.pending_step = None
        if self.priming:          # history: nothing goes out before the newest step's state
            return
        st = self.core.state()
        if st is None:
            return
        reason = st.reason
        if forced and not st.valid and not self.inputs_ready():
            reason = (reason + "; " if reason else "") + (
                f"published after waiting {self.cfg.input_wait_timeout_s:g} s for inputs/feed")
        self.released += 1
        out.states.append(Release(st, reason))
