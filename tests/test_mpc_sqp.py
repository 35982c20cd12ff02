"""The condensed SQP (sfc_mpc_node.mpc.sqp): its model arrays, kernels, derivatives, QP, and its
optimum against Ipopt's on the same NLP -- including the paths the benchmark states do not reach
(the d90 slack active, flows at their bounds, an indefinite reduced Hessian, non-convergence and
the Ipopt fallback)."""
from __future__ import annotations

import numpy as np
import pytest
from sfc_bench.mpc import closed_loop_states, load_model

from sfc_contract.narx import NarxState
from sfc_mpc_node.mpc import MpcConfig, MpcController, MultiStageMpc, SqpMpc, build_mpc
from sfc_mpc_node.mpc import sqp_kernels as K
from sfc_mpc_node.mpc.qp import box_qp, box_qp_np, solve_soft_box_qp
from sfc_mpc_node.mpc.transcription import I_D90

J_TOL = 1e-6        # the reference criterion (scripts/mpc_reference.py)
U_TOL = 1e-6


def _window(cfg):
    lo, hi = cfg.bounds()
    return np.array(hi) - np.array(lo)


@pytest.fixture(scope="module")
def artifacts():
    return {k: load_model(k)[0] for k in ("nn", "cqr", "bll")}


def _states(art, n, cfg=None):
    ref = MultiStageMpc.from_artifact(art, (cfg or MpcConfig()).replace(solver="ipopt", deadline_s=0))
    states, sols, _ = closed_loop_states(art, ref, n)
    return states, sols


# ---- model arrays and kernels ------------------------------------------------------------------
@pytest.mark.parametrize("kind,extra", [("nn", {}), ("cqr", {}), ("bll", {}),
                                        ("cqr", {"branch_continuation": "branch"}),
                                        ("cqr", {"uncertain_outputs": "all"}),
                                        ("bll", {"branch_continuation": "branch", "uncertain_outputs": "all"})])
def test_rollout_is_the_casadi_trees(artifacts, kind, extra):
    """The padded arrays predict what the CasADi scenario tree predicts, for every tree option."""
    art = artifacts[kind]
    cfg = MpcConfig(horizon=8, **extra)
    sq, ref = SqpMpc.from_artifact(art, cfg), MultiStageMpc.from_artifact(art, cfg.replace(solver="ipopt"))
    rng = np.random.default_rng(3)
    st = NarxState(y_history=np.tile(art.y_mean, (4, 1)), u_history=np.tile(
        np.concatenate([sq.u_lo + 0.4 * sq.u_rng, [0.01]]), (4, 1)), w_cryst=0.004)
    plan = rng.uniform(0, 1, (sq.n_branches, 8, 3))
    plan[:, 0] = plan[0, 0]
    p = sq.param_vector(st)
    np.testing.assert_allclose(sq.rollout(plan, p), ref.rollout(plan, p), rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("kind", ["cqr", "bll"])
def test_compiled_kernels_equal_the_numpy_ones(artifacts, kind):
    """The loops numba compiles and the numpy versions give the same rollout, sensitivities and
    Hessian (numba is what runs when installed: both paths are checked here)."""
    art = artifacts[kind]
    cfg = MpcConfig(horizon=6, branch_continuation="branch")
    sq = SqpMpc.from_artifact(art, cfg)
    rng = np.random.default_rng(5)
    st = NarxState(y_history=np.tile(art.y_mean, (4, 1)), u_history=np.tile(
        np.concatenate([sq.u_lo + 0.5 * sq.u_rng, [0.01]]), (4, 1)), w_cryst=0.003)
    z = np.ascontiguousarray(rng.uniform(0, 1, (sq.n_branches, 6, 3)))
    p = sq.param_vector(st)
    T = sq.T
    direct = rng.normal(size=(sq.n_branches, 7, 6))
    outs = []
    padded = np.zeros((sq.n_branches, 6, T.nh, sq.nv))
    for fwd, hes, dh in ((K.forward, K.hessian, sq._Dh), (K.forward_np, K.hessian_np, padded)):
        bufs = [np.zeros_like(b) for b in (sq._Y, sq._S, dh, sq._Jy, sq._S1, sq._S2, sq._PHI, sq._SQ)]
        assert fwd(z, p[:24].reshape(4, 6).copy(), p[24:36].reshape(3, 4).copy(), float(p[36]), sq.u_lo,
                   sq.u_rng, T.A, T.c, T.act, T.W, T.bo, T.sq_n, T.sq_out, T.sq_kappa, T.sq_e2, T.sq_C, T.spec_of,
                   T.width, sq._doff, sq.Ay, sq.Au, True, *bufs)
        Y, S, Dh, Jy, S1, S2, PHI, SQ = bufs
        H = np.zeros((sq.n_branches, sq.nv, sq.nv))
        hes(direct, np.full(sq.n_branches, 3.0), 4, T.W, T.sq_n, T.sq_out, T.sq_kappa, T.sq_C, T.spec_of, T.width,
            sq._doff, sq.Ay, S, Dh, Jy, S2, PHI, SQ, S1, H)
        outs.append((Y, S, H))
    for a, b in zip(*outs):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * max(1.0, np.max(np.abs(b))))


@pytest.mark.parametrize("kind,objective", [("cqr", "economic"), ("bll", "tracking"), ("nn", "tracking")])
def test_gradient_and_hessian_match_finite_differences(artifacts, kind, objective):
    """The gradient of F, the Jacobian of c and the reduced Hessian of F + lam' c against central
    differences of the rollout."""
    art = artifacts[kind]
    cfg = MpcConfig(horizon=5, objective=objective, branch_continuation="branch")
    sq = SqpMpc.from_artifact(art, cfg)
    rng = np.random.default_rng(11)
    st = NarxState(y_history=np.tile(art.y_mean, (4, 1)), u_history=np.tile(
        np.concatenate([sq.u_lo + 0.5 * sq.u_rng, [0.01]]), (4, 1)), w_cryst=0.002)
    p = sq.param_vector(st)
    v = rng.uniform(0.2, 0.8, sq.n)
    lam = rng.uniform(0, 50, (sq.n_branches, 5))

    def lagrangian_grad(x):
        z = sq._to_local(x)
        assert sq._forward(z, p, sens=True)
        g, Jc, H = sq._linearise(z, p, lam)
        return g + Jc.T @ lam.ravel(), g, Jc, H

    def objective_and_c(x):
        z = sq._to_local(x)
        assert sq._forward(z, p, sens=False)
        sq_pen = sq.cfg.slack_penalty * 1e-5
        merit, c = sq._merit(z, p)
        return merit - sq_pen * np.sum(np.maximum(c, 0)), c.ravel()

    gl, g, Jc, H = lagrangian_grad(v)
    h = 1e-6
    G_fd, J_fd, H_fd = np.zeros(sq.n), np.zeros((sq.n_branches * 5, sq.n)), np.zeros((sq.n, sq.n))
    for i in range(sq.n):
        e = np.zeros(sq.n)
        e[i] = h
        fp, cp = objective_and_c(v + e)
        fm, cm = objective_and_c(v - e)
        G_fd[i] = (fp - fm) / (2 * h)
        J_fd[:, i] = (cp - cm) / (2 * h)
        H_fd[:, i] = (lagrangian_grad(v + e)[0] - lagrangian_grad(v - e)[0]) / (2 * h)
    np.testing.assert_allclose(g, G_fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(G_fd)))
    np.testing.assert_allclose(Jc, J_fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(J_fd)))
    np.testing.assert_allclose(H, H_fd, rtol=1e-4, atol=1e-5 * np.max(np.abs(H_fd)))
    assert np.allclose(H, H.T)


# ---- the QP ----------------------------------------------------------------------------------
def _reference_qp(H, g, A, b, pen, lo, hi):
    import casadi as ca
    n, m = g.size, b.size
    d, s = ca.MX.sym("d", n), ca.MX.sym("s", m)
    f = 0.5 * ca.mtimes([d.T, ca.DM(H), d]) + ca.dot(ca.DM(g), d) + ca.dot(ca.DM(pen), s)
    S = ca.nlpsol("qp", "ipopt", {"x": ca.vertcat(d, s), "f": f, "g": ca.mtimes(ca.DM(A), d) - ca.DM(b) - s},
                  {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-12, "ipopt.bound_relax_factor": 0.0})
    r = S(lbx=np.concatenate([lo, np.zeros(m)]), ubx=np.concatenate([hi, np.full(m, np.inf)]), ubg=0)
    return np.asarray(r["x"][:n]).ravel()


@pytest.mark.parametrize("seed", range(8))
def test_qp_matches_ipopt_on_random_qps_of_this_structure(seed):
    """Random QPs shaped like the SQP's (a dense PD Hessian, soft rows with boxed multipliers, a flow
    box that the unconstrained step leaves): the dual active-set step is Ipopt's, and its KKT holds."""
    rng = np.random.default_rng(seed)
    n, m = 36, 12
    Q = rng.normal(size=(n, n))
    H = Q @ Q.T + 0.5 * np.eye(n)
    g = rng.normal(size=n) * 8
    A, b = rng.normal(size=(m, n)), rng.normal(size=m)
    pen = np.full(m, 4.0)
    lo, hi = -rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    res = solve_soft_box_qp(np.linalg.cholesky(H), g, A, b, pen, lo, hi)
    assert res.ok
    ref = _reference_qp(H, g, A, b, pen, lo, hi)
    np.testing.assert_allclose(res.d, ref, atol=1e-6)
    assert np.all(res.d >= lo) and np.all(res.d <= hi)
    assert np.all((res.lam_soft >= 0) & (res.lam_soft <= pen + 1e-12))
    # stationarity: H d + g + A' lam + lam_bound = 0
    np.testing.assert_allclose(H @ res.d + g + A.T @ res.lam_soft + res.lam_bound, 0.0, atol=1e-7)
    # the bounds are active where their multipliers are
    up, dn = res.lam_bound > 1e-9, res.lam_bound < -1e-9
    assert np.allclose(res.d[up], hi[up]) and np.allclose(res.d[dn], lo[dn])
    assert up.any() or dn.any()


@pytest.mark.parametrize("solver", [box_qp, box_qp_np])
def test_box_qp_warm_start_gives_the_same_solution(solver):
    """Both box QPs (compiled, numpy) reach the same multipliers, and from them at once."""
    rng = np.random.default_rng(0)
    P = rng.normal(size=(20, 30))
    M, r = P.T @ P, rng.normal(size=30)
    ub = np.where(np.arange(30) < 15, 2.0, np.inf)
    cold, it_cold, ok = solver(M, r, ub, np.zeros(30))
    warm, it_warm, ok2 = solver(M, r, ub, cold)
    assert ok and ok2 and it_warm <= 2
    np.testing.assert_allclose(warm, cold, atol=1e-10)
    np.testing.assert_allclose(cold, box_qp_np(M, r, ub, np.zeros(30))[0], atol=1e-9)


# ---- same optimum as Ipopt -------------------------------------------------------------------
@pytest.mark.parametrize("kind,objective", [("nn", "economic"), ("cqr", "economic"), ("bll", "economic"),
                                            ("cqr", "tracking")])
def test_same_optimum_as_ipopt_along_the_closed_loop(artifacts, kind, objective):
    """Warm-started along the benchmark's closed-loop states as the controller is: the optimum of
    every state is Ipopt's (scripts/mpc_reference.py check does all 20 x 3 x 2)."""
    art = artifacts[kind]
    cfg = MpcConfig(objective=objective, deadline_s=0)
    states, refs = _states(art, 8, cfg)
    sq = build_mpc(art, cfg)
    assert isinstance(sq, SqpMpc)
    win = _window(cfg)
    for st, ref in zip(states, refs):
        sol = sq.solve(st)
        assert sol.success and sol.solver_used == "sqp", (st.step, sol.status)
        assert abs(sol.cost - ref.cost) / max(1.0, abs(ref.cost)) <= J_TOL, st.step
        assert np.max(np.abs(sol.u0 - ref.u0) / win) <= U_TOL, st.step


def _hard_state(art, sq, q_frac, w):
    u = np.concatenate([sq.u_lo + q_frac * sq.u_rng, [w]])
    from sfc_bench.mpc import steady_state
    return NarxState(y_history=steady_state(art, u), u_history=np.tile(u, (4, 1)), w_cryst=w)


def test_slack_active_and_flows_at_bounds(artifacts):
    """A d90 limit no input can meet (the elastic L1 branch: multipliers at the penalty) and flows
    pinned at their bounds (a large PM reward): the optimum is Ipopt's, and the paths were taken."""
    art = artifacts["cqr"]
    cfg = MpcConfig(horizon=10, deadline_s=0)
    sq = SqpMpc.from_artifact(art, cfg)
    ref = MultiStageMpc.from_artifact(art, cfg.replace(solver="ipopt"))
    st = _hard_state(art, sq, 0.5, 0.001)
    d90 = float(st.y_history[0, I_D90])
    win = _window(cfg)
    for kw in ({"d90_max_m": d90 - 60e-6}, {"weights": {"gamma_mpm": 1e6}}):
        a, b = sq.solve(st, warm=False, **kw), ref.solve(st, warm=False, **kw)
        assert a.success and b.success and a.solver_used == "sqp"
        assert abs(a.cost - b.cost) / max(1.0, abs(b.cost)) <= J_TOL, kw
        assert np.max(np.abs(a.u0 - b.u0) / win) <= 1e-5, kw
        if "d90_max_m" in kw:
            assert np.max(a.eps_m) > 1e-6                       # the bound is violated at the optimum
            pen = cfg.slack_penalty * 1e-5
            assert np.any(np.isclose(a.sqp_lam, pen))          # ... with multipliers at the penalty
        else:
            assert np.sum(np.isclose(a.u_plan[:, :, 0], cfg.q_pm_max_m3s)) >= 10   # Q_PM at its upper bound
            assert np.any(a.sqp_bounds > 0)


def test_indefinite_reduced_hessian_is_convexified_and_converges(artifacts):
    """Tracking far from the target: the reduced Hessian is indefinite (its block of the free flows
    is not); the convexification acts, the SQP converges to Ipopt's optimum."""
    art = artifacts["cqr"]
    cfg = MpcConfig(objective="tracking", deadline_s=0)
    states, refs = _states(art, 2, cfg)
    sq = SqpMpc.from_artifact(art, cfg)
    sol = sq.solve(states[0])
    assert sol.success and sol.solver_used == "sqp"
    assert sol.stats["convexified_bounds"] + sol.stats["convexified_shift"] >= 1
    z = np.ascontiguousarray(sq.scale_u(sol.u_plan))
    p = sq.param_vector(states[0])
    sq._forward(z, p, sens=True)
    _, _, H = sq._linearise(z, p, sol.sqp_lam)
    assert np.linalg.eigvalsh(H)[0] < 0
    assert abs(sol.cost - refs[0].cost) / max(1.0, abs(refs[0].cost)) <= J_TOL


def test_non_convergence_falls_back_to_ipopt_and_says_so(artifacts):
    """One SQP iteration is not enough from a cold start: the same step is solved by Ipopt, the
    solution and the controller's decision name it; the next step's SQP warm-starts from it."""
    art = artifacts["cqr"]
    cfg = MpcConfig(sqp_max_iter=1, deadline_s=0)
    states, refs = _states(art, 2, cfg)
    sq = SqpMpc.from_artifact(art, cfg)
    ctrl = MpcController(sq)
    dec = ctrl.step(states[0])
    assert dec.source == "mpc" and dec.success and dec.solver_used == "ipopt"
    assert sq.n_fallbacks == 1
    assert abs(dec.cost - refs[0].cost) / max(1.0, abs(refs[0].cost)) <= J_TOL
    sq.cfg.sqp_max_iter = 30
    dec2 = ctrl.step(states[1])
    assert dec2.success and dec2.solver_used == "sqp"


def test_build_mpc_picks_the_solver(artifacts):
    art = artifacts["nn"]
    assert isinstance(build_mpc(art, MpcConfig(horizon=4)), SqpMpc)
    m = build_mpc(art, MpcConfig(horizon=4, solver="ipopt"))
    assert isinstance(m, MultiStageMpc) and m.cfg.solver == "ipopt"
    assert MultiStageMpc.from_artifact(art, MpcConfig(horizon=4)).cfg.solver == "ipopt"   # the reference
