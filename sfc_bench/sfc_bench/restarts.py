"""What a node's crash costs the loop: ``sfc run --kill ROLE:STEP`` through the experiment API.

Case study 1 with the CQR MPC (60 control steps, quick: 30), each restartable role (the MPC, the
estimator, the plant: sfc_contract.graph.RESTART_POLICIES) SIGKILLed at plant step 20, two seeds;
the run goes on and its verdict names the restart. Per role, the median over the seeds of:

``restart_held_steps_<role>``      steps the plant held while the restarted node was away (the
                                   issue's target: MPC <= 2 on case study 1, lockstep timeout 10 s)
``restart_fallbacks_<role>``       fallback setpoints over the run (the estimator's refilled history)
``restart_wall_s_<role>``          wall seconds from the kill being seen to the new process started
                                   (the policy's delay, 5 s, plus the supervisor's 0.2 s poll)
``restart_accepted_<role>``        share of the runs the verdict accepted (1 expected)
``restart_run_wall_ratio_<role>``  the run's wall time over the uninterrupted run's (same seed)
``restart_outlets_differing_<role>`` steps whose outlet in the bag differs from the uninterrupted
                                   run's (the plant resumes from its checkpoint: 0 expected)

And the plant's checkpoint (sfc_plant.checkpoint), in one process on the default scenario's steady
state, interleaved with the plant's steps (200 steps, quick: 60):

``checkpoint_ms_per_step``         median wall ms of one checkpoint write
``plant_step_ms``                  median wall ms of one plant step (one 50 s sample simulated)
``checkpoint_share_of_step``       median over the steps of checkpoint / step (target <= 0.05)
"""
from __future__ import annotations

import statistics
import tempfile

ROLES = ("mpc", "estimator", "plant")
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
    per: dict = {r: {"held": [], "fallbacks": [], "wall": [], "accepted": [], "ratio": [], "differ": []}
                 for r in ROLES}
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
                r["differ"].append(_outlets_differing(f"{tmp}/base_{seed}", f"{tmp}/{role}_{seed}"))
    out = []
    for role, r in per.items():
        out += [(f"restart_held_steps_{role}", statistics.median(r["held"]), "steps"),
                (f"restart_fallbacks_{role}", statistics.median(r["fallbacks"]), "setpoints"),
                (f"restart_wall_s_{role}", statistics.median(r["wall"]) if r["wall"] else float("nan"), "s"),
                (f"restart_accepted_{role}", statistics.mean(r["accepted"]), "share"),
                (f"restart_run_wall_ratio_{role}", statistics.median(r["ratio"]), "x"),
                (f"restart_outlets_differing_{role}", statistics.median(r["differ"]), "steps")]
    return out + checkpoint_cost(60 if quick else 200)


def _outlets_differing(base: str, other: str) -> int:
    """Steps whose outlet (what the plant measured; the signature aside) differs between two bags,
    a step missing from one of them included."""
    from sfc_bags.reader import open_bag

    def outlets(path):
        return {m.step: (m.header.stamp.sec, m.header.stamp.nanosec, m.t_pm_k, m.t_tm_k, m.c_pm_kgkg,
                         m.d10_m, m.d50_m, m.d90_m, m.particle_count)
                for _, m in open_bag(path).decoded(["/sfc/plant/outlet"])}

    a, b = outlets(base), outlets(other)
    return sum(a.get(k) != b.get(k) for k in set(a) | set(b))


def checkpoint_cost(steps: int) -> list:
    """The plant's checkpoint write against its step, interleaved in one process."""
    import time

    import numpy as np

    from sfc_contract.scenario import DEFAULT_SCENARIO, load_scenario
    from sfc_plant import lockstep as ls
    from sfc_plant.checkpoint import PlantCheckpointer
    from sfc_plant.config import PlantNodeConfig, build_runner

    plant = load_scenario(DEFAULT_SCENARIO).plant_parameters()
    with tempfile.TemporaryDirectory(prefix="sfc_bench_checkpoint_") as tmp:
        cfg = PlantNodeConfig(**dict(plant, checkpoint_file=f"{tmp}/plant.checkpoint"))
        loop = ls.PlantLoop(cfg, build_runner(cfg))
        ck = PlantCheckpointer(cfg.checkpoint_file)
        ck(loop)                                    # first touch of the mapping
        step_s, ck_s = [], []
        for _ in range(steps):
            w0 = time.perf_counter()
            loop.runner.advance(loop.runner.applied)
            w1 = time.perf_counter()
            ck(loop)
            w2 = time.perf_counter()
            step_s.append(w1 - w0)
            ck_s.append(w2 - w1)
        ck.close()
    step_s, ck_s = np.array(step_s), np.array(ck_s)
    return [("checkpoint_ms_per_step", float(1e3 * np.median(ck_s)), "ms"),
            ("plant_step_ms", float(1e3 * np.median(step_s)), "ms"),
            ("checkpoint_share_of_step", float(np.median(ck_s / step_s)), "ratio")]


if __name__ == "__main__":
    for name, value, unit in run(quick=False):
        print(f"{name}: {value:g} {unit}")
