"""The scenario tree's NLP as ONE stage-wise chain (``shooting="chain"``; fatrop's layout).

The tree's multiple-shooting NLP (:mod:`.transcription`) is not a chain: the regressor of step j
reaches back LAG - 1 = 3 steps (y_{j-3}, u_{j-3}), and the branches are separate sequences.  Here
the branches are stacked and the lags become states, so that stage k depends on stage k - 1 only:

    state x_k   = per branch b: ys_{b,k}, ys_{b,k-1}, ys_{b,k-2}, ys_{b,k-3} (the indices >= 1), then
                  the shared u_0's copy (k <= 3), then per branch z_{b,k-1}, z_{b,k-2}, z_{b,k-3}
                  (indices >= 1); x_0 is empty (all measured), x_N holds ys_{b,N} only;
    control u_k = z_0 (k = 0); per branch z_{b,k} and the slack e_{b,k} (0 < k < N); e_{b,N} (k = N);
    rows of k   = the gap-closing rows of x_{k+1} in its order (the model: ys_{b,k+1} - f_{b,k}(x_k,
                  u_k) = 0; the copies: lag i of x_{k+1} - lag i-1 of x_k = 0), then the soft d90
                  bounds of stage k (ys_{b,k} with e_{b,k}).

Non-anticipativity is the single z_0 of stage 0 (robust horizon 1).  The objective is the tree's
(:meth:`Transcription._objective`; its move term of step j uses the copy of u_{j-1} in x_j, so that
the Hessian is block diagonal by stage), the constraints are the tree's plus the copy equalities:
at any feasible point the copies equal their originals, so the optimum is the tree's.  The exact
Jacobian / Hessian come from :mod:`.derivatives` as for the tree (the model rows carry the
opposite sign, ``dyn_sign``).

Per stage 99 states (3 branches x (4 x 6 outputs + 3 x 3 flows)) and 12 controls for CQR / BLL
from stage 4 on: a dense Riccati recursion (fatrop) on that chain costs more than MUMPS on the
sparse tree (measured, docs/mpc_performance.md); ``solver="fatrop"`` stays an option.
"""
from __future__ import annotations

from typing import Dict, List, Tuple

import casadi as ca
import numpy as np

from sfc_contract.narx import LAG, N_Y

from . import transcription as _tr
from .transcription import (
    E_INIT,
    EPS_SCALE_M,
    I_D90,
    N_FLOW,
    ConstraintIndex,
    NetworkCall,
    Transcription,
    VariableIndex,
)

__all__ = ["ChainTranscription"]

Key = Tuple


class ChainTranscription(Transcription):
    """The tree's NLP in stage order with the lags as states (see the module doc).

    Adds ``stages`` = (nx, nu, ng), each of length N + 1 (fatrop's ``structure_detection:
    manual``), and ``copy_x`` (the variables that are copies: no bounds, no bound multipliers)."""

    dyn_sign = -1.0           # model rows ys_{b,j+1} - f(...) = 0 (fatrop wants +I on x_{k+1})

    def __init__(self, tree, cfg, u_lo, u_rng, y_off, y_sc):
        super().__init__(tree, cfg, u_lo, u_rng, y_off, y_sc)
        self.x_src = self._shift(self.x_keys)
        self.g_src = self._shift(self.g_keys)
        self.copy_x = np.array([k[3] > 0 for k in self.x_keys], dtype=bool)

    # ------------------------------------------------------------------------------------------
    def _variables(self, y_roll, h_roll):
        tree, N, nb = self.tree, self.horizon, self.n_branches
        if self.cfg.shooting != "chain" or tree.robust_horizon > 1:
            raise ValueError("ChainTranscription: shooting='chain' with robust horizon <= 1")
        X = self._x = _tr._Vector()
        self.xi = xi = VariableIndex(z=_tr._table(nb, N, N_FLOW), y=_tr._table(nb, N, N_Y), e=_tr._table(nb, N))
        self.x_keys: List[Key] = []
        self._ys: Dict[Key, ca.MX] = {}      # (b, k, i): scaled y_{b,k-i} as seen from stage k
        self._zs: Dict[Key, ca.MX] = {}      # (b, k, i): scaled z_{b,k-i} as seen from stage k (b -1: u_0)
        self.y_var = [self._measured_y() for _ in range(nb)]
        self.h_var = [{} for _ in range(nb)]
        self.e_var = [{} for _ in range(nb)]
        nx, nu = [], []

        def add(key, sym, lb, ub, init):
            idx = X.add(sym, lb, ub, init)
            self.x_keys.extend(key + (c,) for c in range(sym.shape[0]))
            return idx

        for k in range(N + 1):
            n0 = X.n
            if k >= 1:                                             # state x_k
                for b in range(nb):
                    for i in range(min(k, LAG) if k < N else 1):
                        ys = ca.MX.sym(f"y_{b}_{k}_{i}", N_Y)
                        idx = add(("y", b, k, i), ys, -np.inf, np.inf, (y_roll[b][k - i] - self.y_off) / self.y_sc)
                        self._ys[b, k, i] = ys
                        if i == 0:
                            xi.y[b, k - 1] = idx
                            self.y_var[b][k] = self.y_off + self.y_sc * ys
                if k < N:
                    if k <= LAG - 1:
                        zc = ca.MX.sym(f"z0_{k}", N_FLOW)
                        add(("z", -1, k, k), zc, -np.inf, np.inf, self.z[0][0])
                        self._zs[-1, k, k] = zc
                    for b in range(nb):
                        for i in range(1, min(k, LAG - 1) + 1):
                            if k - i >= 1:
                                zc = ca.MX.sym(f"z_{b}_{k}_{i}", N_FLOW)
                                add(("z", b, k, i), zc, -np.inf, np.inf, self.z[b][k - i])
                                self._zs[b, k, i] = zc
            nx.append(X.n - n0)
            n1 = X.n
            if k == 0:                                             # control u_k
                xi.z[:, 0] = add(("z", -1, 0, 0), self.z[0][0], 0.0, 1.0, self.z[0][0])
                self._zs[-1, 0, 0] = self.z[0][0]
            for b in range(nb):
                if 0 < k < N:
                    xi.z[b, k] = add(("z", b, k, 0), self.z[b][k], 0.0, 1.0, self.z[b][k])
                    self._zs[b, k, 0] = self.z[b][k]
                if k >= 1:
                    e = ca.MX.sym(f"e_{b}_{k}")
                    xi.e[b, k - 1] = add(("e", b, k, 0), e, 0.0, np.inf, ca.fmax(
                        0.0, (y_roll[b][k][I_D90] - self.par.d90_max) / EPS_SCALE_M) + E_INIT)[0]
                    self.e_var[b][k] = e
            nu.append(X.n - n1)
        self._nx, self._nu = nx, nu

    def _z_seen(self, b: int, k: int, i: int) -> ca.MX:
        """Scaled flows z_{b,k-i} as stage k holds them (u_0 shared by the branches)."""
        return self._zs[-1, k, i] if k - i == 0 else self._zs[b, k, i]

    def _y_seen(self, b: int, k: int, i: int) -> ca.MX:
        """y_{b,k-i} in SI as stage k holds it (measured for k - i <= 0)."""
        if k - i <= 0:
            return self.y_meas[i - k]
        return self.y_off + self.y_sc * self._ys[b, k, i]

    def u_before(self, b: int, j: int):
        if j == 0:
            return self.par.u_prev
        return self.u_lo + self.u_rng * self._z_seen(b, j, 1)

    def _regressor_at(self, b: int, k: int):
        Y = {k - i: self._y_seen(b, k, i) for i in range(LAG)}
        U = {}
        for i in range(LAG):
            if k - i >= 0:
                U[k - i] = ca.vertcat(self.u_lo + self.u_rng * self._z_seen(b, k, i), self.par.w_cryst)
            else:
                U[k - i] = self.u_meas[i - k - 1]
        return _tr._regressor(Y, U, k)

    def _constraints(self):
        tree, N, nb = self.tree, self.horizon, self.n_branches
        G = self._g = _tr._Vector()
        self.gi = gi = ConstraintIndex(dyn=_tr._table(nb, N, N_Y), d90=_tr._table(nb, N))
        self.calls: List[NetworkCall] = []
        self.g_keys: List[Key] = []
        ng = []

        def add(key, expr, lb, ub):
            idx = G.add(expr, lb, ub)
            self.g_keys.extend(("g",) + key + (c,) for c in range(expr.shape[0]))
            return idx

        for k in range(N + 1):
            if k < N:                                              # gap closing of x_{k+1}
                for b in range(nb):
                    for i in range(min(k + 1, LAG) if k + 1 < N else 1):
                        if i == 0:
                            sp = tree.spec(b, k)
                            reg = self._regressor_at(b, k)
                            hs = [tree.lifts[n](reg) for n in sp.nets]
                            self.calls.append(NetworkCall(b, k, sp, reg, tuple(hs)))
                            y_next = sp.tail(*hs, self.par.m)
                            gi.dyn[b, k] = add(("y", b, k + 1, 0), self._ys[b, k + 1, 0]
                                               - (y_next - self.y_off) / self.y_sc, 0.0, 0.0)
                        else:
                            add(("y", b, k + 1, i), self._ys[b, k + 1, i] - self._ys[b, k, i - 1], 0.0, 0.0)
                if k + 1 < N:
                    if k + 1 <= LAG - 1:
                        add(("z", -1, k + 1, k + 1), self._zs[-1, k + 1, k + 1] - self._zs[-1, k, k], 0.0, 0.0)
                    for b in range(nb):
                        for i in range(1, min(k + 1, LAG - 1) + 1):
                            if k + 1 - i >= 1:
                                add(("z", b, k + 1, i), self._zs[b, k + 1, i] - self._zs[b, k, i - 1], 0.0, 0.0)
            n0 = G.n
            if k >= 1:                                             # path constraints of stage k
                for b in range(nb):
                    gi.d90[b, k - 1] = add(("d90", b, k, 0), (self.y_var[b][k][I_D90] - self.par.d90_max)
                                           / EPS_SCALE_M - self.e_var[b][k], -np.inf, 0.0)[0]
            ng.append(G.n - n0)
        self.stages = (self._nx, self._nu, ng)

    # ------------------------------------------------------------------------------------------
    def _shift(self, keys: List[Key]) -> np.ndarray:
        """Warm start: entry i takes the previous solution's entry of the same kind one stage later
        ((kind, b, k, i, c) <- (kind, b, k + 1, i, c); u_0's entries take the middle branch's
        u_1); an entry without a successor keeps its own."""
        where = {key: n for n, key in enumerate(keys)}
        mid = self.n_branches // 2
        src = np.arange(len(keys))
        for n, key in enumerate(keys):
            *head, b, k, i, c = key
            nxt = tuple(head) + (mid if b == -1 else b, k + 1, i, c)
            src[n] = where.get(nxt, n)
        return src


# ----------------------------------------------------------------------------------------------
# what a structure-exploiting QP solver costs on this chain
# ----------------------------------------------------------------------------------------------
def chain_qp(stages, seed: int = 0) -> dict:
    """A strictly convex QP with the chain's stage dimensions (nx, nu, ng per stage; the terminal
    stage's controls dropped, as hpipm's OCP form has none): dense random A_k, B_k (gap closing
    x_{k+1} = A_k x_k + B_k u_k + c), positive definite stage Hessians, controls in [-1, 1], ng_k
    rows C_k x_k + D_k u_k <= 5.  A Riccati-based solver's cost depends on these dimensions only,
    not on the numbers (the real Hessians are indefinite: an RTI variant would need a convexified
    one as well).  Returns the conic's inputs and the structure options."""
    nx, nu, ng = list(stages[0]), list(stages[1][:-1]) + [0], list(stages[2])
    N = len(nx) - 1
    rng = np.random.default_rng(seed)
    sizes = [nx[k] + nu[k] for k in range(N + 1)]
    off = np.concatenate([[0], np.cumsum(sizes)])
    nv = int(off[-1])
    H = np.zeros((nv, nv))
    lbx, ubx = np.full(nv, -np.inf), np.full(nv, np.inf)
    rows, lba, uba = [], [], []
    for k in range(N + 1):
        o, n = int(off[k]), sizes[k]
        M = rng.normal(size=(n, n))
        H[o:o + n, o:o + n] = M @ M.T / max(n, 1) + np.eye(n)
        lbx[o + nx[k]:o + n], ubx[o + nx[k]:o + n] = -1.0, 1.0
        if k < N:
            r = np.zeros((nx[k + 1], nv))
            r[:, o:o + n] = -rng.normal(size=(nx[k + 1], n)) * 0.3 / np.sqrt(max(n, 1))
            r[:, o + n:o + n + nx[k + 1]] = np.eye(nx[k + 1])
            rows.append(r)
            lba += [0.1] * nx[k + 1]
            uba += [0.1] * nx[k + 1]
        if ng[k]:
            r = np.zeros((ng[k], nv))
            r[:, o:o + n] = rng.normal(size=(ng[k], n))
            rows.append(r)
            lba += [-np.inf] * ng[k]
            uba += [5.0] * ng[k]
    A = ca.sparsify(ca.DM(np.vstack(rows)))
    Hs = ca.sparsify(ca.DM(H))
    args = {"h": Hs, "g": rng.normal(size=nv), "a": A, "lba": lba, "uba": uba, "lbx": lbx, "ubx": ubx}
    return {"args": args, "structure": {"N": N, "nx": nx, "nu": nu, "ng": ng}}


def qp_probe(stages, repeats: int = 3, iter_max: int = 200) -> dict:
    """hpipm (CasADi's conic with the OCP structure) and Ipopt + MUMPS on :func:`chain_qp` of
    ``stages``, one after the other: name -> CPU ms (min over ``repeats``), cost, iterations, status."""
    import time
    qp = chain_qp(stages)
    sp = {"h": qp["args"]["h"].sparsity(), "a": qp["args"]["a"].sparsity()}
    solvers = {"hpipm": ca.conic("hpipm", "hpipm", sp, {**qp["structure"], "error_on_fail": False,
                                                        "hpipm": {"iter_max": int(iter_max)}}),
               "ipopt": ca.conic("ipopt", "nlpsol", sp, {"nlpsol": "ipopt", "error_on_fail": False, "nlpsol_options": {
                   "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}})}
    out = {}
    for name, S in solvers.items():
        best, cost = np.inf, np.nan
        for _ in range(repeats):
            t0 = time.process_time()
            r = S(**qp["args"])
            best = min(best, time.process_time() - t0)
            cost = float(r["cost"])
        st = S.stats()
        out[name] = {"cpu_ms": best * 1e3, "cost": cost, "iterations": int(st.get("iter_count", -1)),
                     "status": str(st.get("return_status", ""))}
    out["variables"] = qp["args"]["h"].size1()
    return out


# ----------------------------------------------------------------------------------------------
# the tree's own NLP in stage order (a permutation, no copies)
# ----------------------------------------------------------------------------------------------
def stage_order(tr: Transcription):
    """Permutations (of the variables, of the constraints) that put the tree's NLP in stage order:
    u_0, then per step j = 1..N the branches' ys_{b,j}, z_{b,j}, e_{b,j}; the model rows of step j
    - 1 and the d90 rows of step j.  ``x_new = x[px]``, ``g_new = g[pg]``."""
    xi, gi = tr.xi, tr.gi
    px = list(xi.z[0, 0])
    pg = []
    for j in range(1, tr.horizon + 1):
        for b in range(tr.n_branches):
            px += list(xi.y[b, j - 1])
            if j < tr.horizon:
                px += list(xi.z[b, j])
            px.append(int(xi.e[b, j - 1]))
            pg += list(gi.dyn[b, j - 1])
            pg.append(int(gi.d90[b, j - 1]))
    px, pg = np.array(px, dtype=int), np.array(pg, dtype=int)
    if sorted(px) != list(range(tr.n_x)) or sorted(pg) != list(range(tr.n_g)):
        raise ValueError("stage_order: multiple shooting only (every variable and row once)")
    return px, pg


def permuted_solver(mpc, px: np.ndarray, pg: np.ndarray):
    """The default solver's NLP, derivatives and options with the variables and constraints
    permuted (``px``, ``pg``): Ipopt + MUMPS on the same problem in another order."""
    tr = mpc.transcription
    x, p = tr.nlp["x"], tr.nlp["p"]
    xs = ca.MX.sym("xs", tr.n_x)
    inv = np.argsort(px)
    xo = xs[[int(v) for v in inv]]
    fg = ca.Function("fg", [x, p], [tr.nlp["f"], tr.nlp["g"]])
    f, g = fg(xo, p)
    nlp = {"x": xs, "p": p, "f": f, "g": g[[int(v) for v in pg]]}
    opts = mpc._solver_options()
    if mpc._custom:
        lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", tr.n_g)
        J = mpc._custom["jac_g"](xo, p)[1]
        rows, cols = [int(v) for v in pg], [int(v) for v in px]
        opts["jac_g"] = ca.Function("nlp_jac_g", [xs, p], [nlp["g"], J[rows, cols]], ["x", "p"], ["g", "jac_g_x"])
        lgo = ca.MX.zeros(tr.n_g)
        lgo[[int(v) for v in pg]] = lg
        H = mpc._custom["hess_lag"](xo, p, lf, lgo)
        Hf = H + H.T - ca.diag(ca.diag(H))
        opts["hess_lag"] = ca.Function("nlp_hess_l", [xs, p, lf, lg], [ca.triu(Hf[cols, cols])],
                                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    return ca.nlpsol("sfc_mpc_stage_order", "ipopt", nlp, opts)
