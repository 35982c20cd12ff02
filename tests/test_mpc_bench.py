"""The MPC benchmark: figures are produced; ours and do-mpc reach the same optimum (slow)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from sfc_bench.mpc import closed_loop_states, run
from support.artifacts import random_artifact

from sfc_mpc_node.mpc import MpcConfig, MultiStageMpc
from sfc_mpc_node.surrogate import build_casadi


def test_bench_quick_nn_reports_figures():
    out = run(quick=True, kinds=("nn",), log=lambda s: None)
    names = {n: v for n, v, _ in out}
    assert {"mpc_solve_ms_median_nn", "mpc_solve_ms_max_nn"} <= set(names)
    assert all(math.isfinite(v) and v >= 0 for v in names.values())
    assert names["mpc_solve_ms_median_nn"] <= names["mpc_solve_ms_max_nn"]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["cqr", "bll"])
@pytest.mark.filterwarnings("ignore::FutureWarning:casadi")   # casadi 3.8 notice about numpy use inside do-mpc
def test_dompc_reaches_the_same_optimum(kind):
    from sfc_bench.dompc_ref import DoMpcReference
    art = random_artifact(kind, seed=7)
    cfg = MpcConfig(horizon=8)
    mpc = MultiStageMpc.from_artifact(art, cfg)
    states, sols, _ = closed_loop_states(art, mpc, 4)
    ref = DoMpcReference(build_casadi(art), kind, cfg, mpc.m_value, mpc.y_off, mpc.y_sc)
    for st, sol in zip(states, sols):
        z0, plan, _, stats = ref.solve(st)
        assert stats["success"]
        J_d = mpc.evaluate_plan(st, mpc.unscale_u(plan))
        assert J_d == pytest.approx(sol.cost, rel=1e-5)
        assert np.max(np.abs(z0 - mpc.scale_u(sol.u0))) < 2e-3


def test_bench_variant_chain_reports_its_optimum_against_the_default():
    out = run(quick=True, kinds=("nn",), log=lambda s: None, variants=("chain",))
    names = {n: v for n, v, _ in out}
    assert names["mpc_solve_ms_median_nn_chain"] > 0 and names["mpc_ratio_to_default_nn_chain"] > 0
    assert names["mpc_optimum_rel_dj_max_nn_chain"] <= 1e-6
    assert names["mpc_optimum_du0_max_nn_chain"] <= 1e-6
    with pytest.raises(ValueError, match="unknown variants"):
        run(quick=True, kinds=("nn",), log=lambda s: None, variants=("triple",))
