"""Benchmark: our multi-stage MPC against Ipopt and do-mpc on the same problem, in one run.

For each model kind (nn, cqr, bll): the shipped artifact sfc_mpc_node/models/<kind>.json
(``sfc_contract.paths.model_path``); a closed-loop-like sequence of NARX states (the surrogate's
mean model as plant with seeded output noise, starting from its steady state at Q_PM / Q_TM / Q_air
= 30 / 150 / 15 mL/min and w_cryst = 0.01, w_cryst stepping to 0.001 after a third of the steps so
that the d90 bound becomes active, inputs from our controller).  Every state is solved by ours (the
default solver, the condensed SQP of :mod:`.sqp`) and by Ipopt on the full NLP
(:class:`.problem.MultiStageMpc`, the reference), interleaved in one pass and each warm-started
along the sequence as in closed loop: ``mpc_speedup_vs_ipopt_<kind>`` and
``mpc_same_optimum_share_<kind>`` (|dJ|/max(1,|J|) <= 1e-6 and |du0| <= 1e-6 of the window, the
criterion of scripts/mpc_reference.py).  do-mpc 5 (CQR, BLL) solves the same sequence with its own
warm start; its optimum is compared with OUR objective evaluated at its input plan (same NLP, see
dompc_ref.py): ``mpc_speedup_vs_dompc_<kind>``, ``mpc_dompc_same_optimum_share_<kind>``.

Also per kind: where the SQP's wall time goes (``mpc_part_ms_median_<kind>_linearisation`` /
``_hessian`` / ``_qp`` / ``_line_search`` / ``_python``), and Ipopt's (``mpc_ipopt_part_ms_median_
<kind>_python``: the Python work around the solver call; ``_functions``: the NLP's function and
derivative evaluations; ``_ipopt``: linear solver, Ipopt's own work, the interface), the time per
iteration, the build times, and (not with --quick) the CasADi variants against Ipopt's default:
lifted shooting, CasADi's generic derivatives, cold starts, the generated-C path (``codegen``) with
its build time from a cold and from a warm code cache, and the tree as one stage-wise chain
(:mod:`.chain`) solved by Ipopt (``chain``) and by fatrop (``fatrop``), each with the largest
difference of its optimum from Ipopt's default over the states.  ``--variants`` picks some of
them.  docs/mpc_performance.md has the figures.

    python -m sfc_bench.mpc [--quick] [--kinds cqr,bll] [--variants chain,fatrop]
    python -m sfc_bench.mpc --chain-qp [--kinds cqr]   # hpipm vs Ipopt on a chain-sized QP
    python -m sfc_bench.mpc --stage-order [--kinds cqr]  # the tree's NLP permuted into stage order
"""
from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import tempfile
import time
from typing import List, Tuple

import numpy as np

from sfc_contract import paths
from sfc_contract.narx import NarxState, regressor
from sfc_contract.units import ml_min_to_m3s
from sfc_mpc_node.mpc import build_mpc, codegen
from sfc_mpc_node.mpc.config import MpcConfig
from sfc_mpc_node.mpc.problem import MultiStageMpc
from sfc_mpc_node.surrogate import build_casadi, load_artifact
from sfc_mpc_node.surrogate.artifact import KINDS

REL_TOL = 1e-4          # objective agreement with do-mpc (relative)
U_TOL = 2e-3            # first-input agreement with do-mpc (fraction of the operating window)
OPT_J_TOL = 1e-6        # the same optimum as Ipopt's: |dJ| / max(1, |J|) (scripts/mpc_reference.py)
OPT_U_TOL = 1e-6        # ... and |du0| as a fraction of the operating window


def load_model(kind: str):
    """The shipped artifact of ``kind`` and a description of where it is from."""
    path = paths.model_path(kind)
    if not path.is_file():
        raise FileNotFoundError(f"MPC benchmark: no shipped {kind} artifact at {path} (sfc train {kind} ...)")
    return load_artifact(path), f"shipped artifact sfc_mpc_node/models/{path.name}"


def steady_state(art, u, n=80) -> np.ndarray:
    y = art.y_mean.copy()
    Y = [y] * 4
    for _ in range(n):
        Y.insert(0, art.predict_numpy(regressor(np.array(Y[:4]), u, np.tile(u, (3, 1))))["mean"])
    return np.array(Y[:4])


START_ML_MIN = (30.0, 150.0, 15.0)     # q_pm, q_tm, q_air: d90 ~ 500 um at w 0.01, ~600 at 0.001


def closed_loop_states(art, mpc: MultiStageMpc, n_states: int, seed: int = 0,
                       start_ml_min=START_ML_MIN):
    """Run ours in closed loop on the surrogate mean + noise; returns states and our results."""
    rng = np.random.default_rng(seed)
    u = np.array([ml_min_to_m3s(start_ml_min[0]), ml_min_to_m3s(start_ml_min[1]),
                  ml_min_to_m3s(start_ml_min[2]), 0.01])
    yh, uh, w = steady_state(art, u), np.tile(u, (4, 1)), 0.01
    noise = 0.3 * art.y_std
    states, sols, walls = [], [], []
    for k in range(n_states):
        if k == max(1, n_states // 3):
            w = 0.001
        st = NarxState(y_history=yh.copy(), u_history=uh.copy(), w_cryst=w, step=k)
        t0 = time.perf_counter()
        sol = mpc.solve(st)
        walls.append(time.perf_counter() - t0)
        states.append(st)
        sols.append(sol)
        q = sol.u0 if sol.success else uh[0, :3]
        uk = np.concatenate([q, [w]])
        y = art.predict_numpy(regressor(yh, uk, uh))["mean"] + rng.normal(0.0, 1.0, 6) * noise
        yh, uh = np.vstack([y, yh[:3]]), np.vstack([uk, uh[:3]])
    return states, sols, np.array(walls)


@contextlib.contextmanager
def _code_cache(path: str):
    """The code cache at ``path`` for the duration (sfc_mpc_node.mpc.codegen.CACHE_ENV)."""
    old = os.environ.get(codegen.CACHE_ENV)
    os.environ[codegen.CACHE_ENV] = path
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(codegen.CACHE_ENV, None)
        else:
            os.environ[codegen.CACHE_ENV] = old


def parts_ms(sols, walls) -> dict:
    """Medians over the solves [ms]: Python work around the solver call, function evaluations,
    the rest of the solver; ms per Ipopt iteration; per function calls and ms per call."""
    walls = np.asarray(walls)
    solver = np.array([s.solve_time_s for s in sols])
    parts = [s.parts_s() for s in sols]
    iters = max(1, sum(s.iterations for s in sols))
    names = sorted({k[len("t_wall_"):] for s in sols for k in s.stats if k.startswith("t_wall_nlp")})
    per = {}
    for n in names:
        calls = np.array([s.stats.get("n_call_" + n, 0) for s in sols], dtype=float)
        t = np.array([s.stats.get("t_wall_" + n, 0.0) for s in sols])
        if calls.sum() > 0:
            per[n] = {"n": float(np.median(calls)), "ms": float(t.sum() / calls.sum() * 1e3)}
    return {"part_python_ms": float(np.median(walls - solver) * 1e3),
            "part_functions_ms": float(np.median([p["functions"] for p in parts]) * 1e3),
            "part_ipopt_ms": float(np.median([p["ipopt"] for p in parts]) * 1e3),
            "ms_per_iteration": float(solver.sum() / iters * 1e3), "per_function": per}


def _quiet():
    import warnings
    warnings.filterwarnings("ignore", message=".*casadi.*")
    # casadi 3.8's one-time notice about numpy functions applied to casadi objects (do-mpc)
    warnings.filterwarnings("ignore", category=FutureWarning, module=r"casadi.*")
    warnings.filterwarnings("ignore", message=".*ONNX.*|.*opcua.*")


#: the variants of the full run: label -> MpcConfig changes
VARIANTS = {"lifted": {"shooting": "lifted"}, "genericAD": {"structured_derivatives": False},
            "cold": {"warm_start": False}, "codegen": {"codegen": True},
            "chain": {"shooting": "chain"}, "fatrop": {"shooting": "chain", "solver": "fatrop"}}


def sqp_parts_ms(sols, walls) -> dict:
    """Medians over the condensed SQP's solves [ms]: per solve its parts (linearisation: rollout with
    sensitivities and the merit; hessian: the reduced Hessian and its assembly; qp: convexification
    and the QP; line_search; python: the rest of ``solve``), per iteration, and the iterations."""
    parts = {k: [] for k in ("linearisation", "hessian", "qp", "line_search", "python")}
    for s, w in zip(sols, walls):
        st = s.stats if s.solver_used == "sqp" else {}
        inner = 0.0
        for k in ("linearisation", "hessian", "qp", "line_search"):
            v = float(st.get("t_" + k, np.nan))
            parts[k].append(v * 1e3)
            inner += v
        parts["python"].append((w - inner) * 1e3)
    out = {f"sqp_part_{k}_ms": float(np.nanmedian(v)) for k, v in parts.items()}
    iters = max(1, sum(s.iterations for s in sols))
    out["sqp_ms_per_iteration"] = float(np.sum(walls) / iters * 1e3)
    out["sqp_iterations_median"] = float(np.median([s.iterations for s in sols]))
    return out


def same_optimum(a, b, win) -> Tuple[float, float]:
    """(|dJ| / max(1, |J|), max |du0| as a fraction of the window) of solution a against b."""
    return (abs(a.cost - b.cost) / max(1.0, abs(b.cost)), float(np.max(np.abs(a.u0 - b.u0) / win)))


def bench_kind(kind: str, n_states: int, with_dompc: bool, log=print,
               variants=()):
    from sfc_bench.dompc_ref import DoMpcReference
    art, src = load_model(kind)
    cfg = MpcConfig()
    win = np.array(cfg.bounds()[1]) - np.array(cfg.bounds()[0])
    t0 = time.perf_counter()
    mpc = build_mpc(art, cfg)                      # the default: the condensed SQP
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    ipopt = MultiStageMpc.from_artifact(art, cfg.replace(solver="ipopt"))
    build_ipopt = time.perf_counter() - t0
    states, _, _ = closed_loop_states(art, mpc, n_states)
    # the timed pass: both solvers along the same states, interleaved, each warm-started along them
    mpc.reset()
    sols, walls, isols, iwalls = [], [], [], []
    for st in states:
        t1 = time.perf_counter()
        sols.append(mpc.solve(st))
        walls.append(time.perf_counter() - t1)
        t1 = time.perf_counter()
        isols.append(ipopt.solve(st))
        iwalls.append(time.perf_counter() - t1)
    walls, iwalls = np.array(walls), np.array(iwalls)
    diffs = [same_optimum(a, b, win) for a, b in zip(sols, isols)]
    agree = [a.success and b.success and dj <= OPT_J_TOL and du <= OPT_U_TOL
             for (dj, du), a, b in zip(diffs, sols, isols)]
    res = {"src": src, "build_s": build, "build_ipopt_s": build_ipopt, "ours_ms": walls * 1e3,
           "ipopt_ms": iwalls * 1e3, "ours_iter": [s.iterations for s in sols],
           "ours_ok": [s.success for s in sols], "ipopt_iter": [s.iterations for s in isols],
           "same_optimum": np.array(agree), "max_dj": max(d[0] for d in diffs),
           "max_du": max(d[1] for d in diffs),
           "sqp_fallbacks": sum(s.solver_used != "sqp" for s in sols)}
    res.update(sqp_parts_ms(sols, walls))
    res.update(parts_ms(isols, iwalls))
    active = [bool(np.max(s.eps_m) > 1e-12
                   or np.max(s.d90_pred) > cfg.d90_max_m - 1e-8) for s in sols]
    log(f"[{kind}] model: {src}; ours ({cfg.solver}: condensed SQP, warm start): {mpc.n_variables} "
        f"unknowns, build {build:.2f} s; solve median {np.median(walls) * 1e3:.2f} ms, max "
        f"{np.max(walls) * 1e3:.2f} ms, iterations {res['ours_iter']}, Ipopt fallbacks {res['sqp_fallbacks']}; "
        f"d90 bound active in {sum(active)}/{len(active)} states; load {os.getloadavg()[0]:.1f}")
    log(f"[{kind}] ours, per solve (median): linearisation {res['sqp_part_linearisation_ms']:.2f} ms, hessian "
        f"{res['sqp_part_hessian_ms']:.2f} ms, qp {res['sqp_part_qp_ms']:.2f} ms, line search "
        f"{res['sqp_part_line_search_ms']:.2f} ms, python {res['sqp_part_python_ms']:.2f} ms; "
        f"{res['sqp_ms_per_iteration']:.2f} ms per iteration")
    log(f"[{kind}] ipopt (the reference, {cfg.shooting} shooting, structured derivatives, interleaved): "
        f"{ipopt.n_variables} variables, build {build_ipopt:.2f} s; solve median {np.median(iwalls) * 1e3:.1f} ms, "
        f"max {np.max(iwalls) * 1e3:.1f} ms, iterations {res['ipopt_iter']}; python "
        f"{res['part_python_ms']:.2f} ms, functions {res['part_functions_ms']:.2f} ms, ipopt "
        f"{res['part_ipopt_ms']:.2f} ms; speed-up of ours {np.median(iwalls) / np.median(walls):.2f}x; same "
        f"optimum (|dJ|/|J| <= {OPT_J_TOL:g}, |du0| <= {OPT_U_TOL:g} of the window) in {sum(agree)}/{len(agree)} "
        f"(max {res['max_dj']:.1e}, {res['max_du']:.1e})")
    if variants:
        cold_dir = tempfile.mkdtemp(prefix="sfc_bench_code_cache_")
        if "codegen" in variants:
            with _code_cache(cold_dir):
                t0 = time.perf_counter()
                MultiStageMpc.from_artifact(art, cfg.replace(codegen=True))
                res["codegen_build_cold_s"] = time.perf_counter() - t0
                res["codegen_build_cold_how"] = codegen.last_build["how"]
        win = np.array(cfg.bounds()[1]) - np.array(cfg.bounds()[0])
        for label in variants:
            kw = VARIANTS[label]
            with _code_cache(cold_dir):                 # warm for codegen: compiled just above
                vm = MultiStageMpc.from_artifact(art, cfg.replace(**kw))
            if label == "codegen":
                res["codegen_build_warm_s"] = vm.build_time_s
                log(f"[{kind}] codegen build: cold code cache {res['codegen_build_cold_s']:.2f} s "
                    f"({res['codegen_build_cold_how']}), warm {vm.build_time_s:.2f} s "
                    f"({codegen.last_build['how']})")
            vw, vi, dj, du = [], [], [], []
            for st, ref in zip(states, isols):
                t1 = time.perf_counter()
                r = vm.solve(st)
                vw.append(time.perf_counter() - t1)
                vi.append(r.iterations)
                dj.append(abs(r.cost - ref.cost) / max(1.0, abs(ref.cost)))
                du.append(float(np.max(np.abs(r.u0 - ref.u0) / win)))
            res[f"ours_{label}_ms"] = np.array(vw) * 1e3
            res[f"ours_{label}_dj"], res[f"ours_{label}_du"] = max(dj), max(du)
            log(f"[{kind}] ours variant {label} ({kw}): build {vm.build_time_s:.2f} s, solve "
                f"median {np.median(vw) * 1e3:.1f} ms, max {np.max(vw) * 1e3:.1f} ms, "
                f"iterations {vi} (sum {sum(vi)}, ipopt {sum(res['ipopt_iter'])}); against ipopt's "
                f"max |dJ|/|J| {max(dj):.1e}, max |du0| {max(du):.1e} of the window")
        shutil.rmtree(cold_dir, ignore_errors=True)
    if not with_dompc:
        return res
    t0 = time.perf_counter()
    ref = DoMpcReference(build_casadi(art), kind, cfg, ipopt.m_value, ipopt.y_off, ipopt.y_sc)
    res["dompc_build_s"] = time.perf_counter() - t0
    dwall, dJ, du, agree, dit = [], [], [], [], []
    for st, sol in zip(states, sols):
        z0, plan, wall, stats = ref.solve(st)
        dwall.append(wall)
        dit.append(int(stats.get("iter_count", 0)))
        J_d = ipopt.evaluate_plan(st, ipopt.unscale_u(plan))
        rel = abs(J_d - sol.cost) / max(1.0, abs(sol.cost))
        dz = float(np.max(np.abs(z0 - mpc.scale_u(sol.u0))))
        dJ.append(rel)
        du.append(dz)
        agree.append(bool(stats.get("success", False)) and sol.success
                     and rel <= REL_TOL and dz <= U_TOL)
    dwall = np.array(dwall)
    res.update(dompc_ms=dwall * 1e3, rel_obj_diff=np.array(dJ), u0_diff=np.array(du),
               agree=np.array(agree))
    log(f"[{kind}] do-mpc: setup {res['dompc_build_s']:.2f} s; make_step median "
        f"{np.median(dwall) * 1e3:.1f} ms, max {np.max(dwall) * 1e3:.1f} ms, iterations {dit} "
        f"({ref.mpc.n_opt_x} variables); same optimum "
        f"(|dJ|/|J| <= {REL_TOL:g} and |du0| <= {U_TOL:g} of the window) in "
        f"{int(np.sum(agree))}/{len(agree)} states (max |dJ|/|J| {np.max(dJ):.2e}, "
        f"max |du0| {np.max(du):.2e}); speed-up of ours (median) {np.median(dwall) / np.median(walls):.1f}x")
    return res


def run(quick: bool = False, kinds=KINDS, log=None,
        variants=None) -> List[Tuple[str, float, str]]:
    """``variants``: labels of VARIANTS (None: all of them, none with ``quick``)."""
    log = log or (lambda s: print(s, file=sys.stderr))
    _quiet()
    n_states = 8 if quick else 20
    if variants is None:
        variants = () if quick else tuple(VARIANTS)
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise ValueError(f"MPC benchmark: unknown variants {unknown}; known: {sorted(VARIANTS)}")
    out: List[Tuple[str, float, str]] = []
    for kind in kinds:
        r = bench_kind(kind, n_states, with_dompc=kind in ("cqr", "bll"), log=log,
                       variants=tuple(variants))
        out.append((f"mpc_solve_ms_median_{kind}", float(np.median(r["ours_ms"])), "ms"))
        out.append((f"mpc_solve_ms_max_{kind}", float(np.max(r["ours_ms"])), "ms"))
        out.append((f"mpc_ipopt_solve_ms_median_{kind}", float(np.median(r["ipopt_ms"])), "ms"))
        out.append((f"mpc_ipopt_solve_ms_max_{kind}", float(np.max(r["ipopt_ms"])), "ms"))
        out.append((f"mpc_speedup_vs_ipopt_{kind}", float(np.median(r["ipopt_ms"]) / np.median(r["ours_ms"])), "x"))
        out.append((f"mpc_same_optimum_share_{kind}", float(np.mean(r["same_optimum"])), "-"))
        out.append((f"mpc_optimum_rel_dj_max_{kind}", r["max_dj"], "-"))
        out.append((f"mpc_optimum_du0_max_{kind}", r["max_du"], "-"))
        out.append((f"mpc_sqp_fallbacks_{kind}", float(r["sqp_fallbacks"]), "-"))
        out.append((f"mpc_sqp_iterations_median_{kind}", r["sqp_iterations_median"], "-"))
        out.append((f"mpc_ms_per_iteration_{kind}", r["sqp_ms_per_iteration"], "ms"))
        for part in ("linearisation", "hessian", "qp", "line_search", "python"):
            out.append((f"mpc_part_ms_median_{kind}_{part}", r[f"sqp_part_{part}_ms"], "ms"))
        for part in ("python", "functions", "ipopt"):
            out.append((f"mpc_ipopt_part_ms_median_{kind}_{part}", r[f"part_{part}_ms"], "ms"))
        out.append((f"mpc_ipopt_ms_per_iteration_{kind}", r["ms_per_iteration"], "ms"))
        out.append((f"mpc_build_s_{kind}", r["build_s"], "s"))
        out.append((f"mpc_build_s_{kind}_ipopt", r["build_ipopt_s"], "s"))
        if "dompc_ms" in r:
            out.append((f"mpc_dompc_solve_ms_median_{kind}", float(np.median(r["dompc_ms"])), "ms"))
            out.append((f"mpc_speedup_vs_dompc_{kind}",
                        float(np.median(r["dompc_ms"]) / np.median(r["ours_ms"])), "x"))
            out.append((f"mpc_dompc_same_optimum_share_{kind}", float(np.mean(r["agree"])), "-"))
        names = {"genericAD": "generic_ad"}
        for label in variants:
            name = f"{kind}_{names.get(label, label)}"
            out.append((f"mpc_solve_ms_median_{name}", float(np.median(r[f"ours_{label}_ms"])), "ms"))
            out.append((f"mpc_ratio_to_default_{name}", float(np.median(r[f"ours_{label}_ms"])
                                                              / np.median(r["ours_ms"])), "x"))
            out.append((f"mpc_optimum_rel_dj_max_{name}", r[f"ours_{label}_dj"], "-"))
            out.append((f"mpc_optimum_du0_max_{name}", r[f"ours_{label}_du"], "-"))
        if "codegen" in variants:
            out.append((f"mpc_codegen_speedup_{kind}", float(np.median(r["ours_ms"]) / np.median(
                r["ours_codegen_ms"])), "x"))
            out.append((f"mpc_build_s_{kind}_codegen_cold", r["codegen_build_cold_s"], "s"))
            out.append((f"mpc_build_s_{kind}_codegen_warm", r["codegen_build_warm_s"], "s"))
    return out


class _Recorder:
    """Stands in for a solver: calls it and keeps every call's inputs."""

    def __init__(self, solver):
        self.solver, self.calls = solver, []

    def __call__(self, **args):
        self.calls.append({k: np.array(v, dtype=float, copy=True) for k, v in args.items()})
        return self.solver(**args)

    def stats(self):
        return self.solver.stats()


def stage_order_main(kinds, n_states: int = 20, repeats: int = 3) -> int:
    """Does the variable order alone matter to Ipopt + MUMPS?  The default NLP and the same NLP
    permuted into stage order (chain.stage_order, no copies) solved from the SAME inputs (those of
    the default's warm-started benchmark sequence), interleaved; CPU ms median, min over repeats."""
    from sfc_mpc_node.mpc.chain import permuted_solver, stage_order
    _quiet()
    for kind in kinds:
        art, _ = load_model(kind)
        mpc = MultiStageMpc.from_artifact(art, MpcConfig(deadline_s=3600.0))
        rec = _Recorder(mpc._solver)
        mpc._solver = rec
        closed_loop_states(art, mpc, n_states)
        mpc._solver = rec.solver
        px, pg = stage_order(mpc.transcription)
        perm = permuted_solver(mpc, px, pg)
        order = {"x0": px, "lbx": px, "ubx": px, "lam_x0": px, "lbg": pg, "ubg": pg, "lam_g0": pg}
        pargs = [{k: (v[order[k]] if k in order else v) for k, v in a.items()} for a in rec.calls]
        cpu = {"default": [], "stage order": []}
        rest = {"default": [], "stage order": []}         # wall ms per solve outside the NLP functions
        dj = dx = 0.0
        iters = {"default": 0, "stage order": 0}
        for _ in range(repeats):
            t = {"default": [], "stage order": []}
            for a, b in zip(rec.calls, pargs):
                for name, S, arg in (("default", rec.solver, a), ("stage order", perm, b)):
                    c0, w0 = time.process_time(), time.perf_counter()
                    r = S(**arg)
                    t[name].append(time.process_time() - c0)
                    st = S.stats()
                    fn = sum(v for k, v in st.items() if k.startswith("t_wall_nlp"))
                    rest[name].append((time.perf_counter() - w0 - fn) * 1e3)
                    iters[name] += int(st["iter_count"])
                    if name == "default":
                        fa, xa = float(r["f"]), np.asarray(r["x"]).ravel()
                    else:
                        xb = np.asarray(r["x"]).ravel()[np.argsort(px)]
                        dj = max(dj, abs(float(r["f"]) - fa) / max(1.0, abs(fa)))
                        dx = max(dx, float(np.max(np.abs(xb - xa))))
            for name in cpu:
                cpu[name].append(float(np.median(t[name])) * 1e3)
        d, s_ = min(cpu["default"]), min(cpu["stage order"])
        print(f"[{kind}] {len(rec.calls)} solves x {repeats}, load {os.getloadavg()[0]:.1f}: iterations default "
              f"{iters['default'] // repeats}, stage order {iters['stage order'] // repeats}; max |dJ|/|J| {dj:.1e}, "
              f"max |dx| {dx:.1e}")
        print(f"mpc_stage_order_cpu_ms_median_{kind}: {s_:.2f} ms (default {d:.2f} ms, ratio {s_ / d:.3f})")
        ra, rb = float(np.median(rest["default"])), float(np.median(rest["stage order"]))
        print(f"mpc_stage_order_ipopt_part_ms_median_{kind}: {rb:.2f} ms (default {ra:.2f} ms, ratio {rb / ra:.3f}; "
              f"wall outside the NLP functions: MUMPS, Ipopt, the interface)")
    return 0


def chain_qp_main(kinds) -> int:
    """What one QP on the stacked chain costs a Riccati-based solver (the step an RTI / SQP variant
    would take per sample): hpipm against Ipopt + MUMPS on a QP of the chain's dimensions."""
    from sfc_mpc_node.mpc.chain import qp_probe
    for kind in kinds:
        art, _ = load_model(kind)
        stages = MultiStageMpc.from_artifact(art, MpcConfig(shooting="chain")).transcription.stages
        r = qp_probe(stages)
        print(f"[{kind}] chain QP: {r['variables']} variables, nx {stages[0]}, nu {stages[1][:-1]}")
        for name in ("hpipm", "ipopt"):
            v = r[name]
            print(f"mpc_chain_qp_cpu_ms_{kind}_{name}: {v['cpu_ms']:.1f} ms (cost {v['cost']:.10g}, iterations "
                  f"{v['iterations']}, status {v['status']})")
        if r["hpipm"]["iterations"] > 0:
            print(f"mpc_chain_qp_cpu_ms_per_iteration_{kind}_hpipm: "
                  f"{r['hpipm']['cpu_ms'] / r['hpipm']['iterations']:.2f} ms")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--kinds", default="nn,cqr,bll")
    ap.add_argument("--variants", default=None,
                    help=f"comma-separated, of {','.join(VARIANTS)} (default: all; none with --quick)")
    ap.add_argument("--chain-qp", action="store_true",
                    help="only: hpipm and Ipopt on a QP of the stacked chain's stage dimensions (chain.qp_probe)")
    ap.add_argument("--stage-order", action="store_true",
                    help="only: Ipopt on the default NLP and on it permuted into stage order, same inputs")
    a = ap.parse_args(argv)
    if a.stage_order:
        return stage_order_main(tuple(a.kinds.split(",")))
    if a.chain_qp:
        return chain_qp_main(tuple(a.kinds.split(",")))
    variants = None if a.variants is None else tuple(v for v in a.variants.split(",") if v)
    for name, value, unit in run(a.quick, tuple(a.kinds.split(",")), log=print, variants=variants):
        print(f"{name}: {value:.6g} {unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
