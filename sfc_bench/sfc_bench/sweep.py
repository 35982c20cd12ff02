"""Benchmarks of case study 2 on Dask (`sfc bench --only '*sweep*'`).

* ``sweep_closed_loops_per_hour_1w`` / ``_2w``: closed loops of case study 1 (150 control steps,
  in-process) per hour on a LocalCluster of 1 and 2 workers, for a fixed small grid (one dataset of
  1000 samples per replica, NN / CQR / BLL; 1 replica with --quick, else 2). The datasets and models
  are made first and cached, so only the runs are timed: from submitting them to the last result,
  on workers that have already imported the MPC stack.
* ``closed_loop_inprocess_s`` / ``closed_loop_graph_s``: one 150-step CQR run of case study 1 with
  the shipped sfc_mpc_node/models/cqr.json, wall seconds including the set-up (steady state, NLP
  build; for the graph: starting the four node processes and the recorder, discovery).
* ``sweep_default_grid_s`` (not with --quick): the whole default grid (``sfc sweep --case-study 2``,
  every task executed, LocalCluster sized to the machine) from a fresh store.
"""
from __future__ import annotations

import contextlib
import io
import logging
import os
import shutil
import tempfile
import time

from sfc_case_study2.cluster import execute, machine_cores, probe_workers, submit
from sfc_case_study2.digests import code_digests
from sfc_case_study2.plan import plan, resolve
from sfc_case_study2.store import Store

from sfc_case_study2 import cli as cs2
from sfc_cli.main import ROOT

#: the fixed grid of the closed-loops-per-hour figures
BENCH_SIZE = 1000


def _cache_dir() -> str:
    return os.path.join(ROOT, "out", "bench_sweep_cache")


def _plan(store: str, datasets: int):
    from sfc_cli.run import scenario_from_args

    args = cs2.build_parser().parse_args(["--sizes", str(BENCH_SIZE), "--datasets", str(datasets),
                                          "--out-dir", store])
    digests = code_digests()
    return plan(args, scenario_from_args(args), digests, store), digests


def _cluster(n: int):
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.CRITICAL)
    return cluster, Client(cluster, set_as_default=False)


def _warm(client) -> None:
    def imports():
        import casadi  # noqa: F401

        import sfc_mpc_node.mpc  # noqa: F401
        import sfc_plant.config  # noqa: F401
        return True

    client.run(imports)


def prepare(datasets: int) -> tuple[str, dict, dict]:
    """The bench grid's datasets and models in the cache store (made once, reused while the code is
    unchanged); (store, plan, records)."""
    store = _cache_dir()
    p, digests = _plan(store, datasets)
    done = resolve(Store(store), p)
    if len(done["train"]) < len(p["train"]):
        cluster, client = _cluster(machine_cores())
        try:
            probe_workers(client, digests, False)
            p_no_runs = dict(p, run={})
            futs = submit(client, p_no_runs, done)
            errors, _ = execute(client, futs, done, progress=False)
            if errors:
                raise RuntimeError(f"bench_sweep: preparing the grid failed: {next(iter(errors.values()))}")
        finally:
            client.close()
            cluster.close()
    return store, p, done


def loops_per_hour(n_workers: int, datasets: int) -> float:
    """Closed loops per hour with ``n_workers`` on the bench grid (runs only; see the module doc)."""
    cache, p, done = prepare(datasets)
    tmp = tempfile.mkdtemp(prefix="sfc_bench_sweep_")
    try:
        # a fresh store holding the cached datasets and models: the runs are not cached there
        for sub in ("data", "models"):
            shutil.copytree(os.path.join(cache, sub), os.path.join(tmp, sub))
        p2, digests = _plan(tmp, datasets)
        done2 = resolve(Store(tmp), p2)
        assert len(done2["train"]) == len(p2["train"]) and not done2["run"]
        cluster, client = _cluster(n_workers)
        try:
            probe_workers(client, digests, False)
            _warm(client)
            t0 = time.monotonic()
            futs = submit(client, p2, done2)
            errors, counts = execute(client, futs, done2, progress=False)
            wall = time.monotonic() - t0
        finally:
            client.close()
            cluster.close()
        if errors or counts["run"] != len(p2["run"]):
            raise RuntimeError(f"bench_sweep: {len(errors)} run(s) failed: {next(iter(errors.values()), '')}")
        return 3600.0 * counts["run"] / wall
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def closed_loop_inprocess_s() -> float:
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.inprocess import run_inprocess

    t0 = time.monotonic()
    run = run_inprocess(load_scenario("case_study_1"), "cqr")
    wall = time.monotonic() - t0
    assert run.kpis()["steps"] == 150
    return wall


def closed_loop_graph_s() -> float:
    from sfc_experiments import RunRequest, run_experiment
    from sfc_ros.launcher import allocate_domain, release_domain

    domain = allocate_domain()
    tmp = tempfile.mkdtemp(prefix="sfc_bench_graph_")
    try:
        run = run_experiment(RunRequest(model="cqr", domain_id=domain, quiet=True, analyze=False,
                                        out=os.path.join(tmp, "bag")))
        if not run.verdict.accepted:
            raise RuntimeError(f"closed_loop_graph_s: the run was {run.verdict.label()}")
        return float(run.wall_s)
    finally:
        release_domain(domain)
        shutil.rmtree(tmp, ignore_errors=True)


def default_grid_s() -> float:
    tmp = tempfile.mkdtemp(prefix="sfc_bench_grid_")
    try:
        t0 = time.monotonic()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            rc = cs2.main(["--out-dir", tmp, "--no-progress"])
        wall = time.monotonic() - t0
        if rc != 0:
            raise RuntimeError(f"bench_sweep: the default grid exited {rc} (see {tmp})")
        return wall
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run(quick: bool) -> list:
    datasets = 1 if quick else 2
    rows = [("sweep_closed_loops_per_hour_1w", loops_per_hour(1, datasets), "loops/h"),
            ("sweep_closed_loops_per_hour_2w", loops_per_hour(2, datasets), "loops/h"),
            ("closed_loop_inprocess_s", closed_loop_inprocess_s(), "s"),
            ("closed_loop_graph_s", closed_loop_graph_s(), "s")]
    if not quick:
        rows.append(("sweep_default_grid_s", default_grid_s(), "s"))
    return rows
