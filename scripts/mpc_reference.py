#!/usr/bin/env python
"""Reference optima of the multi-stage MPC: record them once, check any later solver against them.

    python scripts/mpc_reference.py record [--out FILE] [--objectives tracking]
                                                            # Ipopt's optima -> FILE (the sections named)
    python scripts/mpc_reference.py check  [--ref FILE]     # re-solve with the default solver, compare,
                                                            # exit 1 on a mismatch
    python scripts/mpc_reference.py check --no-case-study --config '{"solver": "ipopt", "shooting": "chain"}'
                                                            # the same for a non-default MpcConfig

What is stored (default tests/support/mpc_reference.json), with the digest of each shipped
artifact so that a retrained model is reported instead of compared:

* the benchmark sequence (``sfc_bench.mpc.closed_loop_states``, 20 states per kind, NN /
  CQR / BLL), for the economic objective (``bench``) and the tracking one (``bench_tracking``):
  every NARX state and Ipopt's warm-started solution of it (first move u0, cost, iterations), the
  reference (recorded with ``solver: ipopt``, MultiStageMpc).  ``check`` re-solves the STORED
  states in the same order with the same warm start by the configured solver (default: the
  condensed SQP), so both solvers see identical inputs;
* case study 1 in process (``sfc_experiments.inprocess.run_inprocess``, 150 steps, CQR): the applied
  setpoints and the cost of every step.  A closed loop feeds every solution back, so ``check``
  compares the whole trajectory.

Criterion (issue 19): |dJ| / max(1, |J|) <= 1e-6 and |du0| <= 1e-6 of the operating window per
state; case study 1's whole trajectory (the differences add up through the plant) to 1e-5.

The solves run with the wall-clock deadline (``deadline_s``) raised to an hour: on a loaded machine
a solve past the default 5 s ends early (a fallback in closed loop) and the comparison would show
the load, not the solver.  The deadline changes nothing else (recorded: every solve succeeded).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _sub in ("sfc_contract", "sfc_ros", "sfc_plant", "sfc_estimator", "sfc_mpc_node", "sfc_cli", "sfc_experiments",
             "sfc_bags", "sfc_bench"):
    sys.path.insert(0, os.path.join(ROOT, _sub))

DEFAULT_REF = os.path.join(ROOT, "tests", "support", "mpc_reference.json")
from sfc_mpc_node.surrogate.artifact import KINDS  # noqa: E402  (after the path set-up)

#: objective -> the reference file's section of its benchmark sequences
SECTIONS = {"economic": "bench", "tracking": "bench_tracking"}
N_STATES = 20
DEADLINE_S = 3600.0
J_TOL = 1e-6
U_TOL = 1e-6
#: case study 1's closed loop, a solver against another: each step's optimum agrees to the criterion
#: above, but a closed loop feeds every difference back through the plant, so they add up along the
#: 150 steps (measured, the condensed SQP against Ipopt: |du| 2.6e-7 at the median step, growing
#: to 1.25e-6 at the last; Ipopt's own tol is 1e-6): the trajectory is held to 1e-5
CS_TOL = 1e-5


def _digest(kind: str) -> str:
    from sfc_contract import paths
    return hashlib.sha256(paths.model_path(kind).read_bytes()).hexdigest()[:16]


def _window():
    from sfc_mpc_node.mpc import MpcConfig
    lo, hi = MpcConfig().bounds()
    return np.array(hi) - np.array(lo)


def bench_sequence(kind: str, objective: str = "economic") -> dict:
    """Ipopt's optima (the reference) along the benchmark sequence."""
    from sfc_bench.mpc import closed_loop_states, load_model

    from sfc_mpc_node.mpc import MpcConfig, MultiStageMpc
    art, _ = load_model(kind)
    mpc = MultiStageMpc.from_artifact(art, MpcConfig(deadline_s=DEADLINE_S, solver="ipopt", objective=objective))
    states, sols, _ = closed_loop_states(art, mpc, N_STATES)
    return {"digest": _digest(kind),
            "states": [{"y_history": s.y_history.tolist(), "u_history": s.u_history.tolist(),
                        "w_cryst": float(s.w_cryst), "step": int(s.step)} for s in states],
            "u0": [sol.u0.tolist() for sol in sols], "cost": [float(sol.cost) for sol in sols],
            "iterations": [int(sol.iterations) for sol in sols],
            "success": [bool(sol.success) for sol in sols]}


def resolve_sequence(kind: str, ref: dict, config=None):
    """Our solutions of the stored states, warm-started in order (u0 (n, 3), cost (n,), iterations)."""
    from sfc_bench.mpc import load_model

    from sfc_contract.narx import NarxState
    from sfc_mpc_node.mpc import MpcConfig, build_mpc
    art, _ = load_model(kind)
    mpc = build_mpc(art, config or MpcConfig(deadline_s=DEADLINE_S))
    u0, cost, iters, used = [], [], [], []
    for s in ref["states"]:
        st = NarxState(y_history=np.array(s["y_history"]), u_history=np.array(s["u_history"]),
                       w_cryst=s["w_cryst"], step=s["step"])
        sol = mpc.solve(st)
        u0.append(sol.u0)
        cost.append(sol.cost)
        iters.append(sol.iterations)
        used.append(sol.solver_used)
    mpc.solvers_used = used
    return np.array(u0), np.array(cost), iters, mpc


def case_study_1(solver: str = None, tol: float = None) -> dict:
    """Case study 1 in process with mpc.yaml (``solver`` / Ipopt's ``tol`` and ``acceptable_tol``
    replacing its values when given)."""
    import re
    import tempfile

    from sfc_contract import paths
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.inprocess import run_inprocess
    text = paths.bringup_file("config", "mpc.yaml").read_text()
    text, n = re.subn(r"^(\s*deadline_s:)\s*[0-9.eE+-]+", rf"\g<1> {DEADLINE_S}", text, flags=re.M)
    assert n == 1, "mpc.yaml: no deadline_s"
    if solver:
        text, n = re.subn(r"^(\s*solver:)\s*\S+", rf"\g<1> {solver}", text, flags=re.M)
        assert n == 1, "mpc.yaml: no solver"
    if tol:
        text, n = re.subn(r"^(\s*(acceptable_)?tol:)\s*\S+", rf"\g<1> {tol:.1e}", text, flags=re.M)
        assert n == 2, "mpc.yaml: no tol / acceptable_tol"
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        f.write(text)
    try:
        run = run_inprocess(load_scenario("case_study_1"), "cqr", params_files={"mpc": f.name})
    finally:
        os.unlink(f.name)
    d = run.diagnostics
    return {"digest": _digest("cqr"), "steps": len(d),
            "q_m3s": [[x["q_pm_m3s"], x["q_tm_m3s"], x["q_air_m3s"]] for x in d],
            "cost": [x["cost"] for x in d], "fallback": [bool(x["fallback"]) for x in d],
            "solve_time_s": [x["solve_time_s"] for x in d], "wall_s": run.wall_s}


def rel_dj(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    both_nan = np.isnan(a) & np.isnan(b)
    return np.where(both_nan, 0.0, np.abs(a - b) / np.maximum(1.0, np.abs(b)))


def record(out: str, objectives=tuple(SECTIONS), with_case_study: bool = True) -> int:
    """Ipopt's optima into ``out``: the sections of ``objectives`` (and case study 1) are replaced,
    the rest of an existing file is kept."""
    ref = {"criterion": {"rel_cost": J_TOL, "u0_of_window": U_TOL}}
    if os.path.isfile(out):
        with open(out) as f:
            ref.update(json.load(f))
    for objective in objectives:
        section = ref[SECTIONS[objective]] = {}
        for kind in KINDS:
            t0 = time.perf_counter()
            section[kind] = bench_sequence(kind, objective)
            print(f"[{kind}, {objective}] {N_STATES} states recorded ({time.perf_counter() - t0:.1f} s)")
    if with_case_study:
        t0 = time.perf_counter()
        ref["case_study_1"] = case_study_1(solver="ipopt")
        print(f"[case study 1] {ref['case_study_1']['steps']} steps recorded ({time.perf_counter() - t0:.1f} s)")
    with open(out, "w") as f:
        json.dump(ref, f, indent=1)
    print(f"wrote {out}")
    return 0


def check(path: str, with_case_study: bool = True, config: dict = None) -> int:
    """``config``: MpcConfig fields for the bench sequences (the case study runs mpc.yaml's)."""
    from sfc_mpc_node.mpc import MpcConfig
    with open(path) as f:
        ref = json.load(f)
    win = _window()
    cfg = MpcConfig(**{"deadline_s": DEADLINE_S, **(config or {})})
    bad = 0
    for objective, section in SECTIONS.items():
        if section not in ref:
            print(f"[{objective}] no reference recorded (record --objectives {objective})")
            bad += 1
            continue
        for kind in KINDS:
            r = ref[section][kind]
            if r["digest"] != _digest(kind):
                print(f"[{kind}, {objective}] the shipped artifact changed since the reference was recorded: "
                      "not compared")
                continue
            u0, cost, iters, mpc = resolve_sequence(kind, r, cfg.replace(objective=objective))
            dj = float(np.max(rel_dj(cost, r["cost"])))
            du = float(np.max(np.abs(u0 - np.array(r["u0"])) / win))
            ok = dj <= J_TOL and du <= U_TOL
            bad += not ok
            used = sorted(set(mpc.solvers_used))
            print(f"[{kind}, {objective}] {len(cost)} states by {'/'.join(used)}: max |dJ|/|J| {dj:.2e}, max |du0| "
                  f"{du:.2e} of the window, iterations {iters} (reference {r['iterations']}): "
                  f"{'same optimum' if ok else 'DIFFERENT'}")
    if with_case_study and "case_study_1" in ref:
        r = ref["case_study_1"]
        if r["digest"] != _digest("cqr"):
            print("[case study 1] the shipped cqr artifact changed: not compared")
        else:
            now = case_study_1()
            dj = float(np.max(rel_dj(now["cost"], r["cost"])))
            du = float(np.max(np.abs(np.array(now["q_m3s"]) - np.array(r["q_m3s"])) / win))
            same_fb = now["fallback"] == r["fallback"]
            ok = dj <= CS_TOL and du <= CS_TOL and same_fb and now["steps"] == r["steps"]
            bad += not ok
            print(f"[case study 1] {now['steps']} steps: max |dJ|/|J| {dj:.2e}, max |du| {du:.2e} of the "
                  f"window, fallbacks equal {same_fb}; wall {now['wall_s']:.1f} s (reference "
                  f"{r['wall_s']:.1f} s): {'same trajectory' if ok else 'DIFFERENT'}")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--out", default=DEFAULT_REF)
    r.add_argument("--objectives", default=",".join(SECTIONS), help="comma-separated: economic,tracking")
    r.add_argument("--no-case-study", action="store_true")
    c = sub.add_parser("check")
    c.add_argument("--ref", default=DEFAULT_REF)
    c.add_argument("--no-case-study", action="store_true")
    c.add_argument("--config", default="{}", help="MpcConfig fields as JSON for the bench sequences")
    a = ap.parse_args(argv)
    if a.cmd == "record":
        return record(a.out, tuple(o for o in a.objectives.split(",") if o), not a.no_case_study)
    return check(a.ref, not a.no_case_study, json.loads(a.config))


if __name__ == "__main__":
    sys.exit(main())
