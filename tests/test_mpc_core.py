"""Multi-stage MPC core (sfc_mpc_node.mpc): bounds, d90 limit per scenario, adaptive back-off,
soft constraint, fallback, warm start.  Problems are built once per module (random artifacts)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support.artifacts import random_artifact

from sfc_contract.narx import NarxState, regressor
from sfc_contract.window import NOMINAL_FLOWS_M3S, NOMINAL_W_CRYST
from sfc_mpc_node.mpc import MpcConfig, MpcController, MultiStageMpc
from sfc_mpc_node.mpc.problem import I_D90

# the nominal point in NARX input order: q_pm, q_tm, q_air, w_cryst
U_NOM = np.array([NOMINAL_FLOWS_M3S["q_pm_m3s"], NOMINAL_FLOWS_M3S["q_tm_m3s"], NOMINAL_FLOWS_M3S["q_air_m3s"],
                  NOMINAL_W_CRYST])


def steady_history(art, u=U_NOM, n=60):
    Y = [art.y_mean.copy()] * 4
    for _ in range(n):
        Y.insert(0, art.predict_numpy(regressor(np.array(Y[:4]), u, np.tile(u, (3, 1))))["mean"])
    return NarxState(y_history=np.array(Y[:4]), u_history=np.tile(u, (4, 1)), w_cryst=float(u[3]), step=0)


@pytest.fixture(scope="module")
def models():
    out = {}
    for kind in ("nn", "cqr", "bll"):
        art = random_artifact(kind, seed=3)
        out[kind] = (art, MultiStageMpc.from_artifact(art, MpcConfig()))
    return out


def in_bounds(mpc, plan):
    lo, hi = (np.array(v) for v in mpc.cfg.bounds())
    return np.all(plan >= lo - 1e-15) and np.all(plan <= hi + 1e-15)


HARD = {"slack_penalty": 1e10}     # makes the soft bound effectively hard (weights are NLP params)


def active_limit(mpc, st, tighten=2e-6):
    """A d90 limit just below the worst-case first-step d90 of the unconstrained optimum."""
    free = mpc.solve(st, warm=False, d90_max_m=1.0)
    assert free.success, free.status
    return float(np.max(free.y_pred[:, 0, I_D90]) - tighten), free


@pytest.mark.parametrize("kind", ["nn", "cqr", "bll"])
def test_solution_respects_bounds_and_structure(models, kind):
    art, mpc = models[kind]
    st = steady_history(art)
    sol = mpc.solve(st, warm=False)
    assert sol.success, sol.status
    assert mpc.n_branches == (1 if kind == "nn" else 3)
    assert sol.u_plan.shape == (mpc.n_branches, 20, 3)
    assert in_bounds(mpc, sol.u_plan)
    # non-anticipativity: all branches share the first input
    assert np.allclose(sol.u_plan[:, 0], sol.u0[None, :], rtol=0, atol=1e-15)
    # the predicted trajectory of the nominal branch equals a free-run of the surrogate mean
    yh, uh = st.y_history.copy(), st.u_history.copy()
    mid = mpc.n_branches // 2
    for j in range(5):
        uk = np.concatenate([sol.u_plan[mid, j], [st.w_cryst]])
        y = art.predict_numpy(regressor(yh, uk, uh))["mean"]
        if j == 0 or kind == "nn":
            assert np.allclose(y, sol.y_pred[mid, j], rtol=1e-9, atol=1e-12)
        yh, uh = np.vstack([y, yh[:3]]), np.vstack([uk, uh[:3]])


def test_bounds_hold_when_the_economics_push_outside(models):
    """Huge economic weights drive the flows to the box; the plan must stay on it, not beyond."""
    art, _ = models["nn"]
    cfg = MpcConfig(horizon=6, gamma_mpm=1e9, gamma_mtm=1e9, r_mpm=0, r_mtm=0, r_qair=0)
    mpc = MultiStageMpc.from_artifact(art, cfg)
    sol = mpc.solve(steady_history(art), warm=False, d90_max_m=1.0)
    assert sol.success, sol.status
    assert in_bounds(mpc, sol.u_plan)
    assert sol.u0[0] == pytest.approx(cfg.q_pm_max_m3s, rel=1e-6)
    assert sol.u0[1] == pytest.approx(cfg.q_tm_min_m3s, rel=1e-6)


def test_nn_mean_prediction_meets_the_limit(models):
    art, mpc = models["nn"]
    st = steady_history(art)
    lim, free = active_limit(mpc, st)
    sol = mpc.solve(st, warm=False, d90_max_m=lim, weights=HARD)
    assert sol.success, sol.status
    assert sol.y_pred[0, 0, I_D90] <= lim + 1e-9          # the free optimum violated it
    assert free.y_pred[0, 0, I_D90] > lim + 1e-6
    assert np.max(sol.eps_m) < 1e-9
    assert np.max(sol.d90_pred) <= lim + 1e-9


@pytest.mark.parametrize("kind", ["cqr", "bll"])
def test_worst_branch_meets_the_limit(models, kind):
    art, mpc = models[kind]
    st = steady_history(art)
    lim, free = active_limit(mpc, st)
    sol = mpc.solve(st, warm=False, d90_max_m=lim, weights=HARD)
    assert sol.success, sol.status
    worst_first = np.max(sol.y_pred[:, 0, I_D90])
    assert worst_first <= lim + 1e-9
    # the bound is held by the upper branch: the nominal branch keeps a margin below it
    assert sol.y_pred[0, 0, I_D90] == pytest.approx(worst_first)
    assert sol.y_pred[1, 0, I_D90] < lim - 1e-7
    assert np.max(sol.d90_pred) <= lim + 1e-9
    assert np.max(sol.eps_m) < 1e-9


def test_wider_cqr_interval_gives_larger_backoff(models):
    """Same nets, same state, same limit; only the conformal offset of d90 differs.  The limit is
    active for the wide interval; the nominal prediction must keep a larger distance from it."""
    art, _ = models["cqr"]
    q = np.array(art.conformal_offset_scaled, dtype=float)
    mpcs = {}
    for name, q90 in (("narrow", 0.05), ("wide", 0.6)):
        qq = q.copy()
        qq[I_D90] = q90
        a = dataclasses.replace(art, conformal_offset_scaled=qq)
        mpcs[name] = MultiStageMpc.from_artifact(a, MpcConfig(horizon=8))
    st = steady_history(art)
    lim, _ = active_limit(mpcs["wide"], st)
    sols = {n: m.solve(st, warm=False, d90_max_m=lim, weights=HARD) for n, m in mpcs.items()}
    for n, sol in sols.items():
        assert sol.success, (n, sol.status)
        assert np.max(sol.y_pred[:, 0, I_D90]) <= lim + 1e-9
        assert np.max(sol.eps_m) < 1e-9
    bo = {n: sol.nominal_backoff_m(lim) for n, sol in sols.items()}
    assert bo["wide"] > bo["narrow"] + 1e-6, bo
    # the diagnostics' back-off (limit - worst first-step d90) is ~0 where the bound is active
    assert sols["wide"].backoff_m(lim) == pytest.approx(0.0, abs=1e-8)
    assert sols["narrow"].backoff_m(lim) >= -1e-9


def test_infeasible_start_is_handled_by_the_soft_constraint(models):
    art, mpc = models["cqr"]
    st = steady_history(art)
    lim = float(st.y_history[0, I_D90]) - 5 * art.y_std[I_D90]      # far below what is reachable
    sol = mpc.solve(st, warm=False, d90_max_m=lim)
    assert sol.success, sol.status
    assert in_bounds(mpc, sol.u_plan)
    assert np.max(sol.eps_m) > 1e-6                                # slack carries the violation
    viol = np.maximum(sol.d90_pred - lim, 0.0)
    assert np.allclose(sol.eps_m, viol, atol=1e-9)


def test_warm_start_reduces_iterations(models):
    """Along a closed-loop-like sequence (w_cryst step, noisy outputs) the shifted primal-dual
    warm start needs fewer iterations in total than cold starts from the same states."""
    from sfc_bench.mpc import closed_loop_states
    art, mpc = models["cqr"]
    mpc.reset()
    states, warm, _ = closed_loop_states(art, mpc, 8, seed=1, start_ml_min=(20.0, 600.0, 20.0))
    cold = [mpc.solve(st, warm=False) for st in states]
    assert all(s.success for s in warm + cold)
    for w, c in zip(warm, cold):
        assert w.cost == pytest.approx(c.cost, rel=1e-6, abs=1e-6)
    n_warm = sum(s.iterations for s in warm[1:])
    n_cold = sum(s.iterations for s in cold[1:])
    assert n_warm < n_cold, (n_warm, n_cold)


def test_forced_failure_and_invalid_state_give_marked_fallback(models):
    art, mpc = models["nn"]
    ctrl = MpcController(mpc)
    st = steady_history(art)
    # no plan yet + invalid state -> the configured safe input
    bad = NarxState(st.y_history, st.u_history, st.w_cryst, step=0, valid=False, reason="gap")
    d = ctrl.step(bad)
    assert d.fallback and d.source == "fallback" and "gap" in d.fallback_reason
    assert np.allclose(d.q_m3s, mpc.cfg.safe_input())
    nan_state = NarxState(st.y_history.copy(), st.u_history, st.w_cryst, step=0)
    nan_state.y_history[1, 2] = np.nan
    d = ctrl.step(nan_state)
    assert d.fallback and "non-finite" in d.fallback_reason
    # a good solve, then a forced failure -> the last plan's next input
    d0 = ctrl.step(NarxState(st.y_history, st.u_history, st.w_cryst, step=5))
    assert d0.source == "mpc" and d0.success
    plan = ctrl._plan.copy()
    ctrl.force_failure = "test"
    d1 = ctrl.step(NarxState(st.y_history, st.u_history, st.w_cryst, step=6))
    assert d1.fallback and "forced failure" in d1.fallback_reason
    assert np.allclose(d1.q_m3s, plan[1])
    ctrl.force_failure = ""
    for dd in (d, d0, d1):
        assert np.all(np.isfinite(dd.q_m3s)) and in_bounds(mpc, dd.q_m3s[None, None, :])


def test_real_solver_failure_max_iter_zero_gives_fallback():
    art = random_artifact("nn", seed=5)
    mpc = MultiStageMpc.from_artifact(art, MpcConfig(horizon=5, max_iter=0))
    ctrl = MpcController(mpc)
    d = ctrl.step(steady_history(art))
    assert d.fallback and not d.success
    assert "solver failed" in d.fallback_reason and d.status
    assert np.allclose(d.q_m3s, mpc.cfg.safe_input())
    assert np.isfinite(d.backoff_m) and d.predicted_d90_m.shape == (1, 5)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="horizon"):
        MpcConfig(horizon=0)
    with pytest.raises(ValueError, match="safe input"):
        MpcConfig(safe_q_pm_m3s=1e-4)          # in its range, outside the input box
    with pytest.raises(ValueError, match="uncertain_outputs"):
        MpcConfig(uncertain_outputs=("d95_m",))
    with pytest.raises(ValueError, match="unknown keys"):
        MpcConfig.from_dict({"horizn": 3})


def test_deadline_exceeded_gives_fallback():
    art = random_artifact("nn", seed=6)
    mpc = MultiStageMpc.from_artifact(art, MpcConfig(horizon=5, deadline_s=1e-6))
    d = MpcController(mpc).step(steady_history(art))
    assert d.fallback and not d.success
    assert ("deadline" in d.fallback_reason or "WallTime" in d.fallback_reason), d.fallback_reason


def test_branch_continuation_modes_and_all_outputs():
    """'branch' keeps the upper model over the horizon: the upper branch's later d90 lies above
    the one of 'nominal' continuation; uncertain_outputs='all' shifts every output at step 1."""
    art = random_artifact("cqr", seed=3)
    st = steady_history(art)
    res = {}
    for name, kw in (("nominal", {}), ("branch", {"branch_continuation": "branch"}),
                     ("all", {"uncertain_outputs": "all"})):
        mpc = MultiStageMpc.from_artifact(art, MpcConfig(horizon=6, **kw))
        plan = np.broadcast_to(mpc.scale_u(st.u_history[0, :3]), (3, 6, 3))
        res[name] = mpc.rollout(plan, mpc.param_vector(st))
    up = art.predict_numpy(regressor(st.y_history, st.u_history[0], st.u_history))["upper"]
    assert res["nominal"][0, 0, I_D90] == pytest.approx(up[I_D90], rel=1e-12)
    assert np.allclose(res["all"][0, 0], up, rtol=1e-12)
    assert np.all(res["branch"][0, 1:, I_D90] > res["nominal"][0, 1:, I_D90])
    assert np.allclose(res["branch"][1], res["nominal"][1])          # the median branch


@pytest.mark.parametrize("objective", ["economic", "tracking"])
@pytest.mark.parametrize("kind", ["nn", "cqr", "bll"])
def test_structured_derivatives_equal_casadi_exact_ones(kind, objective):
    """The assembled Jacobian / Hessian of the Lagrangian equal CasADi's generic AD ones (for the
    tracking objective its quadratic d50 term's second derivative included)."""
    import casadi as ca
    art = random_artifact(kind, seed=4)
    cfg = MpcConfig(horizon=5, shooting="multiple", objective=objective)
    fast = MultiStageMpc.from_artifact(art, cfg)
    ref = MultiStageMpc.from_artifact(art, cfg.replace(structured_derivatives=False))
    assert fast._custom and not ref._custom
    rng = np.random.default_rng(0)
    p = fast.param_vector(steady_history(art))
    for _ in range(2):
        x = rng.uniform(-1, 1, fast.n_variables)
        lg = rng.normal(size=fast.n_constraints)
        H1 = ca.DM(fast._custom["hess_lag"](x, p, 0.7, lg)).full()
        Hs = ca.DM(fast._solver.get_function("nlp_hess_l")(x, p, 0.7, lg)).full()
        assert np.array_equal(H1, Hs)                 # the solver uses the assembled one
        H2 = ca.DM(ref._solver.get_function("nlp_hess_l")(x, p, 0.7, lg)).full()
        assert np.allclose(H1, H2, rtol=1e-10, atol=1e-8 * np.max(np.abs(H2)))
        J1 = ca.DM(fast._custom["jac_g"](x, p)[1]).full()
        J2 = ca.DM(ref._solver.get_function("nlp_jac_g")(x, p)[1]).full()
        assert np.allclose(J1, J2, rtol=1e-10, atol=1e-12)
    lifted = MultiStageMpc.from_artifact(art, cfg.replace(shooting="lifted"))
    st = steady_history(art)
    assert fast.solve(st).cost == pytest.approx(lifted.solve(st).cost, rel=1e-7)


def test_sqpmethod_builds_and_solves_with_the_default_derivative_options():
    """structured_derivatives (on by default) are ipopt's options; sqpmethod uses CasADi's own."""
    art = random_artifact("nn", seed=1)
    mpc = MultiStageMpc.from_artifact(art, MpcConfig(solver="sqpmethod", horizon=4, max_iter=30))
    assert not mpc._custom
    sol = mpc.solve(steady_history(art), warm=False)
    assert sol.success, sol.status
    assert in_bounds(mpc, sol.u_plan)
