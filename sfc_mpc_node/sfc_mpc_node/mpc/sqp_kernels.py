"""The compiled kernels of the condensed SQP: the rollout with its forward sensitivities, and the
exact reduced Hessian of the Lagrangian by one adjoint pass (second-order adjoint).

Compiled with numba (``cache=True``: the machine code is kept beside this file, or in
``NUMBA_CACHE_DIR``, so a controller after the first loads it in well under a second).  Without
numba, or with ``SFC_MPC_NO_NUMBA=1``, the very same functions run as numpy code: slower, same
numbers (tests/test_mpc_sqp.py runs both).  ``COMPILED`` says which.

Notation (:mod:`.sqp_model`): per branch b and step j = 0..N-1 the regressor x_{b,j} = [y_j,
y_{j-1}, y_{j-2}, y_{j-3}, U_j, U_{j-1}, U_{j-2}, U_{j-3}], U = [q (3), w_cryst], the measured
history for j - i <= 0 (outputs) / < 0 (inputs); h = A x + c; y_{j+1} = W s(h) + b + the square-root
terms.  The local unknowns of branch b are v_b = [z_0, z_{b,1}, ..., z_{b,N-1}] (3 N scaled flows,
q = u_lo + u_rng z), of which y_{b,j} depends on the first 3 j only.
"""
from __future__ import annotations

import math
import os

import numpy as np

try:  # pragma: no cover - which branch runs depends on the environment
    if os.environ.get("SFC_MPC_NO_NUMBA", "") not in ("", "0"):
        raise ImportError("SFC_MPC_NO_NUMBA set")
    import numba
    COMPILED = True
except ImportError:  # pragma: no cover
    numba = None
    COMPILED = False

_SQRT1_2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _jit(fn):
    return numba.njit(cache=True, fastmath={"reassoc", "contract", "nsz", "arcp"})(fn) if COMPILED else fn


from scipy.special import erf as _erf  # noqa: E402


def activation_np(h, act, s, s1, s2):
    """s(h), s'(h), s''(h) per unit in place (act 1: exact GELU h Phi(h), 0: identity)."""
    Phi = 0.5 * (1.0 + _erf(h * _SQRT1_2))
    pdf = _INV_SQRT_2PI * np.exp(-0.5 * h * h)
    g = act == 1
    s[:] = np.where(g, h * Phi, h)
    s1[:] = np.where(g, Phi + h * pdf, 1.0)
    s2[:] = np.where(g, pdf * (2.0 - h * h), 0.0)


def forward_np(z, yh, uh, w, u_lo, u_rng, A, c, act, W, bo, sq_n, sq_out, sq_kappa, sq_e2, sq_C, spec_of,
               width, doff, Ay, Au, sens, Y, S, Dh, Jy, S1, S2, PHI, SQ):
    """Rollout of every branch for the scaled plan z (nb, N, 3); Y (nb, N+1, 6) gets y_0 (measured)
    .. y_N.  With ``sens``: S (nb, N+1, 6, 3N) dy_j/dv_b, Dh (nb, N, nh, 3N) dh_j/dv_b, Jy (nb, N,
    6, nh) dy_{j+1}/dh_j, S1 / S2 (nb, N, nh) s'(h_j) / s''(h_j), PHI (nb, N, nh+1) phi_j, SQ (nb, N, 6) the
    square-root values (for the Hessian).  Returns False on a non-finite value."""
    nb, N = z.shape[0], z.shape[1]
    nh = A.shape[1]
    X = np.empty(40)
    h = np.empty(nh)
    s = np.empty(nh)
    s1 = np.empty(nh)
    s2 = np.empty(nh)
    phi = np.empty(nh + 1)
    Yext = np.empty((N + 4, 6))
    Uext = np.empty((N + 3, 4))
    for b in range(nb):
        for i in range(4):
            Yext[3 - i] = yh[i]
        for i in range(3):
            Uext[2 - i] = uh[i]
        for j in range(N):
            Uext[3 + j, 0:3] = u_lo + u_rng * z[b, j]
            Uext[3 + j, 3] = w
        Y[b, 0] = yh[0]
        for j in range(N):
            sp = spec_of[b, j]
            for i in range(4):
                X[6 * i:6 * i + 6] = Yext[3 + j - i]
                X[24 + 4 * i:28 + 4 * i] = Uext[3 + j - i]
            h[:] = np.dot(A[sp], X) + c[sp]
            activation_np(h, act[sp], s, s1, s2)
            y = np.dot(W[sp], s) + bo[sp]
            phi[:nh] = s
            phi[nh] = 1.0
            for t in range(sq_n[sp]):
                Cphi = np.dot(sq_C[sp, t], phi)
                v = sq_e2[sp, t] + np.dot(phi, Cphi)
                r = math.sqrt(v) if v > 0.0 else 0.0
                y[sq_out[sp, t]] += sq_kappa[sp, t] * r
                if sens:
                    SQ[b, j, t] = r
            if not np.all(np.isfinite(y)):
                return False
            Yext[4 + j] = y
            Y[b, j + 1] = y
            if sens:
                # dh_j/dv: the outputs of the last four steps (j - i >= 1) and the flows of j - i >= 0
                D = Dh[b, j]
                D[:, :] = 0.0
                for i in range(4):
                    k = j - i
                    if k >= 1:
                        D += np.dot(Ay[sp, i], S[b, k])
                    if k >= 0:
                        D[:, 3 * k:3 * k + 3] += Au[sp, i]
                J = Jy[b, j]
                for o in range(6):
                    J[o] = W[sp, o] * s1
                for t in range(sq_n[sp]):
                    r = SQ[b, j, t]
                    if r > 0.0:
                        Cphi = np.dot(sq_C[sp, t], phi)
                        J[sq_out[sp, t]] += sq_kappa[sp, t] * s1 * Cphi[:nh] / r
                S[b, j + 1] = np.dot(J, D)
                S1[b, j] = s1
                S2[b, j] = s2
                PHI[b, j] = phi
    return True


def hessian_np(direct, Hdirect_d50, i_d50, W, sq_n, sq_out, sq_kappa, sq_C, spec_of, width, doff, Ay, S, Dh, Jy,
               S2, PHI, SQ, S1, H):
    """The reduced Hessian of the Lagrangian per branch, H (nb, 3N, 3N), without the move terms:
    sum_j Dh_j' [d^2 (mu_{j+1}' y_{j+1}) / dh^2] Dh_j + the curvature of the objective in y
    (``Hdirect_d50`` (nb,): the weight of S_j[d50]' S_j[d50], the tracking term).  ``direct``
    (nb, N+1, 6): dL/dy_j of the Lagrangian's explicit terms (objective and multiplier-weighted
    constraints) for j = 1..N; the adjoints mu_j = dL/dy_j in total come from one backward pass."""
    nb, N = spec_of.shape[0], spec_of.shape[1]
    nh = W.shape[2]
    nv = S.shape[3]
    nu = np.zeros((N, nh))
    wstack = np.empty((N, nh))
    for b in range(nb):
        Hb = H[b]
        Hb[:, :] = 0.0
        nu[:, :] = 0.0
        for k in range(N - 1, -1, -1):
            sp = spec_of[b, k]
            mu = direct[b, k + 1].copy()
            for i in range(4):
                kk = k + 1 + i
                if kk <= N - 1:
                    mu += np.dot(Ay[spec_of[b, kk], i].T, nu[kk])
            nu[k] = np.dot(Jy[b, k].T, mu)
            wstack[k] = np.dot(W[sp].T, mu) * S2[b, k]
            for t in range(sq_n[sp]):
                r = SQ[b, k, t]
                a = mu[sq_out[sp, t]] * sq_kappa[sp, t]
                if r > 0.0 and a != 0.0:
                    C = sq_C[sp, t]
                    phi = PHI[b, k]
                    Cphi = np.dot(C, phi)[:nh]
                    s1 = S1[b, k]
                    gs = s1 * Cphi / r
                    Hh = (C[:nh, :nh] * np.outer(s1, s1)) / r - np.outer(gs, gs) / r
                    for u in range(nh):
                        Hh[u, u] += S2[b, k, u] * Cphi[u] / r
                    Dk = Dh[b, k]
                    Hb += a * np.dot(Dk.T, np.dot(Hh, Dk))
        # sum_k Dh_k' diag(w_k) Dh_k in one product
        D = Dh[b].reshape(N * nh, nv)
        Dw = D * wstack.reshape(N * nh)[:, None]
        Hb += np.dot(Dw.T, D)
        if Hdirect_d50[b] != 0.0:
            Sd = np.empty((N, nv))
            for j in range(N):
                Sd[j] = S[b, j + 1, i_d50]
            Hb += Hdirect_d50[b] * np.dot(Sd.T, Sd)
    return True


# ------------------------------------------------------------------------------------------------
# the same two kernels as loops for numba: each (branch, step) touches only the units its spec
# uses (``width``) and the unknowns it depends on (the first 3 (j+1) of v_b), and the Hessian
# accumulates its upper triangle only
# ------------------------------------------------------------------------------------------------
def forward_loops(z, yh, uh, w, u_lo, u_rng, A, c, act, W, bo, sq_n, sq_out, sq_kappa, sq_e2, sq_C, spec_of,
                  width, doff, Ay, Au, sens, Y, S, Dh, Jy, S1, S2, PHI, SQ):
    """:func:`forward_np` as loops (the same arguments and results), but Dh packed: (nb, total), the
    block of (b, j) at ``doff[b, j]``, its spec's units x the 3 (j+1) unknowns it depends on (CQR:
    0.45 MB instead of 1.15 MB padded, so that it stays in the core's cache)."""
    nb, N = z.shape[0], z.shape[1]
    nh = A.shape[1]
    X = np.empty(40)
    Yext = np.empty((N + 4, 6))
    Uext = np.empty((N + 3, 4))
    s1 = np.empty(nh)
    phi = np.empty(nh + 1)
    y = np.empty(6)
    for b in range(nb):
        for i in range(4):
            Yext[3 - i] = yh[i]
        for i in range(3):
            Uext[2 - i] = uh[i]
        for j in range(N):
            for q in range(3):
                Uext[3 + j, q] = u_lo[q] + u_rng[q] * z[b, j, q]
            Uext[3 + j, 3] = w
        Y[b, 0] = yh[0]
        for j in range(N):
            sp = spec_of[b, j]
            nw = width[sp]
            for i in range(4):
                for o in range(6):
                    X[6 * i + o] = Yext[3 + j - i, o]
                for q in range(4):
                    X[24 + 4 * i + q] = Uext[3 + j - i, q]
            for o in range(6):
                y[o] = bo[sp, o]
            for u in range(nw):
                hu = c[sp, u]
                for x in range(40):
                    hu += A[sp, u, x] * X[x]
                if act[sp, u] == 1:
                    Phi = 0.5 * (1.0 + math.erf(hu * _SQRT1_2))
                    pdf = _INV_SQRT_2PI * math.exp(-0.5 * hu * hu)
                    su = hu * Phi
                    s1[u] = Phi + hu * pdf
                    if sens:
                        S2[b, j, u] = pdf * (2.0 - hu * hu)
                else:
                    su = hu
                    s1[u] = 1.0
                    if sens:
                        S2[b, j, u] = 0.0
                phi[u] = su
                for o in range(6):
                    y[o] += W[sp, o, u] * su
            for u in range(nw, nh):
                phi[u] = 0.0
            phi[nh] = 1.0
            for t in range(sq_n[sp]):
                v = sq_e2[sp, t]
                for u in range(nh + 1):
                    cu = 0.0
                    for x in range(nh + 1):
                        cu += sq_C[sp, t, u, x] * phi[x]
                    v += phi[u] * cu
                r = math.sqrt(v) if v > 0.0 else 0.0
                y[sq_out[sp, t]] += sq_kappa[sp, t] * r
                if sens:
                    SQ[b, j, t] = r
            for o in range(6):
                if not math.isfinite(y[o]):
                    return False
                Yext[4 + j, o] = y[o]
                Y[b, j + 1, o] = y[o]
            if not sens:
                continue
            cols = 3 * (j + 1)
            D = Dh[b, doff[b, j]:doff[b, j] + nw * cols].reshape(nw, cols)
            for u in range(nw):
                for v in range(cols):
                    D[u, v] = 0.0
            for i in range(4):
                k = j - i
                if k >= 1:
                    ck = 3 * k
                    Sk = S[b, k]
                    for u in range(nw):
                        for o in range(6):
                            a = Ay[sp, i, u, o]
                            if a != 0.0:
                                for v in range(ck):
                                    D[u, v] += a * Sk[o, v]
                if k >= 0:
                    for u in range(nw):
                        for q in range(3):
                            D[u, 3 * k + q] += Au[sp, i, u, q]
            J = Jy[b, j]
            for o in range(6):
                for u in range(nw):
                    J[o, u] = W[sp, o, u] * s1[u]
                for u in range(nw, nh):
                    J[o, u] = 0.0
            for t in range(sq_n[sp]):
                r = SQ[b, j, t]
                if r > 0.0:
                    o = sq_out[sp, t]
                    for u in range(nw):
                        cu = 0.0
                        for x in range(nh + 1):
                            cu += sq_C[sp, t, u, x] * phi[x]
                        J[o, u] += sq_kappa[sp, t] * s1[u] * cu / r
            Sn = S[b, j + 1]
            for o in range(6):
                for v in range(cols):
                    Sn[o, v] = 0.0
                for u in range(nw):
                    a = J[o, u]
                    if a != 0.0:
                        for v in range(cols):
                            Sn[o, v] += a * D[u, v]
            for u in range(nw):
                S1[b, j, u] = s1[u]
            for u in range(nh + 1):
                PHI[b, j, u] = phi[u]
    return True


def hessian_loops(direct, Hdirect_d50, i_d50, W, sq_n, sq_out, sq_kappa, sq_C, spec_of, width, doff, Ay, S, Dh, Jy,
                  S2, PHI, SQ, S1, H):
    """:func:`hessian_np` as loops (the same arguments and results; Dh packed as
    :func:`forward_loops` writes it)."""
    nb, N = spec_of.shape[0], spec_of.shape[1]
    nh = W.shape[2]
    nv = S.shape[3]
    nu = np.zeros((N, nh))
    mu = np.empty(6)
    wk = np.empty(nh)
    Hh = np.empty((nh, nh))
    T = np.empty((nh, nv))
    Cphi = np.empty(nh)
    gs = np.empty(nh)
    Dt = np.empty((nv, nh))
    Dtw = np.empty((nv, nh))
    for b in range(nb):
        Hb = H[b]
        for r in range(nv):
            for q in range(nv):
                Hb[r, q] = 0.0
        for k in range(N):
            for u in range(nh):
                nu[k, u] = 0.0
        for k in range(N - 1, -1, -1):
            sp = spec_of[b, k]
            nw = width[sp]
            cols = 3 * (k + 1)
            for o in range(6):
                mu[o] = direct[b, k + 1, o]
            for i in range(4):
                kk = k + 1 + i
                if kk <= N - 1:
                    s2p = spec_of[b, kk]
                    for u in range(width[s2p]):
                        a = nu[kk, u]
                        if a != 0.0:
                            for o in range(6):
                                mu[o] += Ay[s2p, i, u, o] * a
            J = Jy[b, k]
            for u in range(nw):
                a = 0.0
                wu = 0.0
                for o in range(6):
                    a += J[o, u] * mu[o]
                    wu += W[sp, o, u] * mu[o]
                nu[k, u] = a
                wk[u] = wu * S2[b, k, u]
            D = Dh[b, doff[b, k]:doff[b, k] + nw * cols].reshape(nw, cols)
            # diagonal part: Hb += D' diag(wk) D on the first cols unknowns (upper triangle), as
            # dot products over the units of D transposed (contiguous, no store per product)
            for r in range(cols):
                for u in range(nw):
                    Dt[r, u] = D[u, r]
                    Dtw[r, u] = wk[u] * D[u, r]
            for r in range(cols):
                for q in range(r, cols):
                    acc = 0.0
                    for u in range(nw):
                        acc += Dtw[r, u] * Dt[q, u]
                    Hb[r, q] += acc
            # the square-root terms (BLL branches): a dense block in h
            for t in range(sq_n[sp]):
                rr = SQ[b, k, t]
                a = mu[sq_out[sp, t]] * sq_kappa[sp, t]
                if rr > 0.0 and a != 0.0:
                    for u in range(nw):
                        cu = 0.0
                        for x in range(nh + 1):
                            cu += sq_C[sp, t, u, x] * PHI[b, k, x]
                        Cphi[u] = cu
                        gs[u] = S1[b, k, u] * cu / rr
                    for u in range(nw):
                        for x in range(nw):
                            Hh[u, x] = (sq_C[sp, t, u, x] * S1[b, k, u] * S1[b, k, x] - gs[u] * gs[x]) / rr
                        Hh[u, u] += S2[b, k, u] * Cphi[u] / rr
                    for u in range(nw):
                        for q in range(cols):
                            acc = 0.0
                            for x in range(nw):
                                acc += Hh[u, x] * D[x, q]
                            T[u, q] = acc
                    for r in range(cols):
                        for q in range(r, cols):
                            acc = 0.0
                            for u in range(nw):
                                acc += D[u, r] * T[u, q]
                            Hb[r, q] += a * acc
        if Hdirect_d50[b] != 0.0:
            for j in range(1, N + 1):
                cols = 3 * j
                Sj = S[b, j]
                for r in range(cols):
                    a = Hdirect_d50[b] * Sj[i_d50, r]
                    if a != 0.0:
                        for q in range(r, cols):
                            Hb[r, q] += a * Sj[i_d50, q]
        for r in range(nv):
            for q in range(r):
                Hb[r, q] = Hb[q, r]
    return True


if COMPILED:
    forward = _jit(forward_loops)
    hessian = _jit(hessian_loops)
else:  # pragma: no cover
    forward = forward_np
    hessian = hessian_np
