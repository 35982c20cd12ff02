"""NARX history and measurement validation core (plain Python + numpy, NO ROS import).

The NARX convention (names, order, lag, sample time, the state) is the contract's
(:mod:`sfc_contract.narx`, docs/architecture.md "NARX convention"): the published state for step k
holds y_history = [y_k, ..., y_{k-L+1}] and u_history = [u_{k-1}, ..., u_{k-L}] (inputs already
applied); the MPC adds its decision u_k to form the regressor (:meth:`NarxState.regressor`).

The w_cryst entry of u_j is the feed crystal mass fraction in effect at t_j (the plant applies the feed
of the interval start for the whole interval); ``NarxState.w_cryst`` is the feed at t_k.

Validation of every measurement (the estimator's job; reasons are returned as text, nothing raises on
bad data):

* every output finite;
* physically plausible (:data:`PLAUSIBLE_RANGES`):
  - temperatures 273.15 K .. 373.15 K (liquid water at ambient pressure; the plant runs 293-330 K);
  - concentration 0 .. 0.5 kg/kg (L-alanine solubility at 100 degC is about 0.28 kg/kg, feed 0.19);
  - d10/d50/d90 in (0, 3.18e-3] m (a crystal cannot exceed the process tube's inner diameter);
  - d10 <= d50 <= d90 (number quantiles are ordered; ``quantile_order_tol_m`` allows for noise);
  - particle_count, when given, >= 1 (quantiles of an empty population mean nothing);
* in order: the step increases, and the stamp advances by sample_time_s per step (within time_tol_s);
* not stale or duplicate: a step (or stamp) not newer than the newest one seen is ignored (it does
  not break the history, but it is reported).

A rejected value (non-finite, implausible, inconsistent stamp) breaks the output history: the state
is not valid until L consecutive valid samples have been collected again. A gap in the step sequence
(a lost sample) also restarts the history from the new sample.

The node's parameters are :class:`EstimatorConfig` (sfc_bringup/config/estimator.yaml lists them).
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence

import numpy as np

from sfc_contract.config import check_value, param, param_specs
from sfc_contract.narx import INPUT_NAMES, LAG, N_U, N_Y, OUTPUT_NAMES, SAMPLE_TIME_S, NarxState
from sfc_contract.topics import APPLIED_SETPOINT

__all__ = ["EstimatorConfig", "INPUT_NAMES", "INPUT_RANGES", "LAG", "NarxEstimator", "NarxState",
           "OUTPUT_NAMES", "PLAUSIBLE_RANGES", "Rejection", "SAMPLE_TIME_S", "check_inputs",
           "check_outputs", "outputs_from_mapping"]

#: physically plausible range (inclusive lower, inclusive upper) of each output, SI units
PLAUSIBLE_RANGES = {
    "t_pm_k": (273.15, 373.15),
    "t_tm_k": (273.15, 373.15),
    "c_pm_kgkg": (0.0, 0.5),
    "d10_m": (0.0, 3.18e-3),
    "d50_m": (0.0, 3.18e-3),
    "d90_m": (0.0, 3.18e-3),
}
#: the lower bound of these outputs is exclusive (a size of exactly 0 is not a crystal)
_EXCLUSIVE_LOWER = ("d10_m", "d50_m", "d90_m")

#: plausible range of applied inputs (a superset of the operating window; SI units)
INPUT_RANGES = {
    "q_pm_m3s": (0.0, 1e-4),
    "q_tm_m3s": (0.0, 1e-3),
    "q_air_m3s": (0.0, 1e-4),
    "w_cryst": (0.0, 1.0),
}


@dataclass(frozen=True)
class Rejection:
    """Why a sample was not accepted.  ``breaks_history`` is False for stale/duplicate samples."""

    step: int
    reason: str
    breaks_history: bool


def outputs_from_mapping(values: Mapping[str, float]) -> np.ndarray:
    """The output vector (6,) in OUTPUT_NAMES order from a mapping (e.g. an Outlet's fields)."""
    missing = [n for n in OUTPUT_NAMES if n not in values]
    if missing:
        raise KeyError(f"outputs_from_mapping: missing outputs {missing}")
    return np.array([float(values[n]) for n in OUTPUT_NAMES], dtype=float)


def check_outputs(y: Sequence[float], particle_count: Optional[int] = None,
                  ranges: Mapping[str, tuple] = PLAUSIBLE_RANGES,
                  quantile_order_tol_m: float = 0.0) -> Optional[str]:
    """Return None if the output vector is finite and plausible, else the reason (text)."""
    y = np.asarray(y, dtype=float).reshape(-1)
    if y.shape != (len(OUTPUT_NAMES),):
        return f"expected {len(OUTPUT_NAMES)} outputs, got {y.size}"
    bad = [f"{n}={float(v)!r}" for n, v in zip(OUTPUT_NAMES, y) if not math.isfinite(v)]
    if bad:
        return "non-finite " + ", ".join(bad)
    for n, v in zip(OUTPUT_NAMES, y):
        lo, hi = ranges[n]
        low_bad = v <= lo if n in _EXCLUSIVE_LOWER else v < lo
        if low_bad or v > hi:
            lo_br = "(" if n in _EXCLUSIVE_LOWER else "["
            return f"{n}={v:.6g} outside plausible range {lo_br}{lo:.6g}, {hi:.6g}]"
    d10, d50, d90 = y[3], y[4], y[5]
    if d10 > d50 + quantile_order_tol_m or d50 > d90 + quantile_order_tol_m:
        return (f"quantiles out of order: d10_m={d10:.6g}, d50_m={d50:.6g}, d90_m={d90:.6g} "
                f"(tolerance {quantile_order_tol_m:g} m)")
    if particle_count is not None and int(particle_count) < 1:
        return f"particle_count={int(particle_count)}: empty outlet population"
    return None


def check_inputs(q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float) -> Optional[str]:
    """Return None if the applied flows are finite and plausible, else the reason."""
    for n, v in (("q_pm_m3s", q_pm_m3s), ("q_air_m3s", q_air_m3s), ("q_tm_m3s", q_tm_m3s)):
        if not math.isfinite(v):
            return f"non-finite {n}={v!r}"
        lo, hi = INPUT_RANGES[n]
        if v < lo or v > hi:
            return f"{n}={v:.6g} outside plausible range [{lo:g}, {hi:g}]"
    return None


@dataclass
class _Sample:
    step: int
    t_s: float
    y: np.ndarray


@dataclass
class EstimatorConfig:
    """The estimator node's parameters (names, defaults, ranges and descriptions of its ROS
    parameters, see ``sfc_ros.params.declare_config``). Raises ValueError naming a value that does
    not fit."""

    lag: int = param(LAG, "NARX lag (samples held)", lo=1, hi=64)
    sample_time_s: float = param(SAMPLE_TIME_S, "plant sample time [s]", lo=1.0, hi=3600.0)
    psd_smoothing_alpha: float = param(
        0.0, "exponential smoothing of d10/d50/d90 (0 = off, raw data for the CQR model; a = weight "
        "of the new sample)", lo=0.0, hi=1.0)
    quantile_order_tol_m: float = param(
        0.0, "tolerated d10>d50 or d50>d90 [m] (for noisy measurements)", lo=0.0, hi=1e-3)
    time_tol_s: float = param(1e-3, "stamp tolerance [s]", lo=0.0, hi=10.0)
    input_wait_timeout_s: float = param(
        2.0, "wall seconds to wait for u_{k-1} and the feed before publishing anyway", lo=0.0, hi=3600.0)
    wait_for_feed_each_sample: bool = param(
        True, "wait for a feed message stamped t_k (the plant publishes one every sample); false for "
        "feeds published on change only")
    applied_input_topic: str = param(APPLIED_SETPOINT, "FlowSetpoint topic of the applied inputs")
    startup_min_state_subscribers: int = param(
        0, "subscribe the inputs only once the NARX state writer has this many matched readers (the "
        "controller and the listeners: across a lossy link a late match loses the first states; "
        "sfc_ros.readiness). 0 = at once", lo=0, hi=1000)
    startup_match_timeout_s: float = param(
        30.0, "longest wall wait for startup_min_state_subscribers before subscribing anyway", lo=0.0,
        hi=3600.0)
    authority_keyring_file: str = param(
        "", "key ring (sfc_contract.loop_auth, mode 0600; docs/authority.md): its own key signs the "
        "NARX state, authority_plant_id's key verifies outlet, feed and applied setpoint before use. "
        "'' = unsigned and unverified (development)")
    authority_plant_id: str = param("sfc_plant", "the signer id of the plant, the only producer of the "
                                    "outlet, feed and applied setpoint this node uses")

    def __post_init__(self):
        problems = [p for p in (check_value(s, getattr(self, s.name)) for s in param_specs(type(self))) if p]
        if problems:
            raise ValueError("EstimatorConfig: " + "; ".join(problems))

    def estimator(self) -> "NarxEstimator":
        """The core configured by these parameters."""
        return NarxEstimator(lag=self.lag, sample_time_s=self.sample_time_s, time_tol_s=self.time_tol_s,
                             psd_smoothing_alpha=self.psd_smoothing_alpha,
                             quantile_order_tol_m=self.quantile_order_tol_m)


@dataclass
class NarxEstimator:
    """Collects outlet measurements, applied inputs and the feed; assembles the NARX state.

    Parameters: lag, sample_time_s, time_tol_s (stamp tolerance), psd_smoothing_alpha (0 = off;
    otherwise exponential smoothing y_s = a*y + (1-a)*y_s_prev of d10/d50/d90, restarted whenever
    the history breaks), quantile_order_tol_m, max_inputs_kept.
    """

    lag: int = LAG
    sample_time_s: float = SAMPLE_TIME_S
    time_tol_s: float = 1e-3
    psd_smoothing_alpha: float = 0.0
    quantile_order_tol_m: float = 0.0
    max_inputs_kept: int = 64
    _hist: list = field(default_factory=list, repr=False)          # accepted samples, newest last
    _inputs: "OrderedDict[int, np.ndarray]" = field(default_factory=OrderedDict, repr=False)
    _feeds: list = field(default_factory=list, repr=False)         # [(t_s, w_cryst)], sorted
    _last_step: Optional[int] = field(default=None, repr=False)
    _last_t: Optional[float] = field(default=None, repr=False)
    _newest_step: Optional[int] = field(default=None, repr=False)
    _newest_t: Optional[float] = field(default=None, repr=False)
    _newest_rejection: Optional[str] = field(default=None, repr=False)
    _gap_reason: Optional[str] = field(default=None, repr=False)
    _smooth: Optional[np.ndarray] = field(default=None, repr=False)
    _t0: Optional[float] = field(default=None, repr=False)
    counts: dict = field(default_factory=lambda: {"accepted": 0, "rejected": 0, "ignored": 0,
                                                  "gaps": 0, "restarts": 0}, repr=False)

    def __post_init__(self):
        if int(self.lag) < 1:
            raise ValueError(f"NarxEstimator: lag must be >= 1, got {self.lag}")
        if not (math.isfinite(self.sample_time_s) and self.sample_time_s > 0):
            raise ValueError(f"NarxEstimator: sample_time_s must be > 0, got {self.sample_time_s}")
        if not (0.0 <= self.psd_smoothing_alpha <= 1.0):
            raise ValueError("NarxEstimator: psd_smoothing_alpha must be in [0, 1] (0 = off), got "
                             f"{self.psd_smoothing_alpha}")
        self.lag = int(self.lag)

    # ------------------------------------------------------------------ inputs
    def reset(self, keep_feeds_until_s: Optional[float] = None) -> None:
        """Forget everything (e.g. after a plant restart); optionally keep feeds stamped <= a time."""
        self._hist.clear()
        self._inputs.clear()
        if keep_feeds_until_s is None:
            self._feeds.clear()
        else:
            self._feeds = [f for f in self._feeds if f[0] <= keep_feeds_until_s + self.time_tol_s]
        self._last_step = self._last_t = None
        self._newest_step = self._newest_t = None
        self._newest_rejection = self._gap_reason = None
        self._smooth = None
        self._t0 = None

    def add_feed(self, t_s: float, w_cryst: float) -> Optional[str]:
        """Record the feed crystal mass fraction in effect from t_s on.  Returns a reason if refused."""
        if not (math.isfinite(t_s) and math.isfinite(w_cryst)):
            return f"non-finite feed t_s={t_s!r} w_cryst={w_cryst!r}"
        lo, hi = INPUT_RANGES["w_cryst"]
        if not lo <= w_cryst <= hi:
            return f"w_cryst={w_cryst:.6g} outside plausible range [{lo:g}, {hi:g}]"
        # keep sorted by time; a repeat at the same time overwrites
        feeds = [f for f in self._feeds if abs(f[0] - t_s) > self.time_tol_s]
        feeds.append((float(t_s), float(w_cryst)))
        feeds.sort(key=lambda f: f[0])
        self._feeds = feeds[-(self.max_inputs_kept + 1):]
        return None

    def feed_at(self, t_s: float) -> float:
        """The w_cryst in effect at t_s (latest feed stamped <= t_s + tol); NaN if none known."""
        w = math.nan
        for ft, fw in self._feeds:
            if ft <= t_s + self.time_tol_s:
                w = fw
            else:
                break
        return w

    def newest_feed_time(self) -> Optional[float]:
        return self._feeds[-1][0] if self._feeds else None

    def add_applied_input(self, step: int, q_pm_m3s: float, q_air_m3s: float,
                          q_tm_m3s: float) -> Optional[str]:
        """Record the flows applied during [t_step, t_step+1).  Returns a reason if refused."""
        reason = check_inputs(q_pm_m3s, q_air_m3s, q_tm_m3s)
        if reason is not None:
            return f"applied input for step {step}: {reason}"
        step = int(step)
        self._inputs[step] = np.array([q_pm_m3s, q_tm_m3s, q_air_m3s], dtype=float)
        self._inputs.move_to_end(step)
        while len(self._inputs) > self.max_inputs_kept:
            self._inputs.popitem(last=False)
        return None

    def has_input(self, step: int) -> bool:
        return int(step) in self._inputs

    # ------------------------------------------------------------ measurements
    def add_measurement(self, step: int, t_s: float, y: Sequence[float],
                        particle_count: Optional[int] = None) -> Optional[Rejection]:
        """Ingest the outlet measurement y_step taken at t_s.  Returns None if accepted."""
        step = int(step)
        t_s = float(t_s)
        # -- order: stale / duplicate / plant restart
        if self._last_step is not None:
            if step == 0 and self._last_step > 0 and abs(t_s - (self._t0 or 0.0)) > self.time_tol_s:
                # a new plant run starts at step 0 with a different stamp: start over
                self.reset(keep_feeds_until_s=t_s)
                self.counts["restarts"] += 1
            elif step <= self._last_step:
                kind = "duplicate" if step == self._last_step else "stale (out of order)"
                self.counts["ignored"] += 1
                return Rejection(step, f"measurement step {step} at t={t_s:.6g} s is {kind}: newest "
                                 f"seen is step {self._last_step}", breaks_history=False)
            elif self._last_t is not None and t_s <= self._last_t + self.time_tol_s:
                self.counts["ignored"] += 1
                return Rejection(step, f"measurement step {step} stamp t={t_s:.6g} s is not newer "
                                 f"than the newest seen t={self._last_t:.6g} s (stale)",
                                 breaks_history=False)
        if step == 0 or self._last_step is None:
            self._t0 = t_s - step * self.sample_time_s
        prev_step, prev_t = self._last_step, self._last_t
        self._last_step, self._last_t = step, t_s
        self._newest_step, self._newest_t = step, t_s
        self._newest_rejection = None
        # -- values
        y = np.asarray(y, dtype=float).reshape(-1)
        reason = check_outputs(y, particle_count, quantile_order_tol_m=self.quantile_order_tol_m)
        if reason is None and prev_step is not None:
            expected = prev_t + (step - prev_step) * self.sample_time_s
            if abs(t_s - expected) > self.time_tol_s:
                reason = (f"stamp t={t_s:.6g} s inconsistent with step {step}: expected "
                          f"{expected:.6g} s (step {prev_step} at {prev_t:.6g} s + "
                          f"{step - prev_step} x {self.sample_time_s:g} s)")
        if reason is not None:
            self._hist.clear()
            self._smooth = None
            self._gap_reason = None
            self._newest_rejection = f"measurement step {step} rejected: {reason}"
            self.counts["rejected"] += 1
            return Rejection(step, self._newest_rejection, breaks_history=True)
        # -- gap: lost samples restart the history (the new sample itself is fine)
        if self._hist and step != self._hist[-1].step + 1:
            self.counts["gaps"] += 1
            self._gap_reason = (f"gap in measurements: step {self._hist[-1].step} then {step}")
            self._hist.clear()
            self._smooth = None
        y_used = y.copy()
        if self.psd_smoothing_alpha > 0.0:
            a = self.psd_smoothing_alpha
            if self._smooth is None:
                self._smooth = y[3:6].copy()
            else:
                self._smooth = a * y[3:6] + (1.0 - a) * self._smooth
            y_used[3:6] = self._smooth
        self._hist.append(_Sample(step, t_s, y_used))
        if len(self._hist) > self.lag:
            del self._hist[0]
        if len(self._hist) == self.lag:
            self._gap_reason = None
        self.counts["accepted"] += 1
        return None

    @property
    def newest_step(self) -> Optional[int]:
        return self._newest_step

    @property
    def newest_t_s(self) -> Optional[float]:
        return self._newest_t

    def missing_inputs(self) -> list:
        """Steps j in k-lag..k-1 (j >= 0) whose applied input is not known yet, for the newest k."""
        k = self._newest_step
        if k is None:
            return []
        return [j for j in range(k - 1, k - self.lag - 1, -1) if j >= 0 and j not in self._inputs]

    # ------------------------------------------------------------------- state
    def state(self) -> Optional[NarxState]:
        """The NARX state for the newest measurement (None before any measurement)."""
        k = self._newest_step
        if k is None:
            return None
        lag = self.lag
        y_hist = np.full((lag, N_Y), np.nan)
        u_hist = np.full((lag, N_U), np.nan)
        w_now = self.feed_at(self._newest_t)
        reasons = []
        if self._newest_rejection is not None:
            reasons.append(self._newest_rejection)
        else:
            # rows of consecutive accepted samples ending at step k
            for i, s in enumerate(reversed(self._hist)):
                if s.step != k - i:
                    break
                y_hist[i] = s.y
            n_have = int(np.sum(np.all(np.isfinite(y_hist), axis=1)))
            if n_have < lag:
                why = f"history not full: {n_have} of {lag} consecutive valid measurements"
                if self._gap_reason is not None and n_have < lag:
                    why += f" (since {self._gap_reason})"
                reasons.append(why)
        missing_u = []
        before_start = 0
        for i in range(lag):
            j = k - 1 - i
            u = self._inputs.get(j) if j >= 0 else None
            if u is None:
                if j >= 0:
                    missing_u.append(j)
                else:               # before step 0: nothing to wait for, the history is not full
                    before_start += 1
                continue
            t_j = self._newest_t - (k - j) * self.sample_time_s
            w_j = self.feed_at(t_j)
            u_hist[i, :3] = u
            u_hist[i, 3] = w_j
            if not math.isfinite(w_j):
                missing_u.append(j)
        if before_start:
            reasons.append(f"input history not full: {lag - before_start} of {lag} applied inputs")
        if missing_u:
            shown = ", ".join(str(j) for j in missing_u)
            reasons.append(f"applied inputs (or feed) unknown for steps {shown}")
        if not math.isfinite(w_now):
            reasons.append("no feed condition received")
        valid = not reasons
        return NarxState(y_history=y_hist, u_history=u_hist, w_cryst=w_now, step=k,
                         t_s=self._newest_t, valid=valid, reason="; ".join(reasons))
