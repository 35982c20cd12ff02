"""The multi-stage MPC as one NLP: parameters, variables, constraints, objective (CasADi MX).

For branch b at step j the regressor is

    x_{b,j} = [y_{b,j}, y_{b,j-1}, y_{b,j-2}, y_{b,j-3}, u_{b,j}, u_{b,j-1}, u_{b,j-2}, u_{b,j-3}]

where indices <= 0 of y and < 0 of u come from the measured history (paper, eq. s_NARX,k+2), and
the model of (b, j) predicts y_{b,j+1} (:mod:`.scenarios`). u_0 is shared by all branches
(non-anticipativity).

Variables (scaled, all O(1)), in stage order z_0, then per branch and step j = 1..N: the flows
z_{b,j} (j < N) in [0, 1] of the operating window, [the lifted pre-activations of step j-1], [the
outputs ys_{b,j} = (y - offset) / scale], the slack e_{b,j} = eps / 1e-5 m >= 0. Everything that
changes between solves is a parameter (:class:`Parameters`), so the NLP is built once.

Transcriptions (``shooting``): ``multiple`` -- the outputs of every (branch, step) are variables
with the model as equality constraint; ``lifted`` -- also the first-layer pre-activations h, with
linear lifting constraints h = A x + c; ``single`` -- inputs and slacks only, the outputs are the
rollout's expressions.

Cost (weights and units in :mod:`.config`): per branch, weight 1/n_branches, the economic stage
cost and the move penalties of steps 0..N-1 plus the terminal -gamma_d50 d50_{b,N}; per scenario
and step (not divided by the number of branches, as do-mpc's soft constraints) the L1 slack
penalty of the soft bound d90_{b,j} <= d90_max + eps_{b,j}, j = 1..N.  With
``objective="tracking"`` the d50 terms are gamma_track_d50 (d50_{b,j} - d50_target)^2 instead
(stage and terminal); the flow, move and slack terms are the same.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List

import casadi as ca
import numpy as np

from sfc_contract.narx import DECISION_NAMES, LAG, N_U, N_Y, OUTPUT_NAMES

from .config import MpcConfig
from .scenarios import ModelSpec, ScenarioTree

I_D50 = OUTPUT_NAMES.index("d50_m")
I_D90 = OUTPUT_NAMES.index("d90_m")
N_FLOW = len(DECISION_NAMES)
EPS_SCALE_M = 1e-5          # slack scaling: 1 unit = 10 um of d90 violation
E_INIT = 1e-5               # initial slack above the needed violation (scaled; ~ mu / penalty)
#: order of the weight parameters in the NLP parameter vector (the tracking objective's weight and
#: target at the end: parameters of every NLP, used by the tracking one only)
WEIGHT_NAMES = ("gamma_d50", "gamma_mpm", "gamma_mtm", "r_mpm", "r_mtm", "r_qair", "slack_penalty",
                "gamma_track_d50", "d50_target_m")


# ----------------------------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Parameters:
    """The NLP parameters p = [y_hist, u_hist, w_cryst, u_prev, d90_max, m, weights] (MX)."""

    y_hist: ca.MX        # y_k, ..., y_{k-3}
    u_hist: ca.MX        # u_{k-1}, ..., u_{k-3}
    w_cryst: ca.MX       # held over the horizon
    u_prev: ca.MX        # the last applied flows (move penalty of step 0)
    d90_max: ca.MX
    m: ca.MX             # BLL branch multiple
    weights: ca.MX       # WEIGHT_NAMES

    #: where u_prev and d90_max are in p
    U_PREV = slice(LAG * N_Y + (LAG - 1) * N_U + 1, LAG * N_Y + (LAG - 1) * N_U + 1 + N_FLOW)
    D90 = LAG * N_Y + (LAG - 1) * N_U + 1 + N_FLOW

    @classmethod
    def symbols(cls) -> "Parameters":
        return cls(ca.MX.sym("yh", LAG * N_Y), ca.MX.sym("uh", (LAG - 1) * N_U), ca.MX.sym("w_cryst"),
                   ca.MX.sym("u_prev", N_FLOW), ca.MX.sym("d90_max"), ca.MX.sym("m"),
                   ca.MX.sym("weights", len(WEIGHT_NAMES)))

    @property
    def vector(self) -> ca.MX:
        return ca.vertcat(self.y_hist, self.u_hist, self.w_cryst, self.u_prev, self.d90_max, self.m,
                          self.weights)

    def weight(self, name: str) -> ca.MX:
        return self.weights[WEIGHT_NAMES.index(name)]

    @staticmethod
    def pack(y_hist, u_hist, w_cryst, u_prev, d90_max, m, weights) -> np.ndarray:
        """The numeric p: y_hist (LAG, 6), u_hist (LAG-1, 4), weights in WEIGHT_NAMES order."""
        return np.concatenate([np.asarray(y_hist).reshape(-1), np.asarray(u_hist).reshape(-1), [w_cryst],
                               np.asarray(u_prev, dtype=float), [d90_max], [m], weights])


# ----------------------------------------------------------------------------------------------
# where the blocks are
# ----------------------------------------------------------------------------------------------
class _Vector:
    """A vector built block by block (symbols or expressions, their bounds, initial guesses);
    :meth:`add` returns the block's indices."""

    def __init__(self):
        self.parts: List = []
        self.init: List = []
        self.lb: List = []
        self.ub: List = []
        self.n = 0

    def add(self, expr, lb, ub, init=None) -> np.ndarray:
        k = expr.shape[0]
        self.parts.append(expr)
        if init is not None:
            self.init.append(init)
        self.lb.append(np.broadcast_to(lb, k))
        self.ub.append(np.broadcast_to(ub, k))
        idx = np.arange(self.n, self.n + k)
        self.n += k
        return idx


def _table(nb: int, N: int, size: int = 0) -> np.ndarray:
    """An index table (nb, N[, size]) of a kind of block, -1 where (b, j) has none."""
    return np.full((nb, N, size) if size else (nb, N), -1, dtype=int)


@dataclass
class VariableIndex:
    """Indices of the decision variables by kind; entry [b, j] belongs to step j of branch b."""

    z: np.ndarray                      # (nb, N, 3) scaled flows u_{b,j}; z[:, 0] is the shared u_0
    y: np.ndarray                      # (nb, N, 6) scaled outputs y_{b,j+1} (-1: single shooting)
    e: np.ndarray                      # (nb, N) slack of the d90 bound on y_{b,j+1}
    h: Dict[str, np.ndarray] = field(default_factory=dict)   # net -> (nb, N, nh), lifted shooting


@dataclass
class ConstraintIndex:
    """Indices of the constraints by kind; entry [b, j] belongs to step j of branch b."""

    dyn: np.ndarray                    # (nb, N, 6) model: y_{b,j+1} = f(x_{b,j}) (-1: single shooting)
    d90: np.ndarray                    # (nb, N) soft bound on d90 of y_{b,j+1}
    lift: Dict[str, np.ndarray] = field(default_factory=dict)  # net -> (nb, N, nh), lifted shooting


def shifted_source(n: int, tables, z: np.ndarray = None) -> np.ndarray:
    """Warm start: src[i] = the index in the previous solution whose value initialises entry i --
    the block of the same kind and branch one step later (the last step keeps its own entry);
    the shared u_0 takes the middle (nominal) branch's u_1."""
    src = np.arange(n)
    for t in tables:
        for j in range(t.shape[1] - 1):
            cur, nxt = t[:, j], t[:, j + 1]
            ok = (cur >= 0) & (nxt >= 0)
            src[cur[ok]] = nxt[ok]
    if z is not None and z.shape[1] > 1:
        src[z[0, 0]] = z[z.shape[0] // 2, 1]
    return src


@dataclass(frozen=True)
class NetworkCall:
    """One model evaluation in the constraints (multiple shooting): branch, step, model, its
    regressor (affine in the variables) and its first-layer pre-activations."""

    branch: int
    step: int
    spec: ModelSpec
    reg: ca.MX
    hs: tuple


# ----------------------------------------------------------------------------------------------
# the NLP
# ----------------------------------------------------------------------------------------------
def _regressor(Y: dict, U: dict, j: int):
    return ca.vertcat(*[Y[j - i] for i in range(LAG)], *[U[j - i] for i in range(LAG)])


class Transcription:
    """The NLP of a scenario tree (MX; the caller expands and creates the solver).

    ``nlp`` (x, p, f, g), bounds ``lbx ubx lbg ubg``, indices ``xi`` / ``gi``, functions
    ``rollout(zflat, p)`` (predicted outputs of a plan), ``init(zflat, p)`` (a consistent primal
    point), ``fg(x, p)``, ``econ0(x, p)`` (stage cost of u_0 without the moves), the ``calls`` of the network
    in the constraints, and the warm-start maps ``x_src`` / ``g_src``."""

    #: sign of the model rows: +1 f(x_{b,j}) - ys_{b,j+1} (here), -1 the chain's ys_{b,j+1} - f(x_{b,j})
    dyn_sign = 1.0

    def __init__(self, tree: ScenarioTree, cfg: MpcConfig, u_lo, u_rng, y_off, y_sc):
        self.tree, self.cfg = tree, cfg
        self.horizon, self.n_branches = N, nb = cfg.horizon, tree.n_branches
        self.par = par = Parameters.symbols()
        self.p = par.vector
        self.u_lo, self.u_rng = ca.DM(u_lo), ca.DM(u_rng)
        self.y_off, self.y_sc = ca.DM(y_off), ca.DM(y_sc)
        self.y_meas = [par.y_hist[i * N_Y:(i + 1) * N_Y] for i in range(LAG)]        # y_k, y_{k-1}, ...
        self.u_meas = [par.u_hist[i * N_U:(i + 1) * N_U] for i in range(LAG - 1)]    # u_{k-1}, ...
        # inputs (scaled to [0, 1]); u_0 shared by all branches
        z0 = ca.MX.sym("z0", N_FLOW)
        self.z = [[z0] + [ca.MX.sym(f"z_{b}_{j}", N_FLOW) for j in range(1, N)] for b in range(nb)]
        self.zflat = ca.vertcat(z0, *[self.z[b][j] for b in range(nb) for j in range(1, N)])
        self.u_phys = [[self.u_lo + self.u_rng * self.z[b][j] for j in range(N)] for b in range(nb)]
        self.u_narx = []
        for b in range(nb):
            U = {-1 - i: self.u_meas[i] for i in range(LAG - 1)}
            for j in range(N):
                U[j] = ca.vertcat(self.u_phys[b][j], par.w_cryst)   # NARX order q_pm, q_tm, q_air, w
            self.u_narx.append(U)
        y_roll, h_roll = self._rollout()
        self._variables(y_roll, h_roll)
        self._constraints()
        J, econ0 = self._objective()
        x, g = ca.vertcat(*self._x.parts), ca.vertcat(*self._g.parts)
        self.n_x, self.n_g = x.numel(), g.numel()
        self.init = ca.Function("init", [self.zflat, self.p], [ca.vertcat(*self._x.init)])
        self.lbx, self.ubx = np.concatenate(self._x.lb), np.concatenate(self._x.ub)
        self.lbg, self.ubg = np.concatenate(self._g.lb), np.concatenate(self._g.ub)
        self.nlp = {"x": x, "p": self.p, "f": J, "g": g}
        self.fg = ca.Function("fg", [x, self.p], [J, g])
        self.econ0 = ca.Function("econ0", [x, self.p], [econ0])
        xi, gi = self.xi, self.gi
        self.x_src = shifted_source(self.n_x, [xi.z[:, 1:], xi.y, xi.e, *xi.h.values()], z=xi.z)
        self.g_src = shifted_source(self.n_g, [gi.dyn, gi.d90, *gi.lift.values()])

    # ------------------------------------------------------------------------------------------
    def _measured_y(self) -> dict:
        return {-i: self.y_meas[i] for i in range(LAG)}

    def _rollout(self):
        """Single-shooting pass: the predictions from the inputs only (also the consistent initial
        guess of every lifted variable)."""
        tree, N = self.tree, self.horizon
        y_roll, h_roll = [], []
        for b in range(self.n_branches):
            Y, H = self._measured_y(), {}
            for j in range(N):
                sp = tree.spec(b, j)
                reg = _regressor(Y, self.u_narx[b], j)
                hs = [tree.lifts[n](reg) for n in sp.nets]
                H[j] = dict(zip(sp.nets, hs))
                Y[j + 1] = sp.tail(*hs, self.par.m)
            y_roll.append(Y)
            h_roll.append(H)
        self.rollout = ca.Function("rollout", [self.zflat, self.p], [ca.vertcat(
            *[ca.horzcat(*[y_roll[b][j] for j in range(1, N + 1)]) for b in range(self.n_branches)])])
        return y_roll, h_roll

    def _variables(self, y_roll, h_roll):
        """The decision vector in stage order, each block with its initial-guess expression."""
        tree, N, nb, shoot = self.tree, self.horizon, self.n_branches, self.cfg.shooting
        X = self._x = _Vector()
        self.xi = xi = VariableIndex(z=_table(nb, N, N_FLOW), y=_table(nb, N, N_Y), e=_table(nb, N))
        z0 = self.z[0][0]
        xi.z[:, 0] = X.add(z0, 0.0, 1.0, z0)
        self.y_var = [self._measured_y() for _ in range(nb)]     # y_{b,j} in SI (variables or rollout)
        self.h_var = [{} for _ in range(nb)]                    # lifted pre-activations of step j
        self.e_var = [{} for _ in range(nb)]
        for b in range(nb):
            for j in range(1, N + 1):
                if j < N:
                    xi.z[b, j] = X.add(self.z[b][j], 0.0, 1.0, self.z[b][j])
                if shoot == "lifted":
                    self.h_var[b][j - 1] = {}
                    for n in tree.spec(b, j - 1).nets:
                        h = ca.MX.sym(f"h_{b}_{j - 1}_{n}", tree.lifts[n].size)
                        xi.h.setdefault(n, _table(nb, N, tree.lifts[n].size))[b, j - 1] = X.add(
                            h, -np.inf, np.inf, h_roll[b][j - 1][n])
                        self.h_var[b][j - 1][n] = h
                if shoot in ("lifted", "multiple"):
                    ys = ca.MX.sym(f"y_{b}_{j}", N_Y)
                    xi.y[b, j - 1] = X.add(ys, -np.inf, np.inf, (y_roll[b][j] - self.y_off) / self.y_sc)
                    self.y_var[b][j] = self.y_off + self.y_sc * ys
                else:
                    self.y_var[b][j] = y_roll[b][j]
                e = ca.MX.sym(f"e_{b}_{j}")
                xi.e[b, j - 1] = X.add(
                    e, 0.0, np.inf,
                    ca.fmax(0.0, (y_roll[b][j][I_D90] - self.par.d90_max) / EPS_SCALE_M) + E_INIT)[0]
                self.e_var[b][j] = e

    def _constraints(self):
        """Per branch: the model of every step (with its lifting constraints), then the soft d90
        bounds of steps 1..N."""
        tree, N, nb, shoot = self.tree, self.horizon, self.n_branches, self.cfg.shooting
        G = self._g = _Vector()
        self.gi = gi = ConstraintIndex(dyn=_table(nb, N, N_Y), d90=_table(nb, N))
        self.calls: List[NetworkCall] = []
        Yv, y_off, y_sc = self.y_var, self.y_off, self.y_sc
        for b in range(nb):
            for j in range(N):
                if shoot == "single":
                    continue
                sp = tree.spec(b, j)
                reg = _regressor(Yv[b], self.u_narx[b], j)
                if shoot == "lifted":
                    hs = []
                    for n in sp.nets:
                        h = self.h_var[b][j][n]
                        gi.lift.setdefault(n, _table(nb, N, tree.lifts[n].size))[b, j] = G.add(
                            tree.lifts[n](reg) - h, 0.0, 0.0)
                        hs.append(h)
                else:
                    hs = [tree.lifts[n](reg) for n in sp.nets]
                    self.calls.append(NetworkCall(b, j, sp, reg, tuple(hs)))
                y_next = sp.tail(*hs, self.par.m)
                gi.dyn[b, j] = G.add((y_next - y_off) / y_sc - (Yv[b][j + 1] - y_off) / y_sc, 0.0, 0.0)
            for j in range(1, N + 1):
                gi.d90[b, j - 1] = G.add(
                    (Yv[b][j][I_D90] - self.par.d90_max) / EPS_SCALE_M - self.e_var[b][j], -np.inf, 0.0)[0]

    def _objective(self):
        """Equal branch weights on the economic (or tracking) and move terms, the slack penalty per
        scenario; also the stage cost of u_0 without the move terms (branch 0, step 0)."""
        cfg, par, N, nb = self.cfg, self.par, self.horizon, self.n_branches
        g_d50, g_mpm, g_mtm, r_mpm, r_mtm, r_qair, pen, g_trk, d50_ref = [
            par.weights[i] for i in range(len(WEIGHT_NAMES))]
        rho_pm, rho_tm = cfg.rho_pm_kgm3, cfg.rho_tm_kgm3
        tracking = cfg.objective == "tracking"
        wb = 1.0 / nb
        J = 0
        econ0 = None
        for b in range(nb):
            Y, Uphys = self.y_var[b], self.u_phys[b]
            Jb = 0
            for j in range(N):
                q = Uphys[j]
                dq = q - self.u_before(b, j)
                if tracking:
                    econ = g_trk * (Y[j][I_D50] - d50_ref) ** 2 - g_mpm * rho_pm * q[0] + g_mtm * rho_tm * q[1]
                else:
                    econ = -g_d50 * Y[j][I_D50] - g_mpm * rho_pm * q[0] + g_mtm * rho_tm * q[1]
                move = (r_mpm * (rho_pm * dq[0]) ** 2 + r_mtm * (rho_tm * dq[1]) ** 2
                        + r_qair * dq[2] ** 2)
                Jb = Jb + econ + move
                if j == 0 and b == 0:
                    econ0 = econ
            if tracking:
                J = J + wb * (Jb + g_trk * (Y[N][I_D50] - d50_ref) ** 2)
            else:
                J = J + wb * (Jb - g_d50 * Y[N][I_D50])
            for j in range(1, N + 1):
                J = J + pen * EPS_SCALE_M * self.e_var[b][j]
        return J, econ0

    def u_before(self, b: int, j: int):
        """The flows (SI) before step j of branch b, the move term's reference: u_prev for j = 0."""
        return self.par.u_prev if j == 0 else self.u_phys[b][j - 1]

    # ---- decision vector <-> plan ------------------------------------------------------------
    def plan_from_x(self, x: np.ndarray) -> np.ndarray:
        """The scaled flows (nb, N, 3) of a decision vector."""
        return np.asarray(x)[self.xi.z]

    def zflat_from_plan(self, plan: np.ndarray) -> np.ndarray:
        """The rollout's / init's input from a scaled plan (nb, N, 3): u_0, then u_{b,1..N-1}."""
        return np.concatenate([plan[0, 0]] + [plan[b, 1:].reshape(-1) for b in range(self.n_branches)])
