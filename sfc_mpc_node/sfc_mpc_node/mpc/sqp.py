"""The multi-stage NARX MPC solved by a condensed SQP written for its structure (``solver="sqp"``).

The NLP is the one of :mod:`.transcription` (same cost, same tree, same soft d90 bound, same
optimum), with the outputs eliminated: the unknowns are the flows only, v = [z_0 (shared), z_{b,1..N-1}
per branch] (3 + 3 nb (N-1), 174 for CQR / BLL at N = 20), scaled to [0, 1] of the operating window,
and the outputs are the rollout of the surrogate.  The soft bound enters as its exact L1 penalty::

    min_v  F(v) + pen * sum_{b,j} max(0, c_{b,j}(v)),   c = (d90_{b,j}(v) - d90_max) / 1e-5 m,
    0 <= v <= 1

(pen = slack_penalty * 1e-5 m: the NLP's slack e >= max(0, c) at its optimum).  One SQP iteration:

1. the rollout with forward sensitivities dy/dv (:func:`.sqp_kernels.forward`): the gradient of F
   and the Jacobian of c;
2. the exact reduced Hessian of the Lagrangian F + lam' c from one adjoint pass
   (:func:`.sqp_kernels.hessian`), plus the constant Hessian of the move penalties;
3. convexification when H is not positive definite (:meth:`SqpMpc._factor`): first a large
   diagonal on the flows at a bound only (their step is zero anyway once the active set is right:
   the free block keeps its exact curvature), else a shift delta I growing tenfold from
   1e-8 max|diag H|; at a KKT point the step is zero whatever the modification, so the optimum is
   unchanged -- only the path to it;
4. the QP with the linearised L1 terms and the flow box by the dual active-set method of :mod:`.qp`
   (multipliers of the soft rows boxed in [0, pen]), warm-started with the last multipliers and
   working set;
5. a backtracking line search on the exact L1 merit function F + pen sum max(0, c) (the flows stay
   in the box: a convex combination of box points).

It stops when the step is below ``sqp_tol`` in every scaled flow.  When it does not converge in
``sqp_max_iter`` iterations or ``deadline_s``, or meets a non-finite number, the same step is solved
by Ipopt (:class:`.problem.MultiStageMpc`, built on first use) from the same primal warm start;
the Solution says which solver answered (``solver_used``).  The warm start along the closed loop
is today's: the previous plan shifted by one step (and the multipliers with it).
"""
from __future__ import annotations

import contextlib
import time
from typing import Dict, Mapping, Optional, Sequence

import numpy as np
from scipy.linalg import LinAlgError, cholesky

from sfc_contract.narx import LAG, N_U, N_Y, OUTPUT_NAMES, NarxState

from . import sqp_kernels as K
from .config import MpcConfig
from .qp import box_qp, solve_soft_box_qp
from .sqp_model import Unsupported, tree_arrays
from .transcription import EPS_SCALE_M, I_D50, I_D90, N_FLOW, WEIGHT_NAMES, Parameters

__all__ = ["SqpMpc", "Unsupported", "SOLVER_SQP", "SOLVER_IPOPT"]

SOLVER_SQP = "sqp"
SOLVER_IPOPT = "ipopt"
STATUS_CONVERGED = "Solve_Succeeded"          # the same word as Ipopt's, so the KPIs read both alike

_P_Y = slice(0, LAG * N_Y)
_P_U = slice(LAG * N_Y, LAG * N_Y + (LAG - 1) * N_U)
_P_W = LAG * N_Y + (LAG - 1) * N_U
_P_WEIGHTS = Parameters.D90 + 2


def _one_blas_thread():
    """A context that runs BLAS on one thread (threadpoolctl): on the machine's 2 cores, shared
    with the plant and the estimator, OpenBLAS's threads made a solve 10-20x slower (measured)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - threadpoolctl is in requirements.txt
        return contextlib.nullcontext
    controller = ThreadpoolController()
    return lambda: controller.limit(limits=1, user_api="blas")


class SqpMpc:
    """Build once, solve many times: the interface of :class:`.problem.MultiStageMpc`.

    >>> mpc = SqpMpc.from_artifact(art, MpcConfig())   # solver "sqp"
    >>> sol = mpc.solve(state)                          # sol.solver_used: "sqp" or "ipopt"
    """

    def __init__(self, artifact, config: Optional[MpcConfig] = None,
                 output_scale: Optional[Mapping[str, Sequence[float]]] = None):
        t0 = time.perf_counter()
        self.cfg = cfg = config if config is not None else MpcConfig()
        self.artifact = artifact
        self._output_scale = output_scale
        self.kind = artifact.kind
        default_m = float(artifact.m) if getattr(artifact, "m", None) is not None else 2.0
        self.m_value = float(cfg.m_bll if cfg.m_bll is not None else default_m)
        lo, hi = cfg.bounds()
        self.u_lo = np.array(lo, dtype=float)
        self.u_rng = np.array(hi, dtype=float) - self.u_lo
        self.T = T = tree_arrays(artifact, cfg, self.m_value)
        self.n_branches = nb = T.n_branches
        self.horizon = N = cfg.horizon
        self.nv = 3 * N
        self.n = N_FLOW + nb * N_FLOW * (N - 1)
        gidx = np.empty((nb, self.nv), dtype=np.int64)
        for b in range(nb):
            gidx[b, :N_FLOW] = np.arange(N_FLOW)
            gidx[b, N_FLOW:] = N_FLOW + b * N_FLOW * (N - 1) + np.arange(N_FLOW * (N - 1))
        self.gidx = gidx
        # scatter maps: the constraint Jacobian's (b, j, global unknown) and the Hessian's flat index
        self._jc_b = np.arange(nb)[:, None, None]
        self._jc_j = np.arange(N)[None, :, None]
        self._jc_v = gidx[:, None, :]
        self._h_flat = (gidx[:, :, None] * self.n + gidx[:, None, :]).ravel()
        # the regressor's output and flow columns of every spec's first layer, contiguous
        self.Ay = np.ascontiguousarray(np.stack([T.A[:, :, 6 * i:6 * i + 6] for i in range(LAG)], axis=1))
        self.Au = np.ascontiguousarray(np.stack([T.A[:, :, 24 + 4 * i:24 + 4 * i + 3] * self.u_rng
                                                 for i in range(LAG)], axis=1))
        nh = T.nh
        self._Y = np.zeros((nb, N + 1, N_Y))
        self._S = np.zeros((nb, N + 1, N_Y, self.nv))
        # dh/dv: packed blocks (b, j) of the spec's units x 3 (j+1) unknowns for the compiled kernels,
        # padded (nb, N, nh, 3N) for the numpy ones
        nw = T.width[T.spec_of]
        self._doff = np.zeros((nb, N), dtype=np.int64)
        self._doff[:, 1:] = np.cumsum(nw * 3 * (np.arange(N) + 1), axis=1)[:, :-1]
        total = int(np.max(self._doff[:, -1] + nw[:, -1] * 3 * N))
        self._Dh = np.zeros((nb, total)) if K.COMPILED else np.zeros((nb, N, nh, self.nv))
        self._Jy = np.zeros((nb, N, N_Y, nh))
        self._S1 = np.zeros((nb, N, nh))
        self._S2 = np.zeros((nb, N, nh))
        self._PHI = np.zeros((nb, N, nh + 1))
        self._SQ = np.zeros((nb, N, N_Y))
        self._Hloc = np.zeros((nb, self.nv, self.nv))
        self._prev = None
        self._fallback_mpc = None
        self.n_fallbacks = 0
        self._one_thread = _one_blas_thread()
        self._warmup()
        self.build_time_s = time.perf_counter() - t0

    @classmethod
    def from_artifact(cls, art, config: Optional[MpcConfig] = None) -> "SqpMpc":
        ysc = {n: (float(art.y_mean[i]), float(max(3 * art.y_std[i], 1e-12)))
               for i, n in enumerate(OUTPUT_NAMES)}
        return cls(art, config, output_scale=ysc)

    # ---- the Ipopt reference / fallback (built on first use) ---------------------------------
    @property
    def fallback_mpc(self):
        """The same NLP for Ipopt (:class:`.problem.MultiStageMpc`), built on first use."""
        if self._fallback_mpc is None:
            from .problem import MultiStageMpc
            # no dual warm start: the SQP's multipliers are not the NLP's
            self._fallback_mpc = MultiStageMpc(self.artifact, self.cfg.replace(solver=SOLVER_IPOPT,
                                                                               warm_start_duals=False),
                                               output_scale=self._output_scale)
        return self._fallback_mpc

    # ---- the interface of MultiStageMpc --------------------------------------------------------
    @property
    def n_variables(self) -> int:
        return self.n

    @property
    def n_constraints(self) -> int:
        return self.n_branches * self.horizon

    def reset(self):
        self._prev = None

    def param_vector(self, state: NarxState, u_prev=None, d90_max_m=None, weights=None) -> np.ndarray:
        cfg = self.cfg
        up = np.asarray(state.u_history[0, :N_FLOW] if u_prev is None else u_prev, dtype=float)
        weights = weights or {}
        unknown = set(weights) - set(WEIGHT_NAMES)
        if unknown:
            raise ValueError(f"SqpMpc: unknown weights {sorted(unknown)}; known: {WEIGHT_NAMES}")
        wt = [float(weights.get(n, getattr(cfg, n))) for n in WEIGHT_NAMES]
        return Parameters.pack(state.y_history[:LAG], state.u_history[:LAG - 1], state.w_cryst, up,
                               cfg.d90_max_m if d90_max_m is None else d90_max_m, self.m_value, wt)

    def scale_u(self, q) -> np.ndarray:
        return (np.asarray(q, dtype=float) - self.u_lo) / self.u_rng

    def unscale_u(self, z) -> np.ndarray:
        return self.u_lo + self.u_rng * np.asarray(z, dtype=float)

    def rollout(self, plan_scaled: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Per-branch predicted outputs (nb, N, 6) for a scaled plan (nb, N, 3)."""
        z = np.ascontiguousarray(plan_scaled, dtype=float)
        if not self._forward(z, p, sens=False):
            return np.full((self.n_branches, self.horizon, N_Y), np.nan)
        return self._Y[:, 1:].copy()

    def evaluate_plan(self, state: NarxState, plan_si: np.ndarray, u_prev=None) -> float:
        """The NLP's objective for an input plan (nb, N, 3) in SI (outputs and smallest slacks)."""
        p = self.param_vector(state, u_prev)
        z = np.ascontiguousarray(self.scale_u(plan_si))
        if not self._forward(z, p, sens=False):
            return float("nan")
        return self._merit(z, p)[0]

    def economic_stage_cost(self, state: NarxState, q) -> float:
        c = self.cfg
        q = np.asarray(q, dtype=float)
        d50 = state.y_history[0, I_D50]
        d50_term = (c.gamma_track_d50 * (d50 - c.d50_target_m) ** 2 if c.objective == "tracking"
                    else -c.gamma_d50 * d50)
        return float(d50_term - c.gamma_mpm * c.rho_pm_kgm3 * q[0] + c.gamma_mtm * c.rho_tm_kgm3 * q[1])

    # ---- pieces --------------------------------------------------------------------------------
    def _forward(self, z: np.ndarray, p: np.ndarray, sens: bool) -> bool:
        T = self.T
        yh = np.ascontiguousarray(p[_P_Y].reshape(LAG, N_Y))
        uh = np.ascontiguousarray(p[_P_U].reshape(LAG - 1, N_U))
        return bool(K.forward(z, yh, uh, float(p[_P_W]), self.u_lo, self.u_rng, T.A, T.c, T.act, T.W, T.bo,
                              T.sq_n, T.sq_out, T.sq_kappa, T.sq_e2, T.sq_C, T.spec_of, T.width, self._doff, self.Ay,
                              self.Au, sens,
                              self._Y, self._S, self._Dh, self._Jy, self._S1, self._S2, self._PHI, self._SQ))

    def _weights(self, p):
        return dict(zip(WEIGHT_NAMES, p[_P_WEIGHTS:_P_WEIGHTS + len(WEIGHT_NAMES)]))

    def _flows(self, z, p):
        """Physical flows (nb, N, 3) and the moves (nb, N, 3) from u_prev."""
        q = self.u_lo + self.u_rng * z
        before = np.concatenate([np.broadcast_to(p[Parameters.U_PREV], (self.n_branches, 1, N_FLOW)),
                                 q[:, :-1]], axis=1)
        return q, q - before

    def _move_weights(self, wt):
        c = self.cfg
        return np.array([wt["r_mpm"] * c.rho_pm_kgm3 ** 2, wt["r_mtm"] * c.rho_tm_kgm3 ** 2, wt["r_qair"]])

    def _merit(self, z, p):
        """(objective of the NLP at its smallest slacks, the scaled constraint values c (nb, N))
        for the plan z whose rollout is in self._Y."""
        cfg, wt = self.cfg, self._weights(p)
        Y = self._Y
        wb = 1.0 / self.n_branches
        d50 = Y[:, :, I_D50]
        if cfg.objective == "tracking":
            d50_terms = wt["gamma_track_d50"] * (d50 - wt["d50_target_m"]) ** 2
        else:
            d50_terms = -wt["gamma_d50"] * d50
        q, dq = self._flows(z, p)
        flow = -wt["gamma_mpm"] * cfg.rho_pm_kgm3 * q[:, :, 0] + wt["gamma_mtm"] * cfg.rho_tm_kgm3 * q[:, :, 1]
        move = (dq ** 2) @ self._move_weights(wt)
        F = wb * float(np.sum(d50_terms) + np.sum(flow) + np.sum(move))
        c = (Y[:, 1:, I_D90] - p[Parameters.D90]) / EPS_SCALE_M
        pen = wt["slack_penalty"] * EPS_SCALE_M
        return F + pen * float(np.sum(np.maximum(c, 0.0))), c

    def _linearise(self, z, p, lam):
        """Gradient of F, Jacobian of c, reduced Hessian of F + lam' c (all global)."""
        cfg, wt = self.cfg, self._weights(p)
        nb, N, nv, gidx = self.n_branches, self.horizon, self.nv, self.gidx
        wb = 1.0 / nb
        Y, S = self._Y, self._S
        tracking = cfg.objective == "tracking"
        # explicit dF/dy_j (j = 1..N) and its curvature
        gy = np.zeros((nb, N + 1, N_Y))
        if tracking:
            gy[:, 1:, I_D50] = 2.0 * wb * wt["gamma_track_d50"] * (Y[:, 1:, I_D50] - wt["d50_target_m"])
            hd50 = np.full(nb, 2.0 * wb * wt["gamma_track_d50"])
        else:
            gy[:, 1:, I_D50] = -wb * wt["gamma_d50"]
            hd50 = np.zeros(nb)
        gloc = np.einsum("bjo,bjov->bv", gy[:, 1:], S[:, 1:])
        # the flows' own terms: linear economic terms and the moves
        q, dq = self._flows(z, p)
        R = self._move_weights(wt)
        gq = 2.0 * wb * dq * R
        gq[:, :-1] -= gq[:, 1:].copy()
        gq[:, :, 0] += -wb * wt["gamma_mpm"] * cfg.rho_pm_kgm3
        gq[:, :, 1] += wb * wt["gamma_mtm"] * cfg.rho_tm_kgm3
        gloc += (gq * self.u_rng).reshape(nb, nv)
        g = np.bincount(gidx.ravel(), weights=gloc.ravel(), minlength=self.n)
        Jc = np.zeros((nb, N, self.n))
        Jc[self._jc_b, self._jc_j, self._jc_v] = S[:, 1:, I_D90, :] / EPS_SCALE_M
        # Hessian of the Lagrangian
        direct = gy.copy()
        direct[:, 1:, I_D90] += lam / EPS_SCALE_M
        T = self.T
        K.hessian(direct, hd50, I_D50, T.W, T.sq_n, T.sq_out, T.sq_kappa, T.sq_C, T.spec_of, T.width, self._doff,
                  self.Ay, S, self._Dh, self._Jy, self._S2, self._PHI, self._SQ, self._S1, self._Hloc)
        Hloc = self._Hloc + self._move_hessian(R * wb)
        H = np.bincount(self._h_flat, weights=Hloc.ravel(), minlength=self.n * self.n).reshape(self.n, self.n)
        return g, Jc.reshape(nb * N, self.n), H

    def _move_hessian(self, Rw):
        """Hessian (3N, 3N) of one branch's move penalties sum_j Rw . (q_j - q_{j-1})^2 in z."""
        N = self.horizon
        key = (N, tuple(Rw))
        if getattr(self, "_hm_key", None) != key:
            diag = np.full(N, 2.0)
            diag[-1] = 1.0
            D = np.diag(diag) - np.eye(N, k=1) - np.eye(N, k=-1)
            Hm = np.zeros((3 * N, 3 * N))
            for f in range(N_FLOW):
                Hm[f::3, f::3] = 2.0 * Rw[f] * self.u_rng[f] ** 2 * D
            self._hm_key, self._hm = key, Hm
        return self._hm

    @staticmethod
    def _factor(H, at_bound):
        """Lower Cholesky factor of H, or of its convexification; (L, how): 0 none, 1 bounds, 2 shift.

        1. the flows at a bound (``at_bound``) get tau = max|diag H| added on their diagonal: the
           step of a flow that stays at its bound is zero whatever its row of H, so this changes
           nothing once the active set is right, and the free block keeps its exact curvature
           (the tracking objective far from its target: H has eigenvalues down to -47 while its
           block of the free flows is positive definite, measured);
        2. if that is not enough, delta I with delta = 1e-8 max|diag H| growing tenfold.
        At a KKT point the step is zero whatever the modification, so the optimum is unchanged."""
        try:
            return cholesky(H, lower=True, check_finite=False), 0
        except LinAlgError:
            pass
        scale = max(1.0, float(np.max(np.abs(np.diag(H)))))
        Hm = H
        if np.any(at_bound):
            Hm = H.copy()
            Hm.flat[np.flatnonzero(at_bound) * (H.shape[0] + 1)] += scale
            try:
                return cholesky(Hm, lower=True, check_finite=False), 1
            except LinAlgError:
                pass
        delta = 1e-8 * scale
        eye = np.eye(H.shape[0])
        for _ in range(30):
            try:
                return cholesky(Hm + delta * eye, lower=True, check_finite=False), 2
            except LinAlgError:
                delta *= 10.0
        raise LinAlgError("SqpMpc: no positive definite modification of the reduced Hessian")

    def _to_local(self, v):
        return np.ascontiguousarray(v[self.gidx].reshape(self.n_branches, self.horizon, N_FLOW))

    def _from_plan(self, plan):
        v = np.empty(self.n)
        for b in range(self.n_branches):
            v[self.gidx[b]] = plan[b].reshape(-1)
        return v

    def _warmup(self):
        """One rollout and Hessian on a made-up point: compiles (or loads) the kernels at build."""
        nb, N = self.n_branches, self.horizon
        state = NarxState(y_history=np.tile(self.artifact.y_mean, (LAG, 1)),
                          u_history=np.tile(np.concatenate([self.u_lo + 0.5 * self.u_rng, [0.01]]), (LAG, 1)),
                          w_cryst=0.01)
        p = self.param_vector(state)
        z = np.full((nb, N, N_FLOW), 0.5)
        if self._forward(z, p, sens=True):
            self._linearise(z, p, np.zeros((nb, N)))
        box_qp(np.eye(1), np.zeros(1), np.ones(1), np.zeros(1))


    # ---- the solve -----------------------------------------------------------------------------
    def _initial_plan(self, p, prev, plan_guess):
        nb, N = self.n_branches, self.horizon
        if plan_guess is not None:
            return np.clip(self.scale_u(plan_guess), 0.0, 1.0)
        if prev is not None:
            old = self.scale_u(prev.u_plan)
            plan = np.concatenate([old[:, 1:], old[:, -1:]], axis=1)
            plan[:, 0] = old[nb // 2, min(1, N - 1)]
            return np.clip(plan, 0.0, 1.0)
        z = np.clip(self.scale_u(p[Parameters.U_PREV]), 0.0, 1.0)
        return np.broadcast_to(z, (nb, N, N_FLOW)).copy()

    def solve(self, state: NarxState, u_prev=None, warm: Optional[bool] = None,
              plan_guess: Optional[np.ndarray] = None, d90_max_m: Optional[float] = None,
              weights: Optional[Dict[str, float]] = None):
        from .problem import Solution
        cfg = self.cfg
        warm = cfg.warm_start if warm is None else warm
        t0 = time.perf_counter()
        p = self.param_vector(state, u_prev, d90_max_m, weights)
        prev = self._prev if warm else None
        plan0 = self._initial_plan(p, prev, plan_guess)
        with self._one_thread():
            out = self._sqp(p, plan0, prev, t0)
        if out is None:
            return self._ipopt_fallback(state, u_prev, plan0, d90_max_m, weights, t0)
        z, lam, bounds, iters, stats = out
        self._forward(z, p, sens=False)
        cost, c = self._merit(z, p)
        ypred = self._Y[:, 1:].copy()
        eps = np.maximum(c, 0.0) * EPS_SCALE_M
        q0 = self.unscale_u(z[0, 0])
        econ = self.economic_stage_cost(state, q0)
        wall = time.perf_counter() - t0
        sol = Solution(success=True, status=STATUS_CONVERGED, iterations=iters, solve_time_s=wall, cost=cost,
                       u0=q0, u_plan=self.unscale_u(z), y_pred=ypred, eps_m=eps, stage_cost=econ,
                       x_opt=self._from_plan(z), stats=stats, solver_used=SOLVER_SQP, sqp_lam=lam,
                       sqp_bounds=bounds)
        self._prev = sol
        return sol

    def _ipopt_fallback(self, state, u_prev, plan0, d90_max_m, weights, t0):
        self.n_fallbacks += 1
        ref = self.fallback_mpc
        sol = ref.solve(state, u_prev=u_prev, warm=False, plan_guess=self.unscale_u(plan0), d90_max_m=d90_max_m,
                        weights=weights)
        sol.solver_used = SOLVER_IPOPT
        sol.solve_time_s = time.perf_counter() - t0
        if sol.success:
            self._prev = sol
        return sol

    def _sqp(self, p, plan0, prev, t0):
        """The SQP iterations from plan0; (z, lam, bounds, iterations, stats) or None when it does
        not converge (iterations, deadline, non-finite numbers, a failed QP)."""
        cfg = self.cfg
        nb, N = self.n_branches, self.horizon
        wt = self._weights(p)
        pen = wt["slack_penalty"] * EPS_SCALE_M
        penv = np.full(nb * N, pen)
        v = np.clip(self._from_plan(plan0), 0.0, 1.0)
        lam = np.zeros((nb, N))
        bounds = None
        if prev is not None and prev.sqp_lam is not None:
            lam = np.concatenate([prev.sqp_lam[:, 1:], prev.sqp_lam[:, -1:]], axis=1)
            lam = np.minimum(np.maximum(lam, 0.0), pen)
        stats = {"qp_iterations": 0, "convexified_bounds": 0, "convexified_shift": 0, "line_search_cuts": 0,
                 "t_linearisation": 0.0, "t_hessian": 0.0, "t_qp": 0.0, "t_line_search": 0.0}
        clock = time.perf_counter
        deadline = cfg.deadline_s if cfg.deadline_s > 0 else np.inf
        for it in range(1, int(cfg.sqp_max_iter) + 1):
            t_a = clock()
            z = self._to_local(v)
            if not self._forward(z, p, sens=True):
                return None
            merit0, c = self._merit(z, p)
            t_b = clock()
            g, Jc, H = self._linearise(z, p, lam)
            if not (np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
                return None
            t_c = clock()
            try:
                L, how = self._factor(H, (v <= 0.0) | (v >= 1.0))
            except LinAlgError:
                return None
            if how == 1:
                stats["convexified_bounds"] += 1
            elif how == 2:
                stats["convexified_shift"] += 1
            if bounds is None:
                bounds = np.where(v <= 0.0, -1, np.where(v >= 1.0, 1, 0))
            cr = c.ravel()
            qp = solve_soft_box_qp(L, g, Jc, -cr, penv, -v, 1.0 - v, lam.ravel(), bounds)
            t_d = clock()
            stats["t_linearisation"] += t_b - t_a
            stats["t_hessian"] += t_c - t_b
            stats["t_qp"] += t_d - t_c
            stats["qp_iterations"] += qp.iterations
            d = qp.d
            if not (qp.ok and np.all(np.isfinite(d))):
                return None
            lam = qp.lam_soft.reshape(nb, N)
            bounds = np.sign(qp.lam_bound).astype(np.int64)
            step = float(np.max(np.abs(d)))
            if step <= cfg.sqp_tol:
                # converged: near the solution the steps contract quadratically (measured: the next
                # is 0.1-5 x the square of this one, so <= 5e-8 after a step of 1e-4), so this last
                # one is taken whole
                return self._to_local(np.clip(v + d, 0.0, 1.0)), lam, bounds, it, stats
            # Armijo on the L1 merit with the QP model's predicted decrease
            pred = -(g @ d + pen * float(np.sum(np.maximum(cr + Jc @ d, 0.0)))
                     - pen * float(np.sum(np.maximum(cr, 0.0))))
            alpha = 1.0
            while True:
                vt = np.clip(v + alpha * d, 0.0, 1.0)
                zt = self._to_local(vt)
                if self._forward(zt, p, sens=False):
                    mt, _ = self._merit(zt, p)
                    if mt <= merit0 - 1e-4 * alpha * max(pred, 0.0) or alpha * step <= cfg.sqp_tol:
                        break
                alpha *= 0.5
                stats["line_search_cuts"] += 1
                if alpha < 1e-10:
                    return None
            v = vt
            stats["t_line_search"] += clock() - t_d
            if time.perf_counter() - t0 > deadline:
                return None
        return None


def warm_cache() -> float:
    """Compile (or load) every kernel of the condensed SQP into numba's cache: a controller of the
    shipped NN model solves one state.  scripts/setup.sh runs it, so that no controller compiles
    (~20 s here) when it starts.  Returns the seconds it took."""
    from sfc_contract import paths

    from ..surrogate import load_artifact
    t0 = time.perf_counter()
    art = load_artifact(paths.model_path("nn"))
    mpc = SqpMpc.from_artifact(art, MpcConfig(horizon=3))
    u = np.concatenate([mpc.u_lo + 0.5 * mpc.u_rng, [0.01]])
    mpc.solve(NarxState(y_history=np.tile(art.y_mean, (LAG, 1)), u_history=np.tile(u, (LAG, 1)), w_cryst=0.01))
    return time.perf_counter() - t0
