#!/usr/bin/env python
"""The SQP's QPs solved by library QP solvers: which of them would fit the MPC's budget?

    python scripts/qp_libraries.py [--kind cqr] [--states 20] [--budget-s 30]

The condensed SQP (``sfc_mpc_node.mpc.sqp``) solves one QP per iteration,

    min 1/2 d'Hd + g'd + pen * sum max(0, A d - b)   over   lo <= d <= hi,

by its own dual active-set method (``sfc_mpc_node.mpc.qp``), warm-started with the last
iteration's multipliers and working set.  This script records every QP of the benchmark sequence
(``sfc_bench.mpc.closed_loop_states``, the controller's warm start along it), then solves
each again with every library solver installed, in the slack form they all take,

    min 1/2 d'Hd + g'd + pen * sum s   s.t.  A d - s <= b,  s >= 0,  lo <= d <= hi,

and prints, per solver, the mean and median time per QP, how many reached the same optimum
(|dJ| / max(1, |J|) <= 1e-6 against the project's QP) and how many failed.  The libraries are not
dependencies of the project; those absent are named and skipped:

    pip install daqp proxsuite piqp         # qpOASES comes with casadi (requirements.txt)

Every solver gets the same QPs in the same order; each is given ``--budget-s`` seconds in all and
stops there (the QPs it reached are reported).  BLAS runs on one thread, as in the controller.
Exit status: 0 when every installed solver ran, 1 when the recorded QPs could not be built.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _sub in ("sfc_contract", "sfc_mpc_node", "sfc_bench"):
    sys.path.insert(0, os.path.join(ROOT, _sub))

J_TOL = 1e-6


def record_qps(kind: str, n_states: int):
    """Every QP the SQP solves along the benchmark sequence, with the project's answer to it."""
    from sfc_mpc_node.mpc import bench, build_mpc, sqp
    from sfc_mpc_node.mpc.config import MpcConfig

    art, _ = bench.load_model(kind)
    mpc = build_mpc(art, MpcConfig(deadline_s=3600.0))
    qps = []
    inner = sqp.solve_soft_box_qp

    def recording(L, g, A, b, pen, lo, hi, lam0=None, bounds0=None, **kw):
        t0 = time.perf_counter()
        res = inner(L, g, A, b, pen, lo, hi, lam0, bounds0, **kw)
        wall = time.perf_counter() - t0
        qps.append({"H": L @ L.T, "L": L.copy(), "g": g.copy(), "A": A.copy(), "b": b.copy(),
                    "pen": pen.copy(), "lo": lo.copy(), "hi": hi.copy(),
                    "lam0": None if lam0 is None else np.array(lam0, dtype=float),
                    "bounds0": None if bounds0 is None else np.array(bounds0), "d": res.d.copy(),
                    "lam": res.lam_soft.copy(), "ok": res.ok, "wall_warm": wall})
        return res

    sqp.solve_soft_box_qp = recording
    try:
        bench.closed_loop_states(art, mpc, n_states)
    finally:
        sqp.solve_soft_box_qp = inner
    return qps


def l1_objective(q, d):
    r = q["A"] @ d - q["b"]
    return float(0.5 * d @ q["H"] @ d + q["g"] @ d + q["pen"] @ np.maximum(r, 0.0))


def slack_form(q):
    """(P, c, G, h, xl, xu) of the slack form: x = [d, s], G x <= h."""
    n, m = q["g"].size, q["b"].size
    P = np.zeros((n + m, n + m))
    P[:n, :n] = q["H"]
    c = np.concatenate([q["g"], q["pen"]])
    G = np.hstack([q["A"], -np.eye(m)])
    xl = np.concatenate([q["lo"], np.zeros(m)])
    xu = np.concatenate([q["hi"], np.full(m, np.inf)])
    return P, c, G, q["b"], xl, xu


@contextlib.contextmanager
def _stdout_silenced():
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            with contextlib.redirect_stdout(io.StringIO()):   # CasADi writes through sys.stdout
                yield
        finally:
            import ctypes

            ctypes.CDLL(None).fflush(None)      # C's buffered stdout goes to /dev/null, not later
            os.dup2(saved, 1)
            os.close(saved)


# --- one routine per solver: (prepare(qps) -> state, solve(state, q) -> d or None) ---------------------

def ours_warm():
    from sfc_mpc_node.mpc.qp import solve_soft_box_qp

    def solve(_, q):
        r = solve_soft_box_qp(q["L"], q["g"], q["A"], q["b"], q["pen"], q["lo"], q["hi"], q["lam0"], q["bounds0"])
        return r.d if r.ok else None
    return None, solve


def ours_cold():
    from sfc_mpc_node.mpc.qp import solve_soft_box_qp

    def solve(_, q):
        r = solve_soft_box_qp(q["L"], q["g"], q["A"], q["b"], q["pen"], q["lo"], q["hi"])
        return r.d if r.ok else None
    return None, solve


def daqp_solver():
    from ctypes import c_int

    import daqp  # ImportError -> absent

    def solve(_, q):
        # DAQP's dual active-set method needs H positive definite: the slacks get its proximal
        # regularisation (eps_prox), the rest is the same QP
        P, c, G, h, xl, xu = slack_form(q)
        nv, m = c.size, h.size
        A = np.vstack([np.eye(nv), G])
        bu = np.concatenate([np.minimum(xu, 1e30), h])
        bl = np.concatenate([xl, np.full(m, -1e30)])
        sense = np.zeros(nv + m, dtype=c_int)
        x, _, flag, _ = daqp.solve(P + 1e-9 * np.eye(nv), c, A, bu, bl, sense)
        return np.asarray(x[:q["g"].size]) if flag >= 1 else None
    return None, solve


def proxsuite_solver():
    import proxsuite
    state = {"qp": None}

    def solve(st, q):
        P, c, G, h, xl, xu = slack_form(q)
        nv, m = c.size, h.size
        C = np.vstack([G, np.eye(nv)])
        lo = np.concatenate([np.full(m, -1e20), xl])
        up = np.concatenate([h, np.minimum(xu, 1e20)])
        if state["qp"] is None:
            qp = proxsuite.proxqp.dense.QP(nv, 0, m + nv)
            qp.settings.eps_abs = 1e-9
            qp.settings.verbose = False
            qp.init(P, c, None, None, C, lo, up)
            state["qp"] = qp
        else:          # the next QP warm-started from the last one's solution
            qp = state["qp"]
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.update(P, c, None, None, C, lo, up)
        qp.solve()
        ok = qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        return np.array(qp.results.x[:q["g"].size]) if ok else None
    return state, solve


def piqp_solver():
    import piqp

    def solve(_, q):
        P, c, G, h, xl, xu = slack_form(q)
        s = piqp.DenseSolver()
        s.settings.verbose = False
        s.setup(P, c, G=G, h_u=h, x_l=xl, x_u=np.minimum(xu, 1e30))
        status = s.solve()
        return np.array(s.result.x[:q["g"].size]) if status == piqp.PIQP_SOLVED else None
    return None, solve


def qpoases_solver():
    import casadi as ca
    state = {"S": None}

    def solve(st, q):
        P, c, G, h, xl, xu = slack_form(q)
        with _stdout_silenced():      # qpOASES prints its licence banner on stdout
            if state["S"] is None:
                # CasADi's qpOASES interface hot-starts every call after the first (same sparsity)
                state["S"] = ca.conic("S", "qpoases", {"h": ca.DM(np.ones_like(P)).sparsity(),
                                                        "a": ca.DM(np.ones_like(G)).sparsity()},
                                      {"printLevel": "none", "error_on_fail": False})
            r = state["S"](h=P, g=c, a=G, lba=-np.inf, uba=h, lbx=xl, ubx=xu)
        if not state["S"].stats().get("success", False):
            return None
        return np.array(r["x"]).ravel()[:q["g"].size]
    return state, solve


SOLVERS = [("ours, warm (the controller's)", ours_warm), ("ours, cold", ours_cold), ("DAQP", daqp_solver),
           ("proxsuite dense, warm", proxsuite_solver), ("PIQP dense", piqp_solver),
           ("qpOASES (CasADi conic, hot start)", qpoases_solver)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="cqr", choices=("nn", "cqr", "bll"))
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--budget-s", type=float, default=30.0, help="seconds per solver, in all")
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        try:
            qps = record_qps(args.kind, args.states)
        except Exception as exc:  # noqa: BLE001 - the report names it
            print(f"qp_libraries: the QPs could not be recorded: {exc}", file=sys.stderr)
            return 1
        n, m = qps[0]["g"].size, qps[0]["b"].size
        print(f"{len(qps)} QPs of the {args.kind} benchmark sequence ({args.states} states): {n} flows, {m} soft "
              f"d90 rows (slack form: {n + m} variables); load {os.getloadavg()[0]:.1f}")
        print(f"{'solver':38s} {'solved':>8s} {'same opt.':>9s} {'mean ms':>8s} {'median ms':>9s} {'max ms':>7s}")
        for name, make in SOLVERS:
            try:
                state, solve = make()
            except ImportError as exc:
                print(f"{name:38s} not installed ({exc.name})")
                continue
            walls, same, failed = [], 0, 0
            start = time.perf_counter()
            for q in qps:
                if time.perf_counter() - start > args.budget_s:
                    break
                t0 = time.perf_counter()
                try:
                    d = solve(state, q)
                except Exception:  # noqa: BLE001 - a library's failure on one QP is counted, not fatal
                    d = None
                walls.append(time.perf_counter() - t0)
                if d is None or not np.all(np.isfinite(d)):
                    failed += 1
                    continue
                j_ref, j = l1_objective(q, q["d"]), l1_objective(q, np.clip(d, q["lo"], q["hi"]))
                same += abs(j - j_ref) / max(1.0, abs(j_ref)) <= J_TOL
            w = np.array(walls) * 1e3
            reached = "" if len(walls) == len(qps) else f"  (budget: {len(walls)} of {len(qps)} QPs)"
            print(f"{name:38s} {len(walls) - failed:>8d} {same:>9d} {w.mean():8.2f} {np.median(w):9.2f} "
                  f"{w.max():7.2f}{reached}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
