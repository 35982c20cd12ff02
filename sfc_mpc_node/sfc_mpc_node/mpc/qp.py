"""The QP of one SQP step of the condensed multi-stage MPC: a dense dual active-set method.

The subproblem (all in the condensed variables d, n of them; H positive definite)::

    min_d  1/2 d' H d + g' d + sum_i pen_i max(0, a_i' d - b_i)      (soft rows: the d90 bounds)
    s.t.   lo <= d <= hi                                                (the flow box)

is solved through its dual.  With H = L L' and the constraint rows G d <= b stacked (the soft rows,
then the flow bounds that are in the working set, +e_k for an upper bound, -e_k for a lower one),
the dual is a box-constrained QP in the multipliers::

    min_lam  1/2 lam' M lam + r' lam,   0 <= lam_i <= ub_i,
    M = P' P,  P = L^-1 G',  r = P' L^-1 g + b,   d = -L^-T (L^-1 g + P lam)

where ub_i is the penalty pen_i for a soft row (the elastic L1 slack: a multiplier at pen_i is a
violated row, no slack variable needed) and +inf for a bound.  Its gradient M lam + r is the
slack b - G d of every row, so the box QP's optimality conditions are the QP's KKT conditions on
the rows in the working set.  A flow bound joins the working set only when the primal d violates
it; the dual is re-solved from the multipliers it had (feasible: a new row starts at 0), until no
bound is violated.

The box QP is solved by a primal active-set method on lam (each iteration: the minimiser on the
face of the free multipliers, a ratio test to stay in the box, then the release of the fixed
multipliers whose gradient has the wrong sign), warm-started from the previous SQP iteration's
multipliers; compiled with numba where it is installed (``box_qp``), numpy otherwise
(``box_qp_np``, the same iterations).  L^-1 of a bound's unit vector is computed when the bound
first joins.  tests/test_mpc_sqp.py checks the QP against Ipopt on random QPs of this structure.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from . import sqp_kernels

__all__ = ["QpResult", "box_qp", "box_qp_np", "solve_soft_box_qp"]


@dataclass
class QpResult:
    d: np.ndarray                 # (n,) the step
    lam_soft: np.ndarray          # (m,) multipliers of the soft rows, in [0, pen]
    lam_bound: np.ndarray         # (n,) multipliers of the bounds: > 0 upper active, < 0 lower active
    iterations: int               # box-QP iterations, summed over the outer passes
    outer: int                    # passes (bounds added between them)
    ok: bool


def box_qp_np(M: np.ndarray, r: np.ndarray, ub: np.ndarray, lam0: np.ndarray, max_iter: int = 500,
              tol: float = 1e-12):
    """min 1/2 lam' M lam + r' lam over 0 <= lam <= ub (M symmetric positive semidefinite; ub may
    hold +inf).  Returns (lam, iterations, converged)."""
    m = r.shape[0]
    lam = np.minimum(np.maximum(lam0, 0.0), ub)
    if m == 0:
        return lam, 0, True
    scale = max(1.0, float(np.max(np.abs(np.diag(M)))))
    reg = 1e-13 * scale
    gtol = tol * max(1.0, float(np.max(np.abs(r))))
    at_lo = lam <= 0.0
    at_up = (~at_lo) & (lam >= ub)
    it = 0
    while it < max_iter:
        it += 1
        free = ~(at_lo | at_up)
        F = np.flatnonzero(free)
        if F.size:
            B = np.flatnonzero(~free)
            rhs = -r[F]
            if B.size:
                rhs -= M[np.ix_(F, B)] @ lam[B]
            MFF = M[np.ix_(F, F)].copy()
            MFF.flat[::F.size + 1] += reg
            try:
                target = cho_solve(cho_factor(MFF, lower=True, check_finite=False), rhs, check_finite=False)
            except np.linalg.LinAlgError:
                target = np.linalg.lstsq(MFF, rhs, rcond=None)[0]
            cur = lam[F]
            step = target - cur
            # ratio test: the largest t in [0, 1] that keeps lam_F in the box
            t, block, block_up = 1.0, -1, False
            neg = step < 0
            if np.any(neg):
                tl = -cur[neg] / step[neg]
                k = int(np.argmin(tl))
                if tl[k] < t:
                    t, block, block_up = float(tl[k]), int(F[np.flatnonzero(neg)[k]]), False
            pos = (step > 0) & np.isfinite(ub[F])
            if np.any(pos):
                tu = (ub[F][pos] - cur[pos]) / step[pos]
                k = int(np.argmin(tu))
                if tu[k] < t:
                    t, block, block_up = float(tu[k]), int(F[np.flatnonzero(pos)[k]]), True
            if block >= 0:
                lam[F] = cur + max(t, 0.0) * step
                if block_up:
                    lam[block] = ub[block]
                    at_up[block] = True
                else:
                    lam[block] = 0.0
                    at_lo[block] = True
                continue
            lam[F] = target
        grad = M @ lam + r
        wrong_lo = at_lo & (grad < -gtol)
        wrong_up = at_up & (grad > gtol)
        if not (np.any(wrong_lo) or np.any(wrong_up)):
            return lam, it, True
        if it > max_iter // 2:           # late: one at a time (the classical rule, no cycling)
            viol = np.where(wrong_lo, -grad, 0.0) + np.where(wrong_up, grad, 0.0)
            k = int(np.argmax(viol))
            at_lo[k] = at_up[k] = False
        else:
            at_lo &= ~wrong_lo
            at_up &= ~wrong_up
    return lam, it, False


def _box_qp_loops(M, r, ub, lam0, max_iter=500, tol=1e-12):
    """:func:`box_qp_np` for numba (the same iterations; the free block solved by LAPACK)."""
    m = r.shape[0]
    lam = np.empty(m)
    for i in range(m):
        lam[i] = min(max(lam0[i], 0.0), ub[i])
    if m == 0:
        return lam, 0, True
    scale = 1.0
    rmax = 1.0
    for i in range(m):
        scale = max(scale, abs(M[i, i]))
        rmax = max(rmax, abs(r[i]))
    reg = 1e-13 * scale
    gtol = tol * rmax
    state = np.zeros(m, dtype=np.int64)         # 0 free, -1 at 0, +1 at ub
    for i in range(m):
        if lam[i] <= 0.0:
            state[i] = -1
        elif lam[i] >= ub[i]:
            state[i] = 1
    F = np.empty(m, dtype=np.int64)
    grad = np.empty(m)
    it = 0
    while it < max_iter:
        it += 1
        nf = 0
        for i in range(m):
            if state[i] == 0:
                F[nf] = i
                nf += 1
        if nf > 0:
            MFF = np.empty((nf, nf))
            rhs = np.empty(nf)
            for a in range(nf):
                ia = F[a]
                acc = -r[ia]
                for j in range(m):
                    if state[j] != 0 and lam[j] != 0.0:
                        acc -= M[ia, j] * lam[j]
                rhs[a] = acc
                for c in range(nf):
                    MFF[a, c] = M[ia, F[c]]
                MFF[a, a] += reg
            target = np.linalg.solve(MFF, rhs)
            t = 1.0
            block = -1
            block_up = False
            for a in range(nf):
                i = F[a]
                step = target[a] - lam[i]
                if step < 0.0 and target[a] < 0.0:
                    ta = -lam[i] / step
                    if ta < t:
                        t, block, block_up = ta, i, False
                elif step > 0.0 and target[a] > ub[i]:
                    ta = (ub[i] - lam[i]) / step
                    if ta < t:
                        t, block, block_up = ta, i, True
            if block >= 0:
                t = max(t, 0.0)
                for a in range(nf):
                    i = F[a]
                    lam[i] += t * (target[a] - lam[i])
                if block_up:
                    lam[block] = ub[block]
                    state[block] = 1
                else:
                    lam[block] = 0.0
                    state[block] = -1
                continue
            for a in range(nf):
                lam[F[a]] = target[a]
        for i in range(m):
            acc = r[i]
            for j in range(m):
                if lam[j] != 0.0:
                    acc += M[i, j] * lam[j]
            grad[i] = acc
        worst = -1
        worst_v = 0.0
        any_wrong = False
        for i in range(m):
            v = 0.0
            if state[i] == -1 and grad[i] < -gtol:
                v = -grad[i]
            elif state[i] == 1 and grad[i] > gtol:
                v = grad[i]
            if v > 0.0:
                any_wrong = True
                if v > worst_v:
                    worst, worst_v = i, v
        if not any_wrong:
            return lam, it, True
        if it > max_iter // 2:          # late: one at a time (the classical rule, no cycling)
            state[worst] = 0
        else:
            for i in range(m):
                if (state[i] == -1 and grad[i] < -gtol) or (state[i] == 1 and grad[i] > gtol):
                    state[i] = 0
    return lam, it, False


#: the box QP that runs: compiled with numba where the kernels are (sqp_kernels.COMPILED)
box_qp = sqp_kernels.numba.njit(cache=True)(_box_qp_loops) if sqp_kernels.COMPILED else box_qp_np


def solve_soft_box_qp(L: np.ndarray, g: np.ndarray, A: np.ndarray, b: np.ndarray, pen: np.ndarray,
                      lo: np.ndarray, hi: np.ndarray, lam_soft0: np.ndarray = None,
                      bounds0: np.ndarray = None, max_outer: int = 30) -> QpResult:
    """The QP of the module docstring.  ``L`` lower Cholesky factor of H; ``A`` (m, n) and ``b``
    (m,) the soft rows a_i' d <= b_i with penalties ``pen`` (m,); ``lo <= 0 <= hi`` the bounds on d.
    ``lam_soft0`` warm-starts the soft multipliers, ``bounds0`` (n,) int (+1 upper, -1 lower, 0
    none) the bounds in the first working set."""
    n, m = g.shape[0], b.shape[0]
    w = solve_triangular(L, g, lower=True, check_finite=False)
    Ps = solve_triangular(L, A.T, lower=True, check_finite=False) if m else np.zeros((n, 0))
    work = np.zeros(n, dtype=np.int64) if bounds0 is None else np.asarray(bounds0, dtype=np.int64).copy()
    lam_s = np.zeros(m) if lam_soft0 is None else np.asarray(lam_soft0, dtype=float).copy()
    lam_b = np.zeros(n)
    total, ok = 0, False
    tol_b = 1e-12
    cols = {}                      # bound k -> L^-1 e_k, computed when k first joins the working set
    d = -solve_triangular(L, w, lower=True, trans="T", check_finite=False)
    for outer in range(1, max_outer + 1):
        K = np.flatnonzero(work)
        new = [k for k in K if k not in cols]
        if new:
            E = np.zeros((n, len(new)))
            E[new, np.arange(len(new))] = 1.0
            for k, col in zip(new, solve_triangular(L, E, lower=True, check_finite=False).T):
                cols[k] = col
        sgn = work[K].astype(float)
        P = np.hstack([Ps, np.column_stack([cols[k] for k in K]) * sgn]) if K.size else Ps
        bb = np.concatenate([b, np.where(sgn > 0, hi[K], -lo[K])]) if K.size else b
        ub = np.concatenate([pen, np.full(K.size, np.inf)])
        M = P.T @ P
        r = P.T @ w + bb
        lam, it, conv = box_qp(M, r, ub, np.concatenate([lam_s, np.abs(lam_b[K])]))
        total += it
        d = -solve_triangular(L, w + P @ lam, lower=True, trans="T", check_finite=False)
        lam_s = lam[:m]
        lam_b = np.zeros(n)
        lam_b[K] = lam[m:] * sgn
        # a bound joins when violated; a variable whose other bound is in the working set (at a
        # zero multiplier, as both cannot hold at once) swaps it
        over = (d > hi + tol_b) & (work != 1)
        under = (d < lo - tol_b) & (work != -1)
        if not (np.any(over) or np.any(under)):
            ok = conv
            break
        lam_b[over | under] = 0.0
        work[over] = 1
        work[under] = -1
    d = np.minimum(np.maximum(d, lo), hi)
    return QpResult(d=d, lam_soft=lam_s, lam_bound=lam_b, iterations=total, outer=outer, ok=ok)
