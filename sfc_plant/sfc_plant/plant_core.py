"""Plant-side logic of the ROS node that needs no ROS: setpoint validation, feed schedule, initial
state, measurement noise and the step bookkeeping around :class:`sfc_plant.sim.Simulator`. The
node's parameters are :mod:`sfc_plant.config`, its event-driven state machine :mod:`sfc_plant.lockstep`.

Plain Python + numpy, NO ROS import (the node ``plant_node.py`` is a thin shell around this).
Units, the operating window, the nominal point and the output names come from :mod:`sfc_contract`.

Timing convention (docs/architecture.md): the plant publishes y_k measured at t_k (its sim time),
then applies u_k during [t_k, t_{k+1}) with t_{k+1} = t_k + sample_time_s.  Step 0 is the outlet
of the initial state (``Simulator.outlet()``), t_0 = its time.  The feed (w_cryst, c_in, inlet
temperatures) of an interval is the one in effect at its start t_k (schedule times are seconds after
t_0; a change at a time that is not a sample time takes effect at the next sample time).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from sfc_contract.narx import OUTPUT_NAMES, SAMPLE_TIME_S, WIRE_FLOW_NAMES
from sfc_contract.units import m3s_to_ml_min
from sfc_contract.window import FLOW_WINDOW_M3S, W_CRYST_WINDOW

#: sources a setpoint may name (FlowSetpoint.SOURCE_*)
SETPOINT_SOURCES = ("mpc", "fallback", "manual")
#: tolerance when matching stamps [s]
STAMP_TOL_S = 1e-3


@dataclass(frozen=True)
class Flows:
    """A flow setpoint (SI units) and where it came from."""

    q_pm_m3s: float
    q_air_m3s: float
    q_tm_m3s: float
    source: str = "manual"
    step: int = -1           # the plant step the setpoint answered (-1: initial flows)
    controller_id: str = ""  # who signed it ('' = unsigned, or the initial flows)
    sequence: int = 0        # the signer's sequence number

    def as_ml_min(self) -> str:
        return (f"Q_PM={m3s_to_ml_min(self.q_pm_m3s):.4g} Q_air={m3s_to_ml_min(self.q_air_m3s):.4g} "
                f"Q_TM={m3s_to_ml_min(self.q_tm_m3s):.4g} mL/min")


def check_flows(q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float,
                window=FLOW_WINDOW_M3S) -> Optional[str]:
    """None if all three flows are finite, non-negative and inside the operating window."""
    for name, v in zip(WIRE_FLOW_NAMES, (q_pm_m3s, q_air_m3s, q_tm_m3s)):
        try:
            v = float(v)
        except (TypeError, ValueError):
            return f"{name}={v!r} is not a number"
        if math.isnan(v):
            return f"{name} is NaN"
        if math.isinf(v):
            return f"{name} is infinite ({v})"
        if v < 0.0:
            return f"{name}={v:.6g} m^3/s is negative"
        lo, hi = window[name]
        if not (lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9)):
            return (f"{name}={v:.6g} m^3/s ({m3s_to_ml_min(v):.4g} mL/min) outside the operating window "
                    f"[{m3s_to_ml_min(lo):.4g}, {m3s_to_ml_min(hi):.4g}] mL/min")
    return None


def check_setpoint(q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float, source: str,
                   step: int, stamp_s: float, *, current_step: int, current_t_s: float,
                   lockstep: bool, last_accepted_step: int = -1, max_age_steps: int = 1,
                   sample_time_s: float = SAMPLE_TIME_S, stamp_tol_s: float = STAMP_TOL_S) -> Optional[str]:
    """Validate a FlowSetpoint against the plant's current step k (y_k published at t_k).

    Returns None if it may be applied, else the reason.  A stamp of exactly 0 means "not set"
    (then only the step is matched).  Lockstep: the setpoint must answer step k exactly.
    Realtime: it must not be from the future, not older than the last accepted one and at most
    ``max_age_steps`` behind k. (:func:`classify_setpoint` gives the refusal's category too.)
    """
    found = classify_setpoint(q_pm_m3s, q_air_m3s, q_tm_m3s, source, step, stamp_s,
                              current_step=current_step, current_t_s=current_t_s, lockstep=lockstep,
                              last_accepted_step=last_accepted_step, max_age_steps=max_age_steps,
                              sample_time_s=sample_time_s, stamp_tol_s=stamp_tol_s)
    return None if found is None else found[1]


#: refusal categories of :func:`classify_setpoint` (the plant counts refusals per category)
CONTENT_CATEGORIES = ("unknown_source", "invalid_flows", "bad_stamp", "future_step", "stale_step",
                      "future_stamp", "stale_stamp")


def classify_setpoint(q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float, source: str,
                      step: int, stamp_s: float, *, current_step: int, current_t_s: float,
                      lockstep: bool, last_accepted_step: int = -1, max_age_steps: int = 1,
                      sample_time_s: float = SAMPLE_TIME_S,
                      stamp_tol_s: float = STAMP_TOL_S) -> Optional[Tuple[str, str]]:
    """:func:`check_setpoint` with the refusal's category: None, or (category, reason) with the
    category one of :data:`CONTENT_CATEGORIES`."""
    if source not in SETPOINT_SOURCES:
        return "unknown_source", f"unknown source {source!r} (expected one of {', '.join(SETPOINT_SOURCES)})"
    reason = check_flows(q_pm_m3s, q_air_m3s, q_tm_m3s)
    if reason is not None:
        return "invalid_flows", reason
    step = int(step)
    has_stamp = stamp_s != 0.0
    if has_stamp:
        if not math.isfinite(stamp_s):
            return "bad_stamp", f"stamp {stamp_s!r} is not finite"
        if stamp_s > current_t_s + stamp_tol_s:
            return "future_stamp", (f"future stamp t={stamp_s:.6g} s: newest sample is step {current_step} at "
                                    f"t={current_t_s:.6g} s")
    if step > current_step:
        return "future_step", f"future step {step}: newest sample is step {current_step}"
    if lockstep:
        if step < current_step:
            return "stale_step", f"stale: answers step {step}, the plant waits for step {current_step}"
        if has_stamp and stamp_s < current_t_s - stamp_tol_s:
            return "stale_stamp", (f"stale stamp t={stamp_s:.6g} s: step {current_step} was sampled at "
                                   f"t={current_t_s:.6g} s")
        return None
    # realtime
    if step < last_accepted_step:
        return "stale_step", f"stale: answers step {step}, a setpoint for step {last_accepted_step} is applied"
    if step < current_step - max_age_steps:
        return "stale_step", (f"stale: answers step {step}, newest sample is step {current_step} (more than "
                              f"{max_age_steps} behind)")
    if has_stamp:
        expected = current_t_s - (current_step - step) * sample_time_s
        if abs(stamp_s - expected) > stamp_tol_s:
            return "bad_stamp", (f"stamp t={stamp_s:.6g} s does not match step {step} (sampled at "
                                 f"t={expected:.6g} s)")
    return None


class FeedSchedule:
    """Piecewise-constant w_cryst over time after t_0: initial value, then changes at given times."""

    def __init__(self, w_cryst0: float, times_s: Sequence[float] = (), w_cryst: Sequence[float] = ()):
        times_s = [float(t) for t in times_s]
        w_cryst = [float(w) for w in w_cryst]
        if len(times_s) != len(w_cryst):
            raise ValueError(f"feed schedule: {len(times_s)} times but {len(w_cryst)} w_cryst values "
                             "(feed_schedule_times_s and feed_schedule_w_cryst must pair up)")
        for i, (t, w) in enumerate(zip(times_s, w_cryst)):
            if not (math.isfinite(t) and t >= 0):
                raise ValueError(f"feed schedule entry {i}: time {t!r} s must be finite and >= 0")
            if i and t <= times_s[i - 1]:
                raise ValueError(f"feed schedule entry {i}: times must increase ({times_s[i-1]} "
                                 f"then {t})")
        for i, w in enumerate([w_cryst0] + w_cryst):
            if not (math.isfinite(w) and 0.0 < w < 1.0):
                raise ValueError(f"feed schedule: w_cryst {w!r} (entry {i - 1}, -1 = initial) must "
                                 "be in (0, 1)")
        self.w_cryst0 = float(w_cryst0)
        self.times_s = times_s
        self.w_cryst = w_cryst

    def w_at(self, t_rel_s: float) -> float:
        """w_cryst in effect at t_rel_s seconds after t_0."""
        w = self.w_cryst0
        for t, wv in zip(self.times_s, self.w_cryst):
            if t <= t_rel_s + STAMP_TOL_S:
                w = wv
            else:
                break
        return w

    def outside_window(self) -> list:
        lo, hi = W_CRYST_WINDOW
        return [w for w in [self.w_cryst0] + self.w_cryst if not lo <= w <= hi]


@dataclass(frozen=True)
class Feed:
    w_cryst: float
    c_in_kgkg: float
    t_pm_in_k: float
    t_tm_in_k: float


def steady_state_simulator(params, seed: int, inputs, max_time_s: float = 20000.0):
    """A Simulator(params, seed) run at constant ``inputs`` to a steady state
    (:meth:`Simulator.run_to_steady_state`).  Deterministic for a given seed.
    Returns (sim, converged)."""
    from sfc_plant.sim import Simulator

    sim = Simulator(params, seed=seed)
    _, converged = sim.run_to_steady_state(inputs, max_time_s=max_time_s)
    return sim, converged


def load_simulator(path: str):
    """A Simulator restored from a saved state file (Simulator.load_state)."""
    from sfc_plant.sim import Simulator

    if not os.path.isfile(path):
        raise FileNotFoundError(f"initial_state: saved state file {path!r} does not exist")
    return Simulator.load_state(path)


class PlantRunner:
    """The simulator with its step counter, feed schedule, held inputs and measurement noise.

    ``runner.step`` is k, ``runner.t_s`` is t_k, ``runner.outlet`` the simulator's Outlet at t_k,
    ``runner.y`` the (possibly noisy) published outputs at t_k in sfc_contract's OUTPUT_NAMES order.
    """

    def __init__(self, sim, initial_flows: Flows, feed: Feed, schedule: FeedSchedule,
                 sample_time_s: float = SAMPLE_TIME_S, noise_std: Sequence[float] = (0.0,) * len(OUTPUT_NAMES),
                 seed: int = 0):
        if not (math.isfinite(sample_time_s) and sample_time_s > 0):
            raise ValueError(f"sample_time_s must be > 0, got {sample_time_s}")
        reason = check_flows(initial_flows.q_pm_m3s, initial_flows.q_air_m3s,
                             initial_flows.q_tm_m3s)
        if reason is not None:
            raise ValueError(f"initial flows: {reason}")
        noise_std = np.asarray(noise_std, dtype=float).reshape(-1)
        if noise_std.shape != (len(OUTPUT_NAMES),) or not np.all(np.isfinite(noise_std)) \
                or np.any(noise_std < 0):
            raise ValueError(f"measurement noise std must be {len(OUTPUT_NAMES)} finite values >= 0 "
                             f"({', '.join(OUTPUT_NAMES)}), got {noise_std.tolist()}")
        dt = float(sim.params.dt_s)
        n = sample_time_s / dt
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ValueError(f"sample_time_s={sample_time_s:g} must be a positive multiple of the "
                             f"simulator's time step dt_s={dt:g} s")
        self.sim = sim
        self.sample_time_s = float(sample_time_s)
        self.feed0 = feed
        self.schedule = schedule
        self.noise_std = noise_std
        # the noise has its own stream so that it does not change the plant's trajectory
        self._noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5FC0]))
        self.applied = initial_flows
        self.step_wall_s = []
        self.t0 = float(sim.time_s)
        self.step = 0
        self._measure(sim.outlet())

    # ----------------------------------------------------------------- feed
    def feed_at_step(self, k: Optional[int] = None) -> Feed:
        k = self.step if k is None else k
        t_rel = k * self.sample_time_s
        f = self.feed0
        return Feed(self.schedule.w_at(t_rel), f.c_in_kgkg, f.t_pm_in_k, f.t_tm_in_k)

    def plant_inputs(self, flows: Flows, feed: Feed):
        from sfc_plant.sim import PlantInputs

        return PlantInputs(q_pm_m3s=flows.q_pm_m3s, q_air_m3s=flows.q_air_m3s,
                           q_tm_m3s=flows.q_tm_m3s, w_cryst=feed.w_cryst,
                           c_in_kgkg=feed.c_in_kgkg, t_pm_in_k=feed.t_pm_in_k,
                           t_tm_in_k=feed.t_tm_in_k)

    # ----------------------------------------------------------------- step
    @property
    def t_s(self) -> float:
        return float(self.sim.time_s)

    def _measure(self, out):
        self.outlet = out
        y = np.array([float(getattr(out, n)) for n in OUTPUT_NAMES], dtype=float)
        if np.any(self.noise_std > 0):
            y = y + self.noise_std * self._noise_rng.standard_normal(len(OUTPUT_NAMES))
        self.y = y

    def advance(self, flows: Flows):
        """Apply ``flows`` during [t_k, t_{k+1}) with the feed of t_k; k += 1. Returns the Outlet."""
        u = self.plant_inputs(flows, self.feed_at_step(self.step))
        w0 = time.perf_counter()
        out = self.sim.advance(u, duration_s=self.sample_time_s)
        self.step_wall_s.append(time.perf_counter() - w0)
        if len(self.step_wall_s) > 1000:
            del self.step_wall_s[:500]
        self.applied = flows
        self.step += 1
        self._measure(out)
        return out

