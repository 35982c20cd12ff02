"""The plan of a case-study-2 sweep: the grid (sizes x datasets x models), every task's spec and
what the store already holds, and the bytes the rest will write."""
from __future__ import annotations

from typing import Dict, List

import numpy as np

from sfc_case_study2.digests import KINDS, TRAIN_OPTIONS, dataset_key, dataset_seed, model_key, model_seed, run_key
from sfc_case_study2.store import Store
from sfc_case_study2.tasks import scenario_document
from sfc_experiments.errors import ConfigError

#: the default grid: finishes here (2 cores, 2 workers) within 20 minutes (docs/case_study_2.md)
DEFAULT_SIZES = (500, 1000, 3000, 10000)


DEFAULT_DATASETS = 3


#: --grid paper: 24 sizes log-spaced from 500 to 50 000 NARX samples (3 significant digits), 10 datasets each
PAPER_SIZES = tuple(int(float(f"{x:.3g}")) for x in np.geomspace(500, 50000, 24))


PAPER_DATASETS = 10

#: bytes a finished task leaves in the store (upper estimates, for the disk check)
BYTES_PER_SAMPLE = 100
BYTES_DATASET = 64 << 10
BYTES_MODEL = 256 << 10
BYTES_RUN = {"inprocess": 128 << 10, "graph": 4 << 20}
BYTES_LOG = 16 << 10


def _grid(args) -> tuple[list, int, list]:
    sizes = list(args.sizes) if args.sizes else list(PAPER_SIZES if args.grid == "paper" else DEFAULT_SIZES)
    datasets = args.datasets if args.datasets is not None else (
        PAPER_DATASETS if args.grid == "paper" else DEFAULT_DATASETS)
    if any(s < 1 for s in sizes):
        raise ConfigError(f"--sizes must be >= 1 NARX samples, got {sizes}")
    if datasets < 1:
        raise ConfigError(f"--datasets must be >= 1, got {datasets}")
    return sorted(dict.fromkeys(sizes)), int(datasets), list(dict.fromkeys(args.models))


def _injections(items: List[str], models: list) -> set:
    out = set()
    for item in items:
        parts = item.split(":")
        try:
            if parts[0] == "generate" and len(parts) == 3:
                out.add(("generate", "", int(parts[1]), int(parts[2])))
                continue
            if parts[0] in ("train", "run") and len(parts) == 4 and parts[1] in KINDS:
                out.add((parts[0], parts[1], int(parts[2]), int(parts[3])))
                continue
        except ValueError:
            pass
        raise ConfigError(f"--inject-failure {item!r}: expected generate:SIZE:REPLICA or "
                       "train|run:MODEL:SIZE:REPLICA")
    return out


def plan(args, scenario, digests: Dict[str, str], store_url: str) -> dict:
    """Every task's spec: datasets, models and runs of the grid."""
    sizes, datasets, models = _grid(args)
    inject = _injections(args.inject_failure, models)
    sdoc = scenario_document(scenario)
    runner = "graph" if args.graph else "inprocess"
    train_options = dict(TRAIN_OPTIONS, time_budget_s=float(args.train_time_budget))
    if args.max_epochs:
        train_options["max_epochs"] = int(args.max_epochs)
    gens, trains, runs = {}, {}, {}
    for size in sizes:
        for r in range(datasets):
            dseed = dataset_seed(size, r)
            g = {"task": "generate", "store": store_url, "size": size, "replica": r, "seed": dseed,
                 "dataset_seed": dseed, "code": digests["generate"],
                 "inject_failure": "generate" if ("generate", "", size, r) in inject else ""}
            gens[(size, r)] = g
            for kind in models:
                mseed = model_seed(size, r, kind)
                trains[(size, r, kind)] = {
                    "task": "train", "store": store_url, "size": size, "replica": r, "kind": kind, "seed": mseed,
                    "dataset_seed": dseed, "model_seed": mseed, "train_options": train_options,
                    "code": digests["train"],
                    "inject_failure": "train" if ("train", kind, size, r) in inject else ""}
                runs[(size, r, kind)] = {
                    "task": "run", "store": store_url, "size": size, "replica": r, "kind": kind,
                    "dataset_seed": dseed, "model_seed": mseed, "plant_seed": int(scenario.seed),
                    "scenario": sdoc, "runner": runner,
                    "code": digests["graph" if args.graph else "run"],
                    "inject_failure": "run" if ("run", kind, size, r) in inject else ""}
    return {"sizes": sizes, "datasets": datasets, "models": models, "generate": gens, "train": trains,
            "run": runs, "runner": runner, "train_options": train_options, "scenario": sdoc}


def resolve(store: Store, p: dict) -> dict:
    """The finished tasks' records, read from the store (the client's cache walk: dataset record ->
    its sha256 -> the model key -> its record -> the run key -> its record)."""
    done = {"generate": {}, "train": {}, "run": {}}
    for key, spec in p["generate"].items():
        rec = store.read_json(f"data/{dataset_key(spec)}.record.json")
        if rec is not None:
            done["generate"][key] = rec
    for key, spec in p["train"].items():
        ds = done["generate"].get(key[:2])
        if ds is None:
            continue
        rec = store.read_json(f"models/{model_key(spec, ds['sha256'])}.record.json")
        if rec is not None:
            done["train"][key] = rec
    for key, spec in p["run"].items():
        m = done["train"].get(key)
        if m is None:
            continue
        rec = store.read_json(f"runs/{run_key(spec, m['sha256'])}.record.json")
        if rec is not None:
            done["run"][key] = rec
    return done


def estimate_bytes(p: dict, done: dict) -> int:
    n = 0
    for key, spec in p["generate"].items():
        if key not in done["generate"]:
            n += BYTES_PER_SAMPLE * spec["size"] + BYTES_DATASET + BYTES_LOG
    n += (BYTES_MODEL + BYTES_LOG) * sum(1 for k in p["train"] if k not in done["train"])
    n += BYTES_RUN[p["runner"]] * sum(1 for k in p["run"] if k not in done["run"])
    return n


def _human(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1024 or unit == "PB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024.0
    return f"{n:.1f} PB"
