"""What a node's crash costs the loop: the kill matrix, ``sfc run --kill ROLE:STEP`` through the
experiment API.

Case study 1 with the CQR MPC (40 control steps; quick: 20, one seed, the mid-run point only):
each role (sfc_contract.graph.RESTART_POLICIES: the MPC, the estimator, the plant, the recorder,
the bridge) SIGKILLed when the plant publishes step 0 (start-up), the middle step (mid-run) and the
step before the last (the last steps), seeds 1 and 2, each run compared with the uninterrupted run
of its seed. Per role, over its runs:

``restart_held_steps_<role>``        median steps the plant held while the restarted node was away
                                     (targets: 0 for every role but the MPC, MPC <= 2)
``restart_fallbacks_<role>``         median fallback setpoints over the run
``restart_wall_s_<role>``            median wall s from the kill being seen to the new process
                                     started (the policy's delay, 5 s, and the 0.2 s poll)
``restart_samples_lost_<role>``      the most per-step samples (outlet, NARX state, setpoint,
                                     applied setpoint) the bag misses in any run (target 0)
``restart_outlets_differing_<role>`` the most steps whose outlet differs from the uninterrupted
                                     run's in any run (0 for all but the MPC, whose held steps
                                     change the flows)
``restart_accepted_<role>``          share of the runs the verdict accepted, the restart named (1)
``restart_run_wall_ratio_<role>``    median wall time over the uninterrupted run's

And the plant's checkpoint (sfc_plant.checkpoint), in one process on the default scenario's steady
state, interleaved with the plant's steps (200 steps, quick: 60):

``checkpoint_ms_per_step``           mean wall ms of the checkpoint per step: a step record each
                                     step, a snapshot of the whole state every 25 (amortised)
``checkpoint_snapshot_ms``           median wall ms of one snapshot
``checkpoint_record_ms``             median wall ms of one step record
``plant_step_ms``                    mean wall ms of one plant step (one 50 s sample simulated)
``checkpoint_share_of_step``         checkpoint_ms_per_step / plant_step_ms (target <= 0.05)
``loop_step_ms``                     wall ms per lockstep step of the uninterrupted CQR runs (the
                                     plant's throughput line: simulate, publish, estimate, solve)
``checkpoint_share_of_loop_step``    checkpoint_ms_per_step / loop_step_ms

``kill_matrix`` is the same matrix for the slow test (tests/test_restarts.py), on any model.
"""
from __future__ import annotations

import socket
import statistics
import tempfile
from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple

ROLES = ("mpc", "estimator", "plant", "recorder", "bridge")
POINTS = ("start-up", "mid-run", "last steps")


@dataclass
class KillCase:
    """One run of the matrix, against the uninterrupted run of its seed."""

    role: str
    point: str
    seed: int
    step: int
    exit_code: int
    accepted: bool
    reason: str
    restarts: Tuple[str, ...]
    held: int
    fallbacks: int
    samples_lost: int
    outlets_differing: int
    states_differing: int
    answers_differing: int
    restart_wall_s: Optional[float]
    wall_ratio: float

    @property
    def named(self) -> bool:
        return any(r.startswith(f"{self.role} died") for r in self.restarts)

    def line(self) -> str:
        return (f"{self.role} at {self.point} (step {self.step}), seed {self.seed}: exit {self.exit_code}, "
                f"{'accepted' if self.accepted else 'rejected: ' + self.reason}; restarts {list(self.restarts)}; "
                f"held {self.held}, fallbacks {self.fallbacks}, lost {self.samples_lost}, differing outlets "
                f"{self.outlets_differing} / states {self.states_differing} / answers {self.answers_differing}")


def kill_step(point: str, max_steps: int) -> int:
    return {"start-up": 0, "mid-run": max_steps // 2, "last steps": max_steps - 2}[point]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(out: str, model: str, seed: int, steps: int, role: str = "", step: int = 0, live: bool = False):
    from sfc_experiments import RunRequest, run_experiment
    from sfc_experiments.request import Fault
    from sfc_ros.launcher import allocate_domain, release_domain

    faults = (Fault("kill_node", f"--kill {role}:{step}", at_step=step, role=role),) if role else ()
    domain = allocate_domain()
    try:
        return run_experiment(RunRequest(scenario="case_study_1", model=model, out=out, seed=seed,
                                         control_steps=steps, domain_id=domain, quiet=True, faults=faults,
                                         analyze=False, live=live, live_port=_free_port() if live else 8765))
    finally:
        release_domain(domain)


def by_step(bag: str) -> Dict[str, dict]:
    """Kind -> step -> what the bag holds of it (the signature aside: a new process signs anew):
    the plant's outlets, the estimator's NARX states, the applied setpoints."""
    import math

    from sfc_bags.reader import open_bag

    def plain(values):
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in values)

    out: Dict[str, dict] = {"outlet": {}, "state": {}, "applied": {}}
    reader = open_bag(bag)
    for _, m in reader.decoded(["/sfc/plant/outlet"]):
        out["outlet"].setdefault(m.step, plain((m.header.stamp.sec, m.header.stamp.nanosec, m.t_pm_k, m.t_tm_k,
                                                m.c_pm_kgkg, m.d10_m, m.d50_m, m.d90_m, m.particle_count)))
    for _, m in reader.decoded(["/sfc/estimator/narx_state"]):
        out["state"].setdefault(m.step, (plain(m.y_history), plain(m.u_history), m.w_cryst, m.valid))
    for _, m in reader.decoded(["/sfc/plant/applied_setpoint"]):
        out["applied"].setdefault(m.step, (m.q_pm_m3s, m.q_air_m3s, m.q_tm_m3s, m.source, m.held))
    return out


def _differing(a: dict, b: dict) -> int:
    return sum(a.get(k) != b.get(k) for k in set(a) | set(b))


def loop_step_ms(logs: str) -> Optional[float]:
    """Wall ms per step from the plant's throughput line ('N steps in X s wall') in a run's logs."""
    import os
    import re

    try:
        text = open(os.path.join(logs, "plant.log"), encoding="utf-8", errors="replace").read()
    except OSError:
        return None
    found = re.findall(r"throughput: (\d+) steps in ([0-9.]+) s wall", text)
    return 1e3 * float(found[-1][1]) / int(found[-1][0]) if found and int(found[-1][0]) else None


def kill_matrix(model: str = "cqr", steps: int = 40, seeds: Sequence[int] = (1, 2),
                roles: Sequence[str] = ROLES, points: Sequence[str] = POINTS, tmp: str = "",
                progress=None, loop_steps: Optional[list] = None) -> list:
    """The matrix's runs (:class:`KillCase`), each against the uninterrupted run of its seed
    (``loop_steps``, if given, gets each uninterrupted run's wall ms per step)."""
    cases = []
    with tempfile.TemporaryDirectory(prefix="sfc_kill_matrix_", dir=tmp or None) as d:
        for seed in seeds:
            base = _run(f"{d}/base_{seed}", model, seed, steps)
            if not base.verdict.accepted:
                raise RuntimeError(f"the uninterrupted run (seed {seed}) was rejected: {base.verdict.reason}")
            ref = by_step(base.bag)
            if loop_steps is not None:
                loop_steps.append(loop_step_ms(base.logs))
            max_steps = base.scenario.max_steps
            for role in roles:
                for point in points:
                    step = kill_step(point, max_steps)
                    res = _run(f"{d}/{role}_{point.replace(' ', '_')}_{seed}", model, seed, steps, role, step,
                               live=role == "bridge")
                    got = by_step(res.bag) if res.bag else {k: {} for k in ref}
                    lost = sum(len(v) for v in res.completeness.missing.values()) if res.completeness else -1
                    walls = [r.restarted_wall_s - r.died_wall_s for r in res.restarts]
                    case = KillCase(role, point, seed, step, int(res.verdict.exit_code), res.verdict.accepted,
                                    res.verdict.reason, res.verdict.restarts, res.verdict.restart_held_steps,
                                    res.verdict.fallbacks, lost, _differing(ref["outlet"], got["outlet"]),
                                    _differing(ref["state"], got["state"]),
                                    _differing(ref["applied"], got["applied"]),
                                    statistics.median(walls) if walls else None, res.wall_s / base.wall_s)
                    cases.append(case)
                    if progress is not None:
                        progress(case)
    return cases


def figures(cases: Sequence[KillCase]) -> list:
    out = []
    for role in dict.fromkeys(c.role for c in cases):
        rc = [c for c in cases if c.role == role]
        walls = [c.restart_wall_s for c in rc if c.restart_wall_s is not None]
        out += [(f"restart_held_steps_{role}", statistics.median(c.held for c in rc), "steps"),
                (f"restart_fallbacks_{role}", statistics.median(c.fallbacks for c in rc), "setpoints"),
                (f"restart_wall_s_{role}", statistics.median(walls) if walls else float("nan"), "s"),
                (f"restart_samples_lost_{role}", max(c.samples_lost for c in rc), "samples"),
                (f"restart_outlets_differing_{role}", max(c.outlets_differing for c in rc), "steps"),
                (f"restart_accepted_{role}", statistics.mean(1.0 if c.accepted and c.named else 0.0
                                                             for c in rc), "share"),
                (f"restart_run_wall_ratio_{role}", statistics.median(c.wall_ratio for c in rc), "x")]
    return out


def run(quick: bool = False) -> list:
    loop = []
    cases = kill_matrix("cqr", steps=20 if quick else 40, seeds=(1,) if quick else (1, 2),
                        points=("mid-run",) if quick else POINTS, loop_steps=loop,
                        progress=lambda c: print(f"  kill matrix: {c.line()}", flush=True))
    ck = checkpoint_cost(60 if quick else 200)
    loop = [x for x in loop if x]
    extra = []
    if loop:
        per_step = statistics.median(loop)
        extra = [("loop_step_ms", per_step, "ms"),
                 ("checkpoint_share_of_loop_step", ck[0][1] / per_step, "ratio")]
    return figures(cases) + ck + extra


def checkpoint_cost(steps: int) -> list:
    """The plant's checkpoint write against its step, interleaved in one process."""
    import time

    import numpy as np

    from sfc_contract.scenario import DEFAULT_SCENARIO, load_scenario
    from sfc_plant import lockstep as ls
    from sfc_plant.checkpoint import SNAPSHOT_EVERY, PlantCheckpointer
    from sfc_plant.config import PlantNodeConfig, build_runner

    plant = load_scenario(DEFAULT_SCENARIO).plant_parameters()
    with tempfile.TemporaryDirectory(prefix="sfc_bench_checkpoint_") as tmp:
        cfg = PlantNodeConfig(**dict(plant, checkpoint_file=f"{tmp}/plant.checkpoint"))
        loop = ls.PlantLoop(cfg, build_runner(cfg))
        ck = PlantCheckpointer(cfg.checkpoint_file)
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
    snap = ck_s[::SNAPSHOT_EVERY]           # the first call and every SNAPSHOT_EVERY-th: a snapshot
    return [("checkpoint_ms_per_step", float(1e3 * ck_s.mean()), "ms"),
            ("checkpoint_snapshot_ms", float(1e3 * np.median(snap)), "ms"),
            ("checkpoint_record_ms", float(1e3 * np.median(np.delete(ck_s, np.s_[::SNAPSHOT_EVERY]))), "ms"),
            ("plant_step_ms", float(1e3 * step_s.mean()), "ms"),
            ("checkpoint_share_of_step", float(ck_s.mean() / step_s.mean()), "ratio")]


if __name__ == "__main__":
    for name, value, unit in run(quick=False):
        print(f"{name}: {value:g} {unit}")
