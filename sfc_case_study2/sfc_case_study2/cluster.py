"""The Dask side of a case-study-2 sweep: the cluster (a LocalCluster or a running scheduler), the
workers' probe, the tasks submitted as futures and waited for."""
from __future__ import annotations

import logging
import os
import sys
from typing import Dict

from sfc_case_study2.digests import content_key
from sfc_experiments.errors import ConfigError

CONNECT_TIMEOUT_S = 5.0
WORKER_WAIT_S = 15.0


def machine_cores() -> int:
    """CPU cores this process may use (the LocalCluster's default worker count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:              # pragma: no cover - not Linux
        return os.cpu_count() or 1


def connect(args):
    """(client, cluster or None, description). ConfigError when the scheduler cannot be reached."""
    import dask
    from distributed import Client, LocalCluster

    dask.config.set({"distributed.comm.timeouts.connect": f"{CONNECT_TIMEOUT_S:g}s",
                     "distributed.scheduler.worker-ttl": "5 minutes"})
    if args.scheduler:
        addr = args.scheduler
        if "://" not in addr:
            raise ConfigError(f"--scheduler {addr!r}: expected tcp://HOST:PORT")
        try:
            client = Client(addr, timeout=f"{CONNECT_TIMEOUT_S:g}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:   # unreachable, no answer in time, a garbled one
            text = " ".join(str(exc).split())[:200] or type(exc).__name__
            raise ConfigError(f"cannot reach the Dask scheduler at {addr} within {CONNECT_TIMEOUT_S:g} s "
                           f"({type(exc).__name__}: {text})") from None
        return client, None, f"scheduler {addr}"
    n = max(1, int(args.workers or machine_cores()))
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.CRITICAL)   # a failed task is reported here, once
    client = Client(cluster, set_as_default=False)
    return client, cluster, f"LocalCluster of {n} worker process(es) x 1 thread"


def probe_workers(client, digests: Dict[str, str], graph: bool) -> Dict[str, dict]:
    """Every worker imports the project and runs the client's code (cs2_worker.probe, sent by value)."""
    import cloudpickle

    from sfc_case_study2 import worker as cs2_worker

    cloudpickle.register_pickle_by_value(cs2_worker)
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        raise ConfigError(f"no Dask worker connected to the scheduler within {WORKER_WAIT_S:g} s "
                       "(start some: dask worker tcp://HOST:PORT --nthreads 1)") from None
    client.register_plugin(cs2_worker.SfcPath(), name=cs2_worker.SfcPath.name)
    expected = {k: digests[k] for k in ("generate", "train", "run")}
    if graph:
        expected["graph"] = digests["graph"]
    answers = client.run(cs2_worker.probe, expected, graph, on_error="return")
    problems = []
    for addr, ans in sorted(answers.items()):
        if isinstance(ans, BaseException):
            problems.append(f"worker {addr}: probe failed ({type(ans).__name__}: {' '.join(str(ans).split())[:200]})")
        elif not ans.get("ok"):
            problems.append(f"worker {addr} (host {ans.get('host')}): {ans.get('problem')}")
    if problems:
        raise ConfigError(problems[0] + (f" (and {len(problems) - 1} more worker(s))" if len(problems) > 1 else ""))
    return answers


def _dask_key(task: str, spec: dict, size: int, r: int, kind: str = "") -> str:
    h = content_key(task, {k: v for k, v in spec.items() if k != "inject_failure"})[:10]
    return f"cs2-{task}{'-' + kind if kind else ''}-n{size}-r{r}-{h}"


def submit(client, p: dict, done: dict) -> dict:
    """Futures of the tasks not finished yet (dependencies as futures or as finished records); every
    task goes as cs2_worker.run_task, pickled by value (see probe_workers)."""
    import cloudpickle

    from sfc_case_study2 import worker as cs2_worker

    # a copy of the function, not the module's own object: plain pickle (which distributed tries
    # first on the whole graph) refuses it, so the graph goes through cloudpickle, which sends
    # cs2_worker by value and the scheduler needs no sfc_cli to unpickle it
    run_task = cloudpickle.loads(cloudpickle.dumps(cs2_worker.run_task))
    futs = {}
    gen_of = {}
    for key, spec in p["generate"].items():
        if key in done["generate"]:
            gen_of[key] = done["generate"][key]
            continue
        f = client.submit(run_task, "generate", spec, key=_dask_key("generate", spec, *key), pure=False)
        futs[("generate",) + key + ("",)] = f
        gen_of[key] = f
    model_of = {}
    for key, spec in p["train"].items():
        if key in done["train"]:
            model_of[key] = done["train"][key]
            continue
        f = client.submit(run_task, "train", spec, gen_of[key[:2]], key=_dask_key("train", spec, *key[:2], key[2]),
                          pure=False)
        futs[("train",) + key] = f
        model_of[key] = f
    for key, spec in p["run"].items():
        if key in done["run"]:
            continue
        f = client.submit(run_task, "run", spec, model_of[key], key=_dask_key("run", spec, *key[:2], key[2]),
                          pure=False)
        futs[("run",) + key] = f
    return futs


def execute(client, futs: dict, done: dict, progress: bool) -> tuple[dict, dict]:
    """Wait for every future (a progress bar over as_completed); records into ``done``; the errors
    by task; the counts of executed and cached tasks."""
    from distributed import as_completed

    errors: Dict[tuple, str] = {}
    counts = {"generate": 0, "train": 0, "run": 0, "cached_in_worker": 0, "failed": 0}
    by_future = {f.key: k for k, f in futs.items()}
    bar = None
    if progress and futs:
        from tqdm import tqdm

        bar = tqdm(total=len(futs), desc="case study 2 tasks", unit="task", file=sys.stderr, dynamic_ncols=True)
    try:
        for f in as_completed(list(futs.values()), loop=client.loop):
            task, size, r, kind = by_future[f.key]
            if f.status == "finished":
                rec = f.result()
                done[task][(size, r) if task == "generate" else (size, r, kind)] = rec
                counts[task if rec.get("executed") else "cached_in_worker"] += 1
            else:
                exc = f.exception()
                text = " ".join(str(exc).split()) or type(exc).__name__
                if not text.startswith(task):     # not a task's own message: a lost worker, ...
                    text = f"{task} {kind + ' ' if kind else ''}n={size} replica {r}: {type(exc).__name__}: {text}"
                errors[(task, size, r, kind)] = text
                counts["failed"] += 1
                line = f"task failed: {text}"
                if bar is not None:
                    bar.write(line, file=sys.stderr)
                else:
                    print(line, file=sys.stderr, flush=True)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return errors, counts
