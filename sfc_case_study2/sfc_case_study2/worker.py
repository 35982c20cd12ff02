"""What the case-study-2 client sends to the Dask cluster: a worker plugin that puts the checkout's
plain packages (``sfc_case_study2``, ``sfc_experiments``) on the worker's import path, a probe of
the worker's environment, and :func:`run_task`, the one function every task is submitted as.

The sweep pickles this module BY VALUE (cloudpickle.register_pickle_by_value), so neither the
scheduler (which unpickles the task graph) nor a worker needs to import this package to take it: a
``dask scheduler`` / ``dask worker`` started after ``source scripts/env.sh`` finds sfc_contract and
the other packages through the built workspace, but this one is not a ROS package. Only the standard
library at module level; the project is imported inside the functions, on the worker.
"""
from __future__ import annotations

import os
import socket
import sys

#: what a worker must import to run the tasks (the packages the tasks call into)
REQUIRED = ("sfc_contract", "sfc_plant", "sfc_estimator", "sfc_mpc_node", "sfc_training", "casadi")


#: the plain Python packages of the checkout a task imports (not on a ROS prefix path)
PLAIN_PACKAGES = ("sfc_case_study2", "sfc_experiments")


def add_plain_paths() -> str:
    """Put ``<checkout>/sfc_case_study2`` and ``<checkout>/sfc_experiments`` on sys.path when
    sfc_contract tells where the checkout is; the sfc_case_study2 directory, or '' when it cannot be
    found (the probe then says what is missing)."""
    try:
        from sfc_contract.paths import source_root
    except ImportError:
        return ""
    root = source_root()
    if root is None:
        return ""
    for sub in PLAIN_PACKAGES:
        path = str(root / sub)
        if os.path.isdir(path) and path not in sys.path:
            sys.path.insert(0, path)
    return str(root / "sfc_case_study2")


def _plugin_base():
    try:
        from distributed.diagnostics.plugin import WorkerPlugin
    except ImportError:                      # pragma: no cover - distributed is pinned
        return object
    return WorkerPlugin


class SfcPath(_plugin_base()):
    """Worker plugin: :func:`add_plain_paths` on every worker, also on ones that join (or are
    restarted by their nanny) later."""

    name = "sfc-plain-paths"

    def setup(self, worker=None):
        try:
            add_plain_paths()
        except Exception:                    # never break a worker: the probe reports problems
            pass


def run_task(name: str, *args):
    """Run the task ``name`` of sfc_case_study2.tasks (imported here, on the worker). A task's own
    failure comes back as a RuntimeError with its message (naming the task and its seeds), so that
    nothing of this package has to be unpickled where it is not importable."""
    add_plain_paths()
    from sfc_case_study2 import tasks as cs2_tasks

    try:
        return cs2_tasks.TASKS[name](*args)
    except cs2_tasks.TaskFailed as exc:
        raise RuntimeError(str(exc)) from None


def probe(expected_digests=None, graph: bool = False) -> dict:
    """What this worker can run: ``ok``, ``problem`` (one line), the code digests, the versions,
    host and pid. ``expected_digests``: the client's; a worker on another code version is not ok."""
    out = {"host": socket.gethostname(), "pid": os.getpid(), "python": sys.executable, "ok": False,
           "problem": ""}
    add_plain_paths()
    missing = []
    first = ""
    for mod in REQUIRED + (("sfc_ros", "rclpy", "sfc_interfaces") if graph else ()) + ("sfc_case_study2.tasks",):
        try:
            __import__(mod)
        except Exception as exc:            # ImportError, or a broken native library
            missing.append(mod)
            first = first or f"{type(exc).__name__}: {exc}"
    if missing:
        out["problem"] = (f"cannot import {', '.join(missing)} ({first}): the worker's environment lacks the "
                          "project (on its host: make setup, then source scripts/env.sh before dask worker)")
        return out
    from sfc_case_study2 import digests as cs2_code
    from sfc_case_study2 import tasks as cs2_tasks

    try:
        out["digests"] = cs2_code.code_digests()
        out["versions"] = cs2_tasks.versions()
        out["root"] = str(cs2_code.source_root())
    except Exception as exc:
        out["problem"] = f"cannot read the project's sources: {type(exc).__name__}: {exc}"
        return out
    if expected_digests:
        differ = sorted(k for k, v in expected_digests.items() if out["digests"].get(k) != v)
        if differ:
            out["problem"] = (f"runs other code than the client ({', '.join(differ)} sources differ; checkout "
                              f"{out['root']}): check out the same commit on every host")
            return out
    out["ok"] = True
    return out
