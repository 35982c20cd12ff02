"""Generated C for the MPC (sfc_mpc_node.mpc.codegen): the compiled path gives the virtual machine's
solution, the code cache is made on first use and reused, concurrent builders do not race, and a
missing compiler falls back to the virtual machine with exactly one warning line.

The compiled path is MultiStageMpc's (the CasADi / Ipopt NLP; MpcConfig's default solver "sqp" is
the condensed SQP, which MultiStageMpc builds as Ipopt). Every comparison first checks that the
compiled path did run: the build loaded its object (``codegen.last_build``), ``mpc.compiled`` holds
the loaded functions, the solver's options are those functions and Ipopt evaluates them
("External"), while the virtual-machine twin has none. Where no C compiler works those tests skip
and say why (the fixture ``compiler`` compiles and loads a one-line function first).

The problems are small (horizon 3) so that a cold compile costs seconds; the compiled objects go to
one cache directory per test session."""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import textwrap

import casadi as ca
import numpy as np
import pytest
from support.artifacts import random_artifact

from sfc_mpc_node.mpc import MpcConfig, MultiStageMpc, codegen

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CFG = MpcConfig(horizon=3)
WARNING = "no working C compiler"
#: the options through which Ipopt gets the compiled functions, and their names in the solver
COMPILED_OPTIONS = {"grad_f": "nlp_grad_f", "jac_g": "nlp_jac_g", "hess_lag": "nlp_hess_l"}


class _Lines(logging.Handler):
    def __init__(self):
        super().__init__()
        self.lines = []

    def emit(self, record):
        self.lines.append(record.getMessage())


@pytest.fixture(scope="session")
def compiler(tmp_path_factory):
    """Skip, with the reason, where no C compiler works: a one-line CasADi function generated,
    compiled and loaded through codegen (in a cache of its own) must give its value."""
    x = ca.SX.sym("x")
    probe = ca.Function("sfc_cc_probe", [x], [2 * x + 1])
    old = os.environ.get(codegen.CACHE_ENV)
    os.environ[codegen.CACHE_ENV] = str(tmp_path_factory.mktemp("cc_probe"))
    said = _Lines()
    codegen.log.addHandler(said)
    try:
        loaded = codegen.compile_functions([probe], prefix="sfc_cc_probe")
    finally:
        codegen.log.removeHandler(said)
        if old is None:
            os.environ.pop(codegen.CACHE_ENV, None)
        else:
            os.environ[codegen.CACHE_ENV] = old
    if loaded is None:
        pytest.skip("no working C compiler: " + ("; ".join(said.lines) or
                                                 f"codegen could not compile with {' '.join(codegen.compiler())}"))
    assert float(loaded[0](3.0)) == 7.0
    return codegen.compiler()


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
def first_build(compiler, code_cache):
    """The first compiled build of the session (a fresh cache: the object is compiled)."""
    art = random_artifact("nn", seed=11)
    mpc = MultiStageMpc.from_artifact(art, CFG.replace(codegen=True))
    return art, mpc, dict(codegen.last_build)


def compiled_path_ran(c, vm):
    """``c`` solves with the compiled functions, ``vm`` (the same problem) with CasADi's virtual machine."""
    assert vm.compiled is None and c.compiled is not None
    assert set(COMPILED_OPTIONS.values()) <= set(c.compiled)
    options = c._solver_options()
    for option, name in COMPILED_OPTIONS.items():
        assert options[option] is c.compiled[name], option
        assert c.compiled[name].class_name() == "External", name
        assert c._solver.get_function(name).class_name() == "External", name
        assert vm._solver.get_function(name).class_name() != "External", name


def same_solutions(vm, c, art):
    compiled_path_ran(c, vm)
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
def test_generated_code_gives_the_virtual_machines_solution_cqr(compiler, code_cache):
    """CQR's tree (three branches, the quantile networks): its own object is built and loaded, the
    solver runs on it, and the closed loop gives the virtual machine's solutions."""
    art = random_artifact("cqr", seed=11)
    vm = MultiStageMpc.from_artifact(art, CFG)
    before = set(code_cache.glob("sfc_mpc_cqr_*.so")) if code_cache.is_dir() else set()
    c = MultiStageMpc.from_artifact(art, CFG.replace(codegen=True))
    assert codegen.last_build["how"] in ("compiled", "cached"), codegen.last_build
    objects = set(code_cache.glob("sfc_mpc_cqr_*.so"))
    assert objects and (codegen.last_build["how"] == "cached" or objects - before), objects
    assert c.kind == vm.kind == "cqr" and c.cfg.solver == vm.cfg.solver == "ipopt"
    same_solutions(vm, c, art)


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
def test_concurrent_builders_compile_the_same_object_without_a_race(compiler, tmp_path):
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
