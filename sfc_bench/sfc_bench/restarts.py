"""What a node's crash costs the loop: ``sfc run --kill ROLE:STEP`` through the experiment API.

Case study 1 with the CQR MPC (60 control steps, quick: 30), each restartable role (the MPC, the
estimator: sfc_contract.graph.RESTART_POLICIES) SIGKILLed at plant step 20, two seeds; the run goes
on and its verdict names the restart. Per role, the median over the seeds of:

``restart_held_steps_<role>``      steps the plant held while the restarted node was away (the
                                   issue's target: MPC <= 2 on case study 1, lockstep timeout 10 s)
``restart_fallbacks_<role>``       fallback setpoints over the run (the estimator's refilled history)
``restart_wall_s_<role>``          wall seconds from the kill being seen to the new process started
                                   (the policy's delay, 5 s, plus the supervisor's 0.2 s poll)
``restart_accepted_<role>``        share of the runs the verdict accepted (1 expected)
``restart_run_wall_ratio_<role>``  the run's wall time over the uninterrupted run's (same seed)
"""
from __future__ import annotations

import statistics
import tempfile

ROLES = ("mpc", "estimator")
KILL_STEP = 20


def _run(out: str, seed: int, steps: int, kill: str = ""):
    from sfc_experiments import RunRequest, run_experiment
    from sfc_experiments.request import Fault
    from sfc_ros.launcher import allocate_domain, release_domain

    faults = (Fault("kill_node", f"--kill {kill}:{KILL_STEP}", at_step=KILL_STEP, role=kill),) if kill else ()
    domain = allocate_domain()
    try:
        return run_experiment(RunRequest(scenario="case_study_1", model="cqr", out=out, seed=seed,
                                         control_steps=steps, domain_id=domain, quiet=True, faults=faults,
                                         analyze=False))
    finally:
        release_domain(domain)


def run(quick: bool = False) -> list:
    steps = 30 if quick else 60
    seeds = (1,) if quick else (1, 2)
    per: dict = {r: {"held": [], "fallbacks": [], "wall": [], "accepted": [], "ratio": []} for r in ROLES}
    with tempfile.TemporaryDirectory(prefix="sfc_bench_restarts_") as tmp:
        for seed in seeds:
            base = _run(f"{tmp}/base_{seed}", seed, steps)
            for role in ROLES:
                res = _run(f"{tmp}/{role}_{seed}", seed, steps, kill=role)
                r = per[role]
                r["held"].append(res.verdict.restart_held_steps)
                r["fallbacks"].append(res.verdict.fallbacks)
                r["wall"].extend(x.restarted_wall_s - x.died_wall_s for x in res.restarts)
                r["accepted"].append(1.0 if res.verdict.accepted and res.restarts else 0.0)
                r["ratio"].append(res.wall_s / base.wall_s)
    out = []
    for role, r in per.items():
        out += [(f"restart_held_steps_{role}", statistics.median(r["held"]), "steps"),
                (f"restart_fallbacks_{role}", statistics.median(r["fallbacks"]), "setpoints"),
                (f"restart_wall_s_{role}", statistics.median(r["wall"]) if r["wall"] else float("nan"), "s"),
                (f"restart_accepted_{role}", statistics.mean(r["accepted"]), "share"),
                (f"restart_run_wall_ratio_{role}", statistics.median(r["ratio"]), "x")]
    return out


if __name__ == "__main__":
    for name, value, unit in run(quick=False):
        print(f"{name}: {value:g} {unit}")
