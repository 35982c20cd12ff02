"""MPC controller: the NLP plus the safety layer (fallback, clipping, diagnostics).

Fallback rule: when the state is not usable, the solve fails (solver status, non-finite numbers)
or it runs past ``deadline_s`` (0: no deadline), the controller applies the last good plan's next input (the
nominal branch of the last successful plan, ``step - plan_step`` samples into it), else the
configured safe input.  Whatever is applied is clipped to the input box and finite.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from sfc_contract.narx import DECISION_NAMES, NarxState

from .config import MpcConfig
from .problem import I_D90, Solution

SOURCE_MPC = "mpc"
SOURCE_FALLBACK = "fallback"


@dataclass
class Decision:
    """What the controller applies at one step and why (SI; flows in NARX order)."""
    step: int
    q_m3s: np.ndarray                       # (3,) q_pm, q_tm, q_air [m^3/s], in bounds, finite
    source: str                             # "mpc" or "fallback"
    fallback_reason: str = ""
    success: bool = False
    status: str = ""
    iterations: int = 0
    solve_time_s: float = 0.0
    cost: float = float("nan")
    stage_cost: float = float("nan")
    n_scenarios: int = 0
    horizon: int = 0
    predicted_d90_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    d90_max_m: float = float("nan")
    backoff_m: float = float("nan")
    nominal_backoff_m: float = float("nan")
    solver_used: str = ""                   # which solver answered ("sqp", "ipopt"); "" when none ran

    @property
    def fallback(self) -> bool:
        return self.source == SOURCE_FALLBACK

    def flows(self) -> dict:
        return {n: float(v) for n, v in zip(DECISION_NAMES, self.q_m3s)}


class MpcController:
    """Wraps an MPC (:class:`.sqp.SqpMpc` or :class:`.problem.MultiStageMpc`); ``step(state) -> Decision``.

    ``force_failure`` (test / fault-injection hook): when set to a non-empty string the next
    solves are treated as failed with that reason (the solver still runs, so timing stays real).
    """

    def __init__(self, mpc):
        self.mpc = mpc
        self.cfg: MpcConfig = mpc.cfg
        lo, hi = self.cfg.bounds()
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        self.safe = np.asarray(self.cfg.safe_input(), float)
        self._plan: Optional[np.ndarray] = None      # nominal-branch plan (N, 3) of last success
        self._plan_step: Optional[int] = None
        self.force_failure: str = ""
        self.n_fallbacks = 0

    # ------------------------------------------------------------------------------------------
    def clip(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        out = np.where(np.isfinite(q), q, self.safe)
        return np.minimum(np.maximum(out, self.lo), self.hi)

    def fallback_input(self, step: int) -> np.ndarray:
        if self._plan is not None and self._plan_step is not None:
            i = int(step) - int(self._plan_step)
            if 0 <= i < self._plan.shape[0] and np.all(np.isfinite(self._plan[i])):
                return self.clip(self._plan[i])
        return self.clip(self.safe)

    def _fallback(self, state: Optional[NarxState], step: int, reason: str,
                  sol: Optional[Solution] = None) -> Decision:
        self.n_fallbacks += 1
        q = self.fallback_input(step)
        d = Decision(step=step, q_m3s=q, source=SOURCE_FALLBACK, fallback_reason=reason,
                     success=False, n_scenarios=self.mpc.n_branches, horizon=self.mpc.horizon,
                     d90_max_m=self.cfg.d90_max_m)
        if sol is not None:
            d.status, d.iterations, d.solve_time_s = sol.status, sol.iterations, sol.solve_time_s
            d.solver_used = sol.solver_used
            d.cost = sol.cost if math.isfinite(sol.cost) else float("nan")
        if state is not None and state.problem() is None:
            d.stage_cost = self.mpc.economic_stage_cost(state, q)
            # what the surrogate predicts for the fallback input held over the horizon
            try:
                plan = np.broadcast_to(self.mpc.scale_u(q), (self.mpc.n_branches,
                                                            self.mpc.horizon, len(q)))
                y = self.mpc.rollout(np.clip(plan, 0, 1), self.mpc.param_vector(state))
                if np.all(np.isfinite(y)):
                    d.predicted_d90_m = y[:, :, I_D90]
                    d.backoff_m = float(self.cfg.d90_max_m - np.max(y[:, 0, I_D90]))
            except Exception:            # diagnostics only; the applied input is already safe
                pass
        return d

    # ------------------------------------------------------------------------------------------
    def step(self, state: Optional[NarxState], step: Optional[int] = None) -> Decision:
        step = int(state.step if (step is None and state is not None) else (step or 0))
        if state is None:
            return self._fallback(None, step, "no state received")
        why = state.problem()
        if why is not None:
            return self._fallback(state, step, why)
        try:
            sol = self.mpc.solve(state)
        except Exception as e:         # never let a solver exception reach the plant
            return self._fallback(state, step, f"solver exception: {type(e).__name__}: {e}")
        if self.force_failure:
            return self._fallback(state, step, f"forced failure: {self.force_failure}", sol)
        if not sol.success:
            return self._fallback(state, step, f"solver failed: {sol.status}", sol)
        if self.cfg.deadline_s > 0 and sol.solve_time_s > self.cfg.deadline_s:
            return self._fallback(state, step, f"deadline exceeded: {sol.solve_time_s:.3f} s > "
                                               f"{self.cfg.deadline_s:.3f} s", sol)
        if not (np.all(np.isfinite(sol.u_plan)) and np.all(np.isfinite(sol.y_pred))):
            return self._fallback(state, step, "non-finite solution", sol)
        q = self.clip(sol.u0)
        mid = self.mpc.n_branches // 2
        self._plan = sol.u_plan[mid].copy()
        self._plan_step = step
        return Decision(step=step, q_m3s=q, source=SOURCE_MPC, success=True, status=sol.status,
                        iterations=sol.iterations, solve_time_s=sol.solve_time_s, cost=sol.cost,
                        stage_cost=sol.stage_cost, n_scenarios=self.mpc.n_branches,
                        horizon=self.mpc.horizon, predicted_d90_m=sol.d90_pred.copy(),
                        d90_max_m=self.cfg.d90_max_m, backoff_m=sol.backoff_m(self.cfg.d90_max_m),
                        nominal_backoff_m=sol.nominal_backoff_m(self.cfg.d90_max_m), solver_used=sol.solver_used)
