"""The tasks of case study 2 (``sfc sweep --case-study 2``), run in Dask workers.

Three kinds of task, each a pure function of its seeded inputs:

* ``generate``: the dataset of (size, replica) -- ``sfc generate`` (sfc_training.cli.generate_main)
  with the seed :func:`sfc_cli.cs2_code.dataset_seed` (one process: the task graph is the parallelism);
* ``train``: one surrogate (nn, cqr, bll) on that dataset -- ``sfc train``
  (sfc_training.cli.train_main) with the seed :func:`sfc_cli.cs2_code.model_seed`, in the worker process (a worker
  may import torch; the sweep's client never does);
* ``run``: case study 1 in closed loop with that surrogate -- in this process on the ROS-free cores
  (:mod:`sfc_experiments.inprocess`), or with ``graph`` through the real ROS node graph
  (sfc_cli.run.run_closed_loop on the worker's own ROS domain) -- and its control KPIs.

Every task is cached by a content key (:mod:`sfc_cli.cs2_code`), the hash of what determines its
result: sizes, seeds, the options that change the result, a digest of the source files it can
import and the sha256 of the upstream artifact. A finished task leaves its artifact and then a small record
(``<kind>/<key>.record.json``) in the store; the record is the mark of completion, so a task
killed half-way leaves nothing that counts and is redone, a finished one is never redone.

The store is a directory or any fsspec URL (:class:`sfc_cli.cs2_store.Store`); a task works in a
local scratch directory and puts its files into the store.
"""
from __future__ import annotations

import contextlib
import io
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

from sfc_cli.cs2_code import GEN_OPTIONS, dataset_key, file_sha256, model_key, run_key
from sfc_cli.cs2_store import Store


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


def _call_cli(main, argv: list, log_path: str, prog: str) -> None:
    """Run an sfc CLI entry point (``main(argv) -> int``) here with its output in ``log_path``."""
    buf = io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            rc = main(argv)
        except SystemExit as exc:          # argparse
            rc = exc.code
    text = f"$ {prog} " + " ".join(argv) + "\n" + buf.getvalue() + f"(exit {rc}, {time.monotonic() - t0:.1f} s)\n"
    with open(log_path, "w", encoding="utf-8") as fh:
        fh.write(text)
    if rc not in (0, None):
        tail = "\n".join(text.strip().splitlines()[-6:])
        raise RuntimeError(f"exit {rc}: {tail}")


def _failed(spec: dict, exc: BaseException) -> TaskFailed:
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
        from sfc_training.cli import generate_main

        t0 = time.monotonic()
        with tempfile.TemporaryDirectory(prefix="sfc_cs2_") as scratch:
            out = os.path.join(scratch, f"{key}.npz")
            log = os.path.join(scratch, "generate.log")
            try:
                _call_cli(generate_main, ["--out", out, "--samples", str(spec["size"]), "--seed", str(spec["seed"]),
                                          "--samples-per-traj", str(GEN_OPTIONS["samples_per_traj"]),
                                          "--burn-in", str(GEN_OPTIONS["burn_in"]), "--workers", "1",
                                          "--no-progress"], log, "sfc generate")
            finally:
                if os.path.isfile(log):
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
        raise _failed(spec, exc) from None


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
        from sfc_training.cli import train_main

        t0 = time.monotonic()
        opts = spec["train_options"]
        with tempfile.TemporaryDirectory(prefix="sfc_cs2_") as scratch:
            data = store.local_copy(dataset["path"], scratch)
            out = os.path.join(scratch, f"{key}.json")
            log = os.path.join(scratch, "train.log")
            argv = [spec["kind"], "--data", data, "--out", out, "--seed", str(spec["seed"]),
                    "--split-seed", str(opts["split_seed"]), "--threads", str(opts["threads"])]
            if not opts.get("steady_state", False):
                argv.append("--no-steady-state")
            if opts.get("max_epochs"):
                argv += ["--max-epochs", str(opts["max_epochs"])]
            if opts.get("time_budget_s"):
                argv += ["--time-budget", repr(float(opts["time_budget_s"]))]
            try:
                _call_cli(train_main, argv, log, "sfc train")
            finally:
                if os.path.isfile(log):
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
        raise _failed(spec, exc) from None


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


def _run_graph(spec: dict, scenario, artifact: str, scratch: str) -> tuple[dict, str]:
    """The closed loop through the ROS node graph on this worker's domain; (kpis, bag directory)."""
    import argparse

    import yaml

    from sfc_cli.run import add_arguments, run_closed_loop
    from sfc_experiments.kpi import bag_kpis

    path = os.path.join(scratch, "scenario.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        yaml.safe_dump(scenario_document(scenario), fh, sort_keys=False)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--scenario", path, "--model", spec["kind"], "--model-path", artifact,
                              "--domain-id", str(_graph_domain()), "--quiet",
                              "--timeout", repr(float(spec.get("run_timeout_s", 1800.0)))])
    args.out = os.path.join(scratch, "bag")
    res = run_closed_loop(args)
    kpis = bag_kpis(res["bag"], res["keyring"])
    if not kpis:
        raise RuntimeError(f"{res['bag']}: no MPC diagnostics recorded")
    kpis["graph_wall_s"] = res["wall_s"]
    return kpis, res["bag"]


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
            if spec["runner"] == "graph":
                kpis, bag = _run_graph(spec, scenario, artifact, scratch)
                store.put(bag, f"runs/{key}/bag")
                extra = {"bag": f"runs/{key}/bag"}
            else:
                from sfc_experiments.inprocess import run_inprocess

                run = run_inprocess(scenario, spec["kind"], artifact)
                kpis = run.kpis()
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
        raise _failed(spec, exc) from None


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


def _self_check() -> None:           # pragma: no cover - for `python -m sfc_cli.cs2_tasks`
    from sfc_cli.cs2_code import code_digests

    print(json.dumps({"digests": code_digests(), "versions": versions()}, indent=1))


if __name__ == "__main__":           # pragma: no cover
    _self_check()
    sys.exit(0)
