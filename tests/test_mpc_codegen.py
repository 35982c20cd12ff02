"""Generated C for the MPC (sfc_mpc_node.mpc.codegen): the compiled path gives the virtual machine's
solution, the code cache is made on first use and reused, concurrent builders do not race, and a
missing compiler falls back to the virtual machine with exactly one warning line.

The problems are small (horizon 3) so that a cold compile costs seconds; the compiled objects go to
one cache directory per test session."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from support.artifacts import random_artifact

from sfc_mpc_node.mpc import MpcConfig, MultiStageMpc, codegen

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CFG = MpcConfig(horizon=3)
WARNING = "no working C compiler"


@pytest.fixture(scope="session")
def code_cache(tmp_path_factory):
    """A fresh code cache for this session (created by the first build, not here)."""
    path = tmp_path_factory.mktemp("sfc_code_cache") / "mpc"
    old = os.environ.get(codegen.CACHE_ENV)
    os.environ[codegen.CACHE_ENV] = str(path)
    yield path
    if old is None:
        os.environ.pop(codegen.CACHE_ENV, None)
    else:
        os.environ[codegen.CACHE_ENV] = old


def closed_loop(mpc, art, n=4):
    from test_mpc_core import steady_history
    st = steady_history(art)
    out = []
    for k in range(n):
        st.step = k
        st.w_cryst = 0.01 if k < 2 else 0.001
        out.append(mpc.solve(st))
    return out


@pytest.fixture(scope="session")
def first_build(code_cache):
    """The first compiled build of the session (a fresh cache: the object is compiled)."""
    art = random_artifact("nn", seed=11)
    mpc = MultiStageMpc.from_artifact(art, CFG.replace(codegen=True))
    return art, mpc, dict(codegen.last_build)


def same_solutions(vm, c, art):
    assert vm.compiled is None and c.compiled is not None
    assert c._solver.get_function("nlp_hess_l").class_name() == "External"
    for a, b in zip(closed_loop(vm, art), closed_loop(c, art)):
        assert a.success and b.success
        assert a.iterations == b.iterations
        assert b.cost == pytest.approx(a.cost, rel=1e-9)
        assert np.max(np.abs(c.scale_u(b.u0) - vm.scale_u(a.u0))) < 1e-9
        assert np.allclose(b.y_pred, a.y_pred, rtol=1e-9, atol=1e-15)


def test_generated_code_gives_the_virtual_machines_solution(first_build, code_cache):
    art, c, how = first_build
    assert how["how"] == "compiled"
    assert code_cache.is_dir() and len(list(code_cache.glob("*.so"))) == 1
    assert sorted(os.listdir(code_cache)) == [f.name for f in code_cache.glob("*.so")]   # no temporary left
    same_solutions(MultiStageMpc.from_artifact(art, CFG), c, art)


def test_the_cached_object_is_reused(first_build, code_cache):
    art, _, _ = first_build
    n_objects = len(list(code_cache.glob("*.so")))
    MultiStageMpc.from_artifact(art, CFG.replace(codegen=True))
    assert codegen.last_build["how"] == "cached"
    assert len(list(code_cache.glob("*.so"))) == n_objects


@pytest.mark.slow
def test_a_changed_formulation_gives_a_new_object(first_build, code_cache):
    art, _, _ = first_build
    n_objects = len(list(code_cache.glob("*.so")))
    MultiStageMpc.from_artifact(art, CFG.replace(codegen=True, horizon=2))
    assert codegen.last_build["how"] == "compiled"
    assert len(list(code_cache.glob("*.so"))) == n_objects + 1


@pytest.mark.slow
def test_generated_code_gives_the_virtual_machines_solution_cqr(code_cache):
    art = random_artifact("cqr", seed=11)
    same_solutions(MultiStageMpc.from_artifact(art, CFG), MultiStageMpc.from_artifact(art, CFG.replace(codegen=True)),
                   art)


SCRIPT = textwrap.dedent("""
    import sys
    sys.path[:0] = [{root!r} + "/tests", {root!r} + "/sfc_contract", {root!r} + "/sfc_mpc_node"]
    from support.artifacts import random_artifact
    from sfc_mpc_node.mpc import MpcConfig, MultiStageMpc, codegen
    art = random_artifact("nn", seed=13)
    for _ in range(2):
        m = MultiStageMpc.from_artifact(art, MpcConfig(horizon=3, codegen=True))
    print("HOW", codegen.last_build["how"], m.compiled is not None)
""")


def _run(env_extra, cache):
    env = dict(os.environ, **env_extra)
    env[codegen.CACHE_ENV] = str(cache)
    return subprocess.Popen([sys.executable, "-c", SCRIPT.format(root=ROOT)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_a_missing_compiler_falls_back_with_one_warning_line(tmp_path):
    proc = _run({"CC": str(tmp_path / "no-such-cc")}, tmp_path / "cache")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "HOW vm False" in out
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and WARNING in lines[0] and "no-such-cc" in lines[0], err


@pytest.mark.slow
def test_concurrent_builders_compile_the_same_object_without_a_race(tmp_path):
    cache = tmp_path / "cache"
    procs = [_run({}, cache) for _ in range(2)]
    results = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, results):
        assert p.returncode == 0, err
        assert "True" in out and WARNING not in err
    assert len(list(cache.glob("*.so"))) == 1
    assert sorted(os.listdir(cache)) == [f.name for f in cache.glob("*.so")]   # no temporary left


@pytest.mark.slow
def test_the_reference_optima_are_unchanged():
    """The 20 benchmark states of each shipped model and case study 1 give the recorded optima
    (scripts/mpc_reference.py: |dJ|/|J| <= 1e-6, |du0| <= 1e-6 of the window)."""
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "mpc_reference.py"), "check"],
                          capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
