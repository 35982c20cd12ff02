"""Exact Jacobian and Hessian of the Lagrangian assembled from the network structure (multiple
shooting; the solver's ``jac_g`` / ``hess_lag``).

Every network call c has a regressor reg_c = R_c x + (parameters), R_c constant, and enters only
through its first-layer pre-activations h_c = A reg_c + a.  With M_c = A R_c:

    d g_c / d x   = diag(1/scale) J_tail(h_c) M_c
    Hessian_c     = M_c^T T_c M_c,   T_c = Hessian_h(mu_c^T tail(h_c)),  mu_c = lam_c / scale

R_c has one nonzero per regressor entry that holds a variable (reg[s] = coef_s x[col_s] + ...), so
M_c = A_F D_c restricted to the call's slots, where A_F is the model's first-layer map on the union
F of the slots (the same for every call of a model) and D_c the coefficients.  Per model, over all
its calls at once:

    Jacobian:  G_c = J_tail(h_c) A_F          (one mapped 6 x nh x |F| product)
    Hessian:   K_c = A_F^T T_c A_F on the slot pairs s <= s'; for diagonal T_c (one GELU layer)
               K = C_F t with the constant pair coefficients C_F[(s, s'), k] = A_F[k, s] A_F[k, s']
               (one dense product for all calls)

then ONE constant sparse scatter each puts coef_s coef_s' K_c[s, s'] (coef_s / scale G_c[o, s])
onto the nonzeros of the Hessian (Jacobian).  The constants are per model, not per call (the
earlier assembly with one constant matrix over every call's pairs had ~1e6 entries for CQR: 1.8x
slower Hessians and 45 % longer builds, measured, and 34 MB of C).  Tail derivatives come
from mapped SX functions (one per model, over all its calls); the objective's Hessian (weights
only) and the linear constraints' Jacobian are constant.  The objective's Hessian is CasADi's of f
(``_hessian``: ``hobj``), so it holds whatever the objective has: zero for the economic d50 term
(linear in the d50 output variable), and for the tracking objective the constant diagonal
2 gamma_track_d50 scale_d50^2 / n_branches on every d50 output variable (stage j = 1..N-1 and the
terminal one); tests/test_mpc_core.py checks it for both objectives.  This replaces CasADi's generic SX
Hessian of the whole graph (~3e6 operations per evaluation for CQR, 9-13 ms, measured) by ~1e6
multiply-adds; tests/test_mpc_core.py checks both against CasADi's AD.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List

import casadi as ca
import numpy as np

from sfc_contract.narx import N_Y

from .transcription import Transcription


@dataclass
class _Group:
    """The calls of one model (one ModelSpec): per call c its regressor slots that hold variables
    (``slots[c]``, indices into the 40 regressor entries), the variable of each (``cols[c]``) and
    its coefficient (``coef[c]``: reg[slot] = coef * x[col] + parameters).  ``F`` is the union of
    the slots, ``AF`` the stacked first-layer maps of the model's nets on them (nh x |F|), ``JT``
    the tail Jacobians (6, n*nh), ``HT`` the tail Hessians (nh, n) when ``diag``, else (nh, n*nh)."""

    slots: list
    cols: list
    coef: list
    F: np.ndarray
    AF: np.ndarray
    JT: object
    HT: object
    diag: bool
    rows: list                          # the call's dynamics constraint rows (6,)


def _groups(tr: Transcription, lam_g) -> List[_Group]:
    """The network calls grouped by model, with their regressor structure and tail derivatives."""
    x, p = tr.nlp["x"], tr.nlp["p"]
    zero_x, zero_p = np.zeros(tr.n_x), np.zeros(p.numel())
    y_sc = np.asarray(tr.y_sc).ravel()
    by_spec: Dict[int, list] = {}
    for call in tr.calls:
        by_spec.setdefault(id(call.spec), []).append(call)
    out: List[_Group] = []
    for members in by_spec.values():
        sp = members[0].spec
        hsyms = [ca.SX.sym(f"h{i}", tr.tree.lifts[n].size) for i, n in enumerate(sp.nets)]
        msym, musym = ca.SX.sym("m"), ca.SX.sym("mu", N_Y)
        yt = sp.tail(*hsyms, msym)
        hcat = ca.vertcat(*hsyms)
        hess_t = ca.hessian(ca.dot(musym, yt), hcat)[0]
        diag = hess_t.sparsity().is_diag() or hess_t.nnz() == 0
        jt = ca.Function("jt", [hcat, msym], [ca.densify(ca.jacobian(yt, hcat))])
        ht = ca.Function("ht", [hcat, msym, musym],
                         [ca.densify(ca.diag(hess_t)) if diag else ca.densify(hess_t)])
        n = len(members)
        Hcat = ca.horzcat(*[ca.vertcat(*c.hs) for c in members])
        Mrep = ca.repmat(tr.par.m, 1, n)
        mus = ca.horzcat(*[lam_g[tr.gi.dyn[c.branch, c.step]] for c in members])
        mus = mus / ca.repmat(ca.DM(tr.dyn_sign * y_sc), 1, n)
        JT = jt.map(n, "serial")(Hcat, Mrep)          # (6, n*nh)
        HT = ht.map(n, "serial")(Hcat, Mrep, mus)     # (nh, n) diag | (nh, n*nh) full
        A = np.vstack([tr.tree.lifts[nm].A for nm in sp.nets])
        nreg = A.shape[1]
        Rf = ca.Function("R", [x, p], [ca.vertcat(*[ca.jacobian(c.reg, x) for c in members])])
        Rall = np.asarray(ca.DM(Rf(zero_x, zero_p)).full())
        slots, cols, coef = [], [], []
        for ci in range(n):
            R = Rall[ci * nreg:(ci + 1) * nreg]
            s = np.flatnonzero(np.any(R != 0.0, axis=1))
            nz = R[s] != 0.0
            if np.any(nz.sum(axis=1) != 1):
                raise ValueError("structured derivatives: a regressor entry combines several variables")
            cc = np.argmax(nz, axis=1)
            slots.append(s)
            cols.append(cc)
            coef.append(R[s, cc])
        F = np.unique(np.concatenate(slots)) if slots else np.zeros(0, dtype=int)
        out.append(_Group(slots, cols, coef, F, A[:, F], JT, HT, diag,
                          [tr.gi.dyn[c.branch, c.step] for c in members]))
    return out


def _hessian(tr: Transcription, lam_f, groups: List[_Group]):
    """Upper triangle of the Lagrangian's Hessian: pattern = the objective's + every call's.

    Per model, K_c = AF^T T_c AF on the slot pairs of F (F <= F') -- for diagonal T_c one dense
    product of the constant pair coefficients AF[k, s] AF[k, s'] with the stacked t's -- then one
    constant sparse scatter (coefficients coef_s coef_s') onto the Hessian's nonzeros."""
    x, p, nx = tr.nlp["x"], tr.nlp["p"], tr.n_x
    hobj = ca.Function("hobj", [x, p], [ca.triu(ca.hessian(tr.nlp["f"], x)[0])]).expand()
    r0, c0 = hobj.sparsity_out(0).get_triplet()
    rows, colsl = list(r0), list(c0)
    for gr in groups:
        for cc in gr.cols:
            i, j = np.triu_indices(len(cc))
            a, b = cc[i], cc[j]
            rows += list(np.minimum(a, b))
            colsl += list(np.maximum(a, b))
    SH = ca.Sparsity.triplet(nx, nx, [int(v) for v in rows], [int(v) for v in colsl])
    pos = {rc: k for k, rc in enumerate(zip(*SH.get_triplet()))}
    kr, kc, kv, V, off = [], [], [], [], 0
    for gr in groups:
        nF = len(gr.F)
        iF, jF = np.triu_indices(nF)
        pair = -np.ones((nF, nF), dtype=int)
        pair[iF, jF] = np.arange(len(iF))
        pair[jF, iF] = np.arange(len(iF))
        where = {int(s): k for k, s in enumerate(gr.F)}
        n = len(gr.slots)
        if gr.diag:
            CF = gr.AF[:, iF] * gr.AF[:, jF]                      # (nh, npairs)
            K = ca.mtimes(ca.DM(CF.T), gr.HT)                      # (npairs, n)
        else:
            nh = gr.AF.shape[0]
            Tc = ca.MX.sym("T", nh, nh)
            Kf = ca.mtimes(ca.DM(gr.AF.T), ca.mtimes(Tc, ca.DM(gr.AF)))
            kf = ca.Function("kf", [Tc], [ca.vec(Kf)[[int(v) for v in iF + jF * nF]]])
            K = ca.reshape(kf.map(n, "serial")(gr.HT), len(iF), n)
        for c in range(n):
            fs = np.array([where[int(s)] for s in gr.slots[c]])
            i, j = np.triu_indices(len(fs))
            a, b = gr.cols[c][i], gr.cols[c][j]
            kr.append(np.array([pos[(int(u), int(v))] for u, v in zip(np.minimum(a, b), np.maximum(a, b))]))
            kc.append(off + c * len(iF) + pair[fs[i], fs[j]])
            kv.append(gr.coef[c][i] * gr.coef[c][j])
        V.append(ca.vec(K))
        off += n * len(iF)
    P = ca.DM.triplet([int(v) for v in np.concatenate(kr)], [int(v) for v in np.concatenate(kc)],
                      ca.DM(np.concatenate(kv)), SH.nnz(), off)
    Hnet = ca.MX(SH, ca.mtimes(P, ca.vertcat(*V)))
    return ca.project(lam_f * hobj(x, p), SH) + Hnet


def _jacobian(tr: Transcription, groups: List[_Group]):
    """Jacobian of the constraints: the constant linear part plus the call blocks (per model one
    mapped product J_tail AF, then one constant sparse scatter with coef / scale)."""
    x, p, g = tr.nlp["x"], tr.nlp["p"], tr.nlp["g"]
    zero_x, zero_p = np.zeros(tr.n_x), np.zeros(p.numel())
    y_sc = np.asarray(tr.y_sc).ravel()
    Jg_full = ca.Function("jg", [x, p], [ca.jacobian(g, x)])(zero_x, zero_p)
    rows, colsl = [], []
    for gr in groups:
        for r, cc in zip(gr.rows, gr.cols):
            rows += list(np.repeat(r, len(cc)))
            colsl += list(np.tile(cc, len(r)))
    lr, lc = ca.DM(Jg_full).sparsity().get_triplet()
    SJ = ca.Sparsity.triplet(tr.n_g, tr.n_x, [int(v) for v in list(lr) + rows],
                             [int(v) for v in list(lc) + colsl])
    posJ = {rc: k for k, rc in enumerate(zip(*SJ.get_triplet()))}
    jr, jc, jv, VJ, off = [], [], [], [], 0
    for gr in groups:
        nF, nh, n = len(gr.F), gr.AF.shape[0], len(gr.slots)
        where = {int(s): k for k, s in enumerate(gr.F)}
        Jc = ca.MX.sym("Jc", N_Y, nh)
        jf = ca.Function("jf", [Jc], [ca.mtimes(Jc, ca.DM(gr.AF))])
        G = jf.map(n, "serial")(gr.JT)                      # (6, n*nF)
        for c in range(n):
            fs = np.array([where[int(s)] for s in gr.slots[c]])
            for oi, r in enumerate(gr.rows[c]):
                for si, cc in enumerate(gr.cols[c]):
                    jr.append(posJ[(int(r), int(cc))])
                    jc.append(off + oi + (c * nF + fs[si]) * N_Y)      # column-major vec of (6, n*nF)
                    jv.append(tr.dyn_sign * gr.coef[c][si] / y_sc[oi])
        VJ.append(ca.vec(G))
        off += N_Y * n * nF
    PJ = ca.DM.triplet(jr, jc, ca.DM(np.array(jv)), SJ.nnz(), off)
    Jnet = ca.MX(SJ, ca.mtimes(PJ, ca.vertcat(*VJ)))
    # the constant remainder: exact Jacobian minus the network blocks, both at (0, 0)
    jn0 = ca.Function("jn0", [x, p], [Jnet])(zero_x, zero_p)
    Jlin = ca.project(ca.DM(Jg_full), SJ) - ca.project(ca.DM(jn0), SJ)
    return Jnet + ca.MX(Jlin)


def structured_derivatives(tr: Transcription) -> dict:
    """The nlpsol options ``jac_g`` and ``hess_lag`` for a multiple-shooting transcription."""
    x, p, g = tr.nlp["x"], tr.nlp["p"], tr.nlp["g"]
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", tr.n_g)
    groups = _groups(tr, lam_g)
    H = _hessian(tr, lam_f, groups)
    Jtot = _jacobian(tr, groups)
    jac_g = ca.Function("nlp_jac_g", [x, p], [g, Jtot], ["x", "p"], ["g", "jac_g_x"])
    hess = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [H],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    return {"jac_g": jac_g, "hess_lag": hess}
