"""The tasks of case study 2 (``sfc sweep --case-study 2``), run in Dask workers.

Three kinds of task, each a pure function of its seeded inputs:

* ``generate``: the dataset of (size, replica) -- what ``sfc generate`` does, called directly
  (sfc_training.datagen.generate) with the seed :func:`sfc_case_study2.digests.dataset_seed` (one
  process: the task graph is the parallelism);
* ``train``: one surrogate (nn, cqr, bll) on that dataset -- what ``sfc train`` does, called
  directly (sfc_training.cli.train_artifact) with the seed :func:`sfc_case_study2.digests.model_seed`, in
  the worker process (a worker may import torch; the sweep's client never does);
* ``run``: case study 1 in closed loop with that surrogate through the experiment API
  (sfc_experiments.run_experiment) -- in this process on the ROS-free cores (runner "inprocess"),
  or with ``graph`` through the real ROS node graph on the worker's own ROS domain -- and its
  control KPIs and verdict (a run the verdict rejects is a failed task, named with its reason).

No command line is built and parsed again, and no output is captured: each task's log
(``logs/<task>_<key>.log``) records the call it made, its arguments and what it gave.

Every task is cached by a content key (:mod:`sfc_case_study2.digests`), the hash of what determines its
result: sizes, seeds, the options that change the result, a digest of the source files it can
import and the sha256 of the upstream artifact. A finished task leaves its artifact and then a small record
(``<kind>/<key>.record.json``) in the store; the record is the mark of completion, so a task
killed half-way leaves nothing that counts and is redone, a finished one is never redone.

The store is a directory or any fsspec URL (:class:`sfc_case_study2.store.Store`); a task works in a
local scratch directory and puts its files into the store.
"""
from __future__ import annotations

import json
import math
import os
import platform
import socket
import sys
import tempfile
import time
from typing import Dict, Optional

import numpy as np

from sfc_case_study2.digests import GEN_OPTIONS, dataset_key, file_sha256, model_key, run_key
from sfc_case_study2.store import Store


class TaskFailed(RuntimeError):
    """A task that did not produce its result; the message names it, its seeds and why."""


# ------------------------------------------------------------------------------------ helpers
def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def _context(spec: dict) -> dict:
    return {"host": socket.gethostname(), "worker": _worker_name(), "python": platform.python_version(),
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def _who(spec: dict) -> str:
    text = f"{spec['task']} n={spec['size']} replica {spec['replica']}"
    if spec.get("kind"):
        text = f"{spec['task']} {spec['kind']} n={spec['size']} replica {spec['replica']}"
    seeds = ", ".join(f"{k.replace('_', ' ')} {spec[k]}" for k in ("dataset_seed", "model_seed", "plant_seed")
                      if k in spec)
    return f"{text} ({seeds})"


def _inject(spec: dict) -> None:
    """Fault injection (``--inject-failure``): this task raises instead of doing its work."""
    if spec.get("inject_failure"):
        raise RuntimeError(f"injected failure ({spec['inject_failure']})")


def _write_log(path: str, call: str, arguments: dict, outcome: str, t0: float) -> None:
    """A task's log: the function it called, with which arguments, what it gave and how long it took."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"{call}(\n" + "".join(f"    {k}={v!r},\n" for k, v in arguments.items())
                 + f")\n{outcome} ({time.monotonic() - t0:.1f} s)\n")


def _failed(spec: dict, exc: BaseException) -> TaskFailed:
    """The task's failure as one line naming it, its seeds and why (raised ``from`` the original,
    which keeps its traceback); a TaskFailed (a rejected verdict) as it is."""
    if isinstance(exc, TaskFailed):
        return exc
    text = " ".join(str(exc).split()) or type(exc).__name__
    return TaskFailed(f"{_who(spec)}: {type(exc).__name__}: {text[:600]}")


# ------------------------------------------------------------------------------------ tasks
def task_generate(spec: dict) -> dict:
    """The dataset of ``spec`` (size, replica, seed): its record, ``executed`` False when cached."""
    store = Store(spec["store"])
    key = dataset_key(spec)
    rel_rec = f"data/{key}.record.json"
    rec = store.read_json(rel_rec)
    if rec is not None:
        return dict(rec, executed=False)
    try:
        _inject(spec)
        from sfc_training.datagen import GenConfig, generate

        t0 = time.monotonic()
        with tempfile.TemporaryDirectory(prefix="sfc_cs2_") as scratch:
            out = os.path.join(scratch, f"{key}.npz")
            log = os.path.join(scratch, "generate.log")
            cfg = GenConfig(n_samples=int(spec["size"]), samples_per_traj=GEN_OPTIONS["samples_per_traj"],
                            burn_in=GEN_OPTIONS["burn_in"], seed=int(spec["seed"]), workers=1)
            outcome = "raised"
            try:
                ds = generate(cfg, out, progress=False)
                outcome = f"wrote {out} ({ds.n_samples} samples)"
            finally:
                _write_log(log, "sfc_training.datagen.generate", {"cfg": cfg, "out_path": out}, outcome, t0)
                store.put(log, f"logs/generate_{key}.log")
            sha = file_sha256(out)
            with np.load(out) as z:
                prov = json.loads(str(z["provenance_json"]))
            store.put(out, f"data/{key}.npz")
            store.put(out[:-4] + ".json", f"data/{key}.json")
            nbytes = os.path.getsize(out)
        rec = {"task": "generate", "key": key, "size": spec["size"], "replica": spec["replica"],
               "dataset_seed": spec["seed"], "sha256": sha, "path": f"data/{key}.npz", "bytes": nbytes,
               "n_narx_samples": int(prov.get("n_narx_samples", -1)), "n_traj": int(prov.get("n_traj", -1)),
               "wall_s": time.monotonic() - t0, "options": GEN_OPTIONS, "code": spec["code"], **_context(spec)}
        store.write_json(rel_rec, rec)
        return dict(rec, executed=True)
    except Exception as exc:
        raise _failed(spec, exc) from exc


def task_train(spec: dict, dataset: dict) -> dict:
    """The surrogate ``spec['kind']`` trained on ``dataset`` (a generate record)."""
    store = Store(spec["store"])
    key = model_key(spec, dataset["sha256"])
    rel_rec = f"models/{key}.record.json"
    rec = store.read_json(rel_rec)
    if rec is not None:
        return dict(rec, executed=False)
    try:
        _inject(spec)
        from sfc_mpc_node.surrogate.artifact import save_artifact
        from sfc_training.cli import load_splits, train_artifact
        from sfc_training.models import TrainConfig

        t0 = time.monotonic()
        opts = spec["train_options"]
        with tempfile.TemporaryDirectory(prefix="sfc_cs2_") as scratch:
            data = store.local_copy(dataset["path"], scratch)
            out = os.path.join(scratch, f"{key}.json")
            log = os.path.join(scratch, "train.log")
            cfg = TrainConfig(threads=min(2, max(1, int(opts["threads"]))))
            if opts.get("max_epochs"):
                cfg.max_epochs = int(opts["max_epochs"])
            if opts.get("time_budget_s"):
                cfg.time_budget_s = float(opts["time_budget_s"])
            arguments = {"kind": spec["kind"], "data_path": data, "seed": int(spec["seed"]),
                         "split_seed": int(opts["split_seed"]), "cfg": cfg,
                         "steady_state": bool(opts.get("steady_state", False))}
            outcome = "raised"
            try:
                ds, splits = load_splits(data, arguments["split_seed"])
                trained = train_artifact(arguments["kind"], ds, data, splits, seed=arguments["seed"],
                                         split_seed=arguments["split_seed"], cfg=cfg,
                                         steady_state=arguments["steady_state"])
                save_artifact(trained, out)
                outcome = f"wrote {out}: test metrics {trained.metrics.get('test')}"
            finally:
                _write_log(log, "sfc_training.cli.train_artifact", arguments, outcome, t0)
                store.put(log, f"logs/train_{key}.log")
            sha = file_sha256(out)
            with open(out, encoding="utf-8") as fh:
                art = json.load(fh)
            store.put(out, f"models/{key}.json")
        test = (art.get("metrics") or {}).get("test") or {}
        training = art.get("training") or {}
        stops = sorted({str(n.get("stop_reason", "")) for n in (training.get("networks") or {}).values()})
        rec = {"task": "train", "key": key, "kind": spec["kind"], "size": spec["size"], "replica": spec["replica"],
               "dataset_seed": spec["dataset_seed"], "model_seed": spec["seed"], "dataset_key": dataset["key"],
               "dataset_sha256": dataset["sha256"], "sha256": sha, "path": f"models/{key}.json",
               "test_mse_scaled": float(test.get("mse_scaled_mean", math.nan)),
               "coverage_pct": float(test.get("coverage_pct_mean", math.nan)),
               "train_wall_s": float(training.get("wall_s", math.nan)), "stop_reasons": stops,
               "wall_s": time.monotonic() - t0, "options": opts, "code": spec["code"], **_context(spec)}
        store.write_json(rel_rec, rec)
        return dict(rec, executed=True)
    except Exception as exc:
        raise _failed(spec, exc) from exc


_GRAPH_DOMAIN: Optional[int] = None


def _graph_domain() -> int:
    """This worker process's own ROS domain (sfc_ros.launcher.allocate_domain, held until exit)."""
    global _GRAPH_DOMAIN
    if _GRAPH_DOMAIN is None:
        from sfc_ros.launcher import allocate_domain

        _GRAPH_DOMAIN = allocate_domain()
    return _GRAPH_DOMAIN


def scenario_document(scenario) -> dict:
    """A Scenario as its YAML document (sfc_contract.scenario.scenario_from_dict reads it back)."""
    return {"name": scenario.name, "description": scenario.description, "seed": int(scenario.seed),
            "warmup_steps": int(scenario.warmup_steps), "control_steps": int(scenario.control_steps),
            "sample_time_s": float(scenario.sample_time_s), "lockstep_timeout_s": float(scenario.lockstep_timeout_s),
            "initial_flows": {k: float(v) for k, v in scenario.initial_flows.items()},
            "w_cryst": float(scenario.w_cryst),
            "w_cryst_schedule": [{"after_control_steps": int(c.after_control_steps), "w_cryst": float(c.w_cryst)}
                                 for c in scenario.w_cryst_schedule],
            "d90_max_m": float(scenario.d90_max_m), "mpc": dict(scenario.mpc)}


def _run(spec: dict, scenario, artifact: str, scratch: str):
    """The closed loop of ``spec`` through the experiment API (in this process, or with runner
    "graph" through the ROS node graph on this worker's domain, its bag in ``scratch``); TaskFailed
    naming the verdict's reason when the verdict rejects the run."""
    from sfc_experiments import RunRequest, run_experiment

    graph = spec["runner"] == "graph"
    request = RunRequest(scenario=scenario, model=spec["kind"], model_path=artifact,
                         runner="graph" if graph else "inprocess", analyze=False, quiet=True,
                         out=os.path.join(scratch, "bag") if graph else "",
                         domain_id=_graph_domain() if graph else 0,
                         timeout_s=float(spec.get("run_timeout_s", 1800.0)))
    result = run_experiment(request)
    if not result.verdict.accepted:
        raise TaskFailed(f"{_who(spec)}: {result.verdict.label()} (exit {int(result.verdict.exit_code)})")
    return result


def task_run(spec: dict, model: dict) -> dict:
    """Case study 1 in closed loop with the surrogate of ``model`` (a train record): its KPIs."""
    from sfc_contract.scenario import scenario_from_dict

    store = Store(spec["store"])
    key = run_key(spec, model["sha256"])
    rel_rec = f"runs/{key}.record.json"
    rec = store.read_json(rel_rec)
    if rec is not None:
        return dict(rec, executed=False)
    try:
        _inject(spec)
        t0 = time.monotonic()
        scenario = scenario_from_dict(spec["scenario"], source="case study 2")
        with tempfile.TemporaryDirectory(prefix="sfc_cs2_") as scratch:
            artifact = store.local_copy(model["path"], scratch)
            result = _run(spec, scenario, artifact, scratch)
            kpis = dict(result.kpis)
            if spec["runner"] == "graph":
                kpis["graph_wall_s"] = result.wall_s
                store.put(result.bag, f"runs/{key}/bag")
                extra = {"bag": f"runs/{key}/bag"}
            else:
                run = result.series
                series = os.path.join(scratch, "series.npz")
                np.savez_compressed(series, **run.arrays())
                store.put(series, f"runs/{key}/series.npz")
                extra = {"series": f"runs/{key}/series.npz", "build_s": run.build_s,
                         "plant_misses": run.plant_counters["misses"], "plant_refused": run.plant_counters["refused"]}
        if not kpis or not kpis.get("steps"):
            raise RuntimeError(f"no MPC answer to a valid state (KPIs {kpis})")
        rec = {"task": "run", "key": key, "kind": spec["kind"], "size": spec["size"], "replica": spec["replica"],
               "dataset_seed": spec["dataset_seed"], "model_seed": spec["model_seed"],
               "plant_seed": spec["plant_seed"], "model_key": model["key"], "model_sha256": model["sha256"],
               "runner": spec["runner"], "kpis": kpis, "wall_s": time.monotonic() - t0, "code": spec["code"],
               **extra, **_context(spec)}
        store.write_json(rel_rec, rec)
        return dict(rec, executed=True)
    except Exception as exc:
        raise _failed(spec, exc) from exc


TASKS = {"generate": task_generate, "train": task_train, "run": task_run}


def versions() -> Dict[str, str]:
    """Versions of what a task runs on (python, numpy, casadi, torch, dask, distributed, ...)."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("numpy", "scipy", "casadi", "torch", "dask", "distributed", "fsspec", "pandas", "matplotlib",
                 "cloudpickle", "msgpack", "tornado"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _self_check() -> None:           # pragma: no cover - for `python -m sfc_case_study2.tasks`
    from sfc_case_study2.digests import code_digests

    print(json.dumps({"digests": code_digests(), "versions": versions()}, indent=1))


if __name__ == "__main__":           # pragma: no cover
    _self_check()
    sys.exit(0)
