"""The scenario tree as one stage-wise chain (sfc_mpc_node.mpc.chain, ``shooting="chain"``): its
stage layout is the one fatrop takes, its assembled derivatives equal CasADi's, and the chain
solved by Ipopt or by fatrop gives the tree's optimum (the default path) on a warm-started
sequence of states."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from support.artifacts import random_artifact
from test_mpc_core import U_NOM, steady_history

from sfc_contract.narx import NarxState
from sfc_mpc_node.mpc import MpcConfig, MultiStageMpc

H = 6


def window():
    lo, hi = MpcConfig().bounds()
    return np.array(hi) - np.array(lo)


def states(art, n=3):
    """A short sequence: the steady state, then w_cryst stepped down (the d90 bound tightens)."""
    st = steady_history(art)
    out = [st]
    for k in range(1, n):
        out.append(NarxState(y_history=st.y_history, u_history=st.u_history, w_cryst=U_NOM[3] * 0.1 ** k, step=k))
    return out


def test_stage_layout_is_a_chain():
    art = random_artifact("cqr", seed=3)
    mpc = MultiStageMpc.from_artifact(art, MpcConfig(horizon=H, shooting="chain"))
    tr = mpc.transcription
    nx, nu, ng = tr.stages
    # 3 branches: the outputs of up to 4 lags (6 each), u_0's copy, then up to 3 lags of the flows
    assert nx == [0, 21, 48, 75, 99, 99, 18]
    assert nu == [3] + [12] * (H - 1) + [3]
    assert ng == [0] + [3] * H
    assert sum(nx) + sum(nu) == tr.n_x and sum(nx[1:]) + sum(ng) == tr.n_g
    # every row of stage k depends on (x_k, u_k) and, for its gap-closing rows, on x_{k+1} with +I
    x = np.random.default_rng(0).uniform(-1, 1, tr.n_x)
    J = np.asarray(ca.DM(mpc._custom["jac_g"](x, mpc.param_vector(steady_history(art)))[1]).full())
    r = c = 0
    for k in range(H + 1):
        cols = slice(c, c + nx[k] + nu[k])
        rows = slice(r, r + (nx[k + 1] if k < H else 0) + ng[k])
        outside = J[rows].copy()
        outside[:, cols] = 0.0
        if k < H:
            nxt = slice(c + nx[k] + nu[k], c + nx[k] + nu[k] + nx[k + 1])
            assert np.array_equal(J[r:r + nx[k + 1], nxt], np.eye(nx[k + 1]))
            outside[:nx[k + 1], nxt] = 0.0
        assert not np.any(outside), f"stage {k} reaches outside its blocks"
        r, c = rows.stop, cols.stop
    assert r == tr.n_g and c == tr.n_x


@pytest.mark.parametrize("kind", ["nn", "cqr"])
def test_chain_derivatives_equal_casadi_exact_ones(kind):
    art = random_artifact(kind, seed=4)
    cfg = MpcConfig(horizon=5, shooting="chain")
    fast = MultiStageMpc.from_artifact(art, cfg)
    ref = MultiStageMpc.from_artifact(art, cfg.replace(structured_derivatives=False))
    assert fast._custom and not ref._custom
    rng = np.random.default_rng(1)
    p = fast.param_vector(steady_history(art))
    x = rng.uniform(-1, 1, fast.n_variables)
    lg = rng.normal(size=fast.n_constraints)
    H1 = ca.DM(fast._custom["hess_lag"](x, p, 0.7, lg)).full()
    H2 = ca.DM(ref._solver.get_function("nlp_hess_l")(x, p, 0.7, lg)).full()
    assert np.allclose(H1, H2, rtol=1e-10, atol=1e-8 * np.max(np.abs(H2)))
    J1 = ca.DM(fast._custom["jac_g"](x, p)[1]).full()
    J2 = ca.DM(ref._solver.get_function("nlp_jac_g")(x, p)[1]).full()
    assert np.allclose(J1, J2, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kind", ["nn", "cqr"])
@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_chain_gives_the_trees_optimum(kind, solver):
    """The default path (tree, Ipopt) and the chain solved by ``solver`` agree to the issue's
    criterion (|dJ|/|J| and |du0| of the window <= 1e-6) along a warm-started sequence."""
    art = random_artifact(kind, seed=3)
    cfg = MpcConfig(horizon=H, tol=1e-8)
    tree = MultiStageMpc.from_artifact(art, cfg)
    chain = MultiStageMpc.from_artifact(art, cfg.replace(shooting="chain", solver=solver))
    win = window()
    for st in states(art):
        a, b = tree.solve(st), chain.solve(st)
        assert a.success and b.success, (a.status, b.status)
        assert abs(a.cost - b.cost) <= 1e-6 * max(1.0, abs(a.cost))
        assert np.max(np.abs(a.u0 - b.u0) / win) <= 1e-6
        assert np.max(np.abs(a.y_pred - b.y_pred)) <= 1e-6 * np.max(np.abs(a.y_pred))


def test_fatrop_needs_the_chain():
    with pytest.raises(ValueError, match="fatrop needs shooting 'chain'"):
        MpcConfig(solver="fatrop")


def test_chain_qp_fits_hpipms_ocp_form():
    """The QP of the chain's dimensions (the RTI probe of the benchmark) is one hpipm takes with
    the chain's stage structure, and hpipm's optimum is Ipopt's."""
    from sfc_mpc_node.mpc.chain import qp_probe
    art = random_artifact("cqr", seed=3)
    stages = MultiStageMpc.from_artifact(art, MpcConfig(horizon=4, shooting="chain")).transcription.stages
    r = qp_probe(stages, repeats=1)
    assert r["variables"] == sum(stages[0]) + sum(stages[1][:-1])
    assert r["hpipm"]["iterations"] > 0
    assert r["hpipm"]["cost"] == pytest.approx(r["ipopt"]["cost"], rel=1e-6)


def test_stage_order_permutation_gives_the_same_solution():
    """The tree's NLP permuted into stage order (the benchmark's --stage-order probe) is the same
    problem: from the same inputs Ipopt reaches the same point."""
    from sfc_mpc_node.mpc.chain import permuted_solver, stage_order
    art = random_artifact("cqr", seed=3)
    mpc = MultiStageMpc.from_artifact(art, MpcConfig(horizon=4))
    px, pg = stage_order(mpc.transcription)
    assert sorted(px) == list(range(mpc.n_variables)) and sorted(pg) == list(range(mpc.n_constraints))
    assert list(px[:3]) == list(mpc.transcription.xi.z[0, 0])          # u_0 first
    st = steady_history(art)
    p = mpc.param_vector(st)
    x0 = mpc.initial_guess(np.broadcast_to(mpc.scale_u(st.u_history[0, :3]), (3, 4, 3)), p)
    args = {"x0": x0, "p": p, "lbx": mpc.lbx, "ubx": mpc.ubx, "lbg": mpc.lbg, "ubg": mpc.ubg}
    a = mpc._solver(**args)
    perm = permuted_solver(mpc, px, pg)
    b = perm(**{k: (v[px] if k in ("x0", "lbx", "ubx") else v[pg] if k in ("lbg", "ubg") else v)
                for k, v in args.items()})
    assert mpc._solver.stats()["success"] and perm.stats()["success"]
    assert float(b["f"]) == pytest.approx(float(a["f"]), rel=1e-9)
    assert np.allclose(np.asarray(b["x"]).ravel()[np.argsort(px)], np.asarray(a["x"]).ravel(), atol=1e-7)
