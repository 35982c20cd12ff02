"""The same multi-stage problem set up with do-mpc's public API (for the benchmark only).

How our scenario tree maps onto do-mpc's (``n_robust = 1``):

* do-mpc branches on *uncertain parameters*; we branch on *which prediction* (upper / nominal /
  lower) the surrogate gives.  One uncertain parameter ``b`` with values (+1, 0, -1) selects it
  exactly: CQR  y+ = mean + gate * mask * (b(b+1)/2 (upper - mean) + b(b-1)/2 (lower - mean));
  BLL  y+ = mean + gate * mask * b * m * std;  NN: b has the single value 0 (no branching).
* do-mpc keeps a branch's parameter value after the robust horizon; our branches continue with
  the nominal model.  A time-varying parameter ``gate`` (1 at stage 0, 0 afterwards) switches the
  uncertainty off after the first step, which reproduces "branch once, then nominal" exactly
  (``branch_continuation="branch"``: gate = 1 on every stage).
* The model state is the NARX history (36 states: y_k..y_{k-3} and u_{k-1}..u_{k-3}); the
  inputs are the three flows, scaled to [0, 1] of the operating window exactly as in ours, and the
  outputs use the same offset/scale, so both solvers see identically scaled variables.
* do-mpc evaluates nonlinear constraints on x_k at stages 0..N-1; ours bounds d90 at steps 1..N.
  The soft constraint here is the 2-vector [c1_k * (d90(x_k) - d90_max), c2_k * (d90(f(x_k, u_k))
  - d90_max)] / 1e-5 m with tvp gates c1 = 1 for k >= 1 and c2 = 1 for k = N-1 only, so each
  scenario's d90 at steps 1..N carries exactly one slack with penalty 1e7 * 1e-5 per unit --
  the same L1 penalty (per scenario, not weighted) as ours.
* Stage cost, terminal cost and move penalties: do-mpc weights every scenario 1/3 at every stage
  (stage 0 counted once per branch), i.e. the equal branch weights of ours.  The move penalty
  uses ``set_rterm`` on the scaled inputs with factors r * (rho * range)^2.

Both problems therefore have the same optimum; ``bench.py`` checks it per state.
"""
from __future__ import annotations

import time
import warnings
from typing import Dict, Optional

import casadi as ca
import numpy as np

from sfc_contract.narx import LAG, N_U, N_Y, SAMPLE_TIME_S, NarxState
from sfc_mpc_node.mpc.config import MpcConfig
from sfc_mpc_node.mpc.problem import EPS_SCALE_M, I_D50, I_D90
from sfc_mpc_node.mpc.scenarios import uncertainty_mask


def _quiet_import():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc  # noqa: F401
    return do_mpc


class DoMpcReference:
    """do-mpc 5 multi-stage MPC of the same problem as MultiStageMpc (same surrogate functions,
    scaling, horizon, weights)."""

    def __init__(self, fns: Dict[str, ca.Function], kind: str, cfg: MpcConfig, m_value: float,
                 y_off: np.ndarray, y_sc: np.ndarray, ipopt_opts: Optional[dict] = None):
        if cfg.objective != "economic":
            raise ValueError(f"DoMpcReference: only the economic objective, not {cfg.objective!r}")
        do_mpc = _quiet_import()
        self.cfg, self.kind = cfg, kind
        N = cfg.horizon
        lo, hi = cfg.bounds()
        self.u_lo, self.u_rng = np.asarray(lo), np.asarray(hi) - np.asarray(lo)
        self.y_off, self.y_sc = np.asarray(y_off), np.asarray(y_sc)
        model = do_mpc.model.Model("discrete", "SX")
        ys = [model.set_variable("_x", f"ys{i}", shape=(N_Y, 1)) for i in range(LAG)]
        uh = [model.set_variable("_x", f"uh{i}", shape=(N_U, 1)) for i in range(LAG - 1)]
        z = model.set_variable("_u", "z", shape=(3, 1))
        gate = model.set_variable("_tvp", "gate")
        c1 = model.set_variable("_tvp", "c1")
        c2 = model.set_variable("_tvp", "c2")
        w = model.set_variable("_tvp", "w_cryst")
        branching = kind in ("cqr", "bll") and cfg.robust_horizon >= 1
        b = model.set_variable("_p", "b")
        y_off_c, y_sc_c = ca.DM(self.y_off), ca.DM(self.y_sc)
        u_lo, u_rng = ca.DM(self.u_lo), ca.DM(self.u_rng)

        def y_si(v):
            return y_off_c + y_sc_c * v

        def u_si(v):           # history entries are stored as [z (3), w]
            return ca.vertcat(u_lo + u_rng * v[:3], v[3])

        u_k = ca.vertcat(u_lo + u_rng * z, w)
        reg = ca.vertcat(*[y_si(v) for v in ys], u_k, *[u_si(v) for v in uh])
        mean = fns["mean"](reg)
        mask = uncertainty_mask(cfg)
        if not branching:
            y_next = mean
        elif kind == "cqr":
            up, lo_ = fns["upper"](reg), fns["lower"](reg)
            y_next = mean + gate * mask * (b * (b + 1) / 2 * (up - mean)
                                           + b * (b - 1) / 2 * (lo_ - mean))
        else:
            y_next = mean + gate * mask * b * m_value * fns["std"](reg)
        ys_next = (y_next - y_off_c) / y_sc_c
        model.set_rhs("ys0", ys_next)
        for i in range(1, LAG):
            model.set_rhs(f"ys{i}", ys[i - 1])
        model.set_rhs("uh0", ca.vertcat(z, w))
        for i in range(1, LAG - 1):
            model.set_rhs(f"uh{i}", uh[i - 1])
        d50 = y_si(ys[0])[I_D50]
        q = u_lo + u_rng * z
        econ = (-cfg.gamma_d50 * d50 - cfg.gamma_mpm * cfg.rho_pm_kgm3 * q[0]
                + cfg.gamma_mtm * cfg.rho_tm_kgm3 * q[1])
        model.set_expression("econ", econ)
        model.set_expression("d90_cons", ca.vertcat(
            c1 * (y_si(ys[0])[I_D90] - cfg.d90_max_m) / EPS_SCALE_M,
            c2 * (y_next[I_D90] - cfg.d90_max_m) / EPS_SCALE_M))
        model.setup()
        self.model = model

        mpc = do_mpc.controller.MPC(model)
        nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0,
                       "ipopt.tol": cfg.tol, "ipopt.acceptable_tol": cfg.acceptable_tol,
                       "ipopt.max_iter": int(cfg.max_iter)}
        nlpsol_opts.update(ipopt_opts or {})
        mpc.settings.n_horizon = N
        mpc.settings.n_robust = 1 if branching else 0
        mpc.settings.t_step = SAMPLE_TIME_S
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = nlpsol_opts
        mpc.set_objective(lterm=model.aux["econ"], mterm=-cfg.gamma_d50 * y_si(ys[0])[I_D50])
        mpc.set_rterm(z=np.array([cfg.r_mpm * (cfg.rho_pm_kgm3 * self.u_rng[0]) ** 2,
                                  cfg.r_mtm * (cfg.rho_tm_kgm3 * self.u_rng[1]) ** 2,
                                  cfg.r_qair * self.u_rng[2] ** 2]))
        mpc.bounds["lower", "_u", "z"] = np.zeros(3)
        mpc.bounds["upper", "_u", "z"] = np.ones(3)
        mpc.set_nl_cons("d90", model.aux["d90_cons"], ub=0.0, soft_constraint=True,
                        penalty_term_cons=cfg.slack_penalty * EPS_SCALE_M)
        mpc.set_uncertainty_values(b=np.array([1.0, 0.0, -1.0]) if branching else np.array([0.0]))
        self._w = 0.0
        tvp = mpc.get_tvp_template()
        cont_gate = 1.0 if cfg.branch_continuation == "branch" else 0.0

        def tvp_fun(t_now):
            for k in range(N + 1):
                tvp["_tvp", k, "gate"] = 1.0 if k == 0 else cont_gate
                tvp["_tvp", k, "c1"] = 1.0 if k >= 1 else 0.0
                tvp["_tvp", k, "c2"] = 1.0 if k == N - 1 else 0.0
                tvp["_tvp", k, "w_cryst"] = self._w
            return tvp

        mpc.set_tvp_fun(tvp_fun)
        t0 = time.perf_counter()
        mpc.setup()
        self.setup_time_s = time.perf_counter() - t0
        self.mpc = mpc
        self.n_branches = 3 if branching else 1
        self._initialised = False

    # ------------------------------------------------------------------------------------------
    def state_vector(self, st: NarxState) -> np.ndarray:
        ys = ((st.y_history - self.y_off) / self.y_sc).reshape(-1)
        uh = st.u_history[:LAG - 1].copy()
        uh[:, :3] = (uh[:, :3] - self.u_lo) / self.u_rng
        return np.concatenate([ys, uh.reshape(-1)])

    def solve(self, st: NarxState):
        """make_step from this state; returns (z0 scaled, plan (nb, N, 3) scaled, wall s, stats)."""
        x0 = self.state_vector(st)
        self._w = float(st.w_cryst)
        z_prev = (st.u_history[0, :3] - self.u_lo) / self.u_rng
        if not self._initialised:
            self.mpc.x0 = x0
            self.mpc.u0 = z_prev
            self.mpc.set_initial_guess()
            self._initialised = True
        self.mpc.u0 = z_prev
        t0 = time.perf_counter()
        u0 = self.mpc.make_step(x0)
        wall = time.perf_counter() - t0
        stats = dict(self.mpc.solver_stats)
        N, nb = self.cfg.horizon, self.n_branches
        plan = np.zeros((nb, N, 3))
        for s in range(nb):
            for k in range(N):
                plan[s, k] = np.asarray(self.mpc.opt_x_num["_u", k, s if k > 0 else 0]).ravel()
        return np.asarray(u0).ravel(), plan, wall, stats
