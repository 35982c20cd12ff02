"""What decides a case-study-2 task's result, as content keys: its seeds, its options, the
sha256 of its upstream artifact and a digest of the code it runs.

The code digest of a kind of task is derived from the code, not from a list kept by hand: an import
walk (:func:`task_files`) from the task's entry points (:data:`ENTRY_POINTS`) over the project's
source files, following every ``import`` / ``from ... import`` anywhere in a module (also inside
functions: the imports a call makes later count as well), plus the parameter files the closed loop
reads (those the graph specification names). Changing a file a task can import changes its key;
changing one it never imports does not. The walk reads the sources as text (``ast``): nothing is
imported, so the client never imports torch or rclpy to compute a key.
"""
from __future__ import annotations

import ast
import hashlib
import json
import re
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Optional, Set, Tuple

import numpy as np

from sfc_mpc_node.surrogate.artifact import KINDS  # noqa: F401 (the model kinds, one home; cs2 takes them from here)

#: the options of ``sfc generate`` that shape a dataset (its defaults)
GEN_OPTIONS = {"samples_per_traj": 500, "burn_in": 10}
#: the ``sfc train`` options of the sweep (split seed of the trajectories; no steady-state extra)
TRAIN_OPTIONS = {"split_seed": 0, "threads": 1, "steady_state": False}

#: where each kind of task enters the project: ``module`` (the whole module) or ``module:function``
#: (the module's top level and that function). "graph" adds the node executables of the graph
#: specification (their setup.py console scripts) to "run".
ENTRY_POINTS = {
    # what the tasks call (sfc_case_study2.tasks): the generator, the training function, the
    # experiment API (and, below it, the runner of each kind)
    "generate": ("sfc_training.datagen:generate",),
    "train": ("sfc_training.cli:train_artifact", "sfc_training.cli:load_splits"),
    "run": ("sfc_experiments.api:run_experiment", "sfc_experiments.inprocess:run_inprocess",
            "sfc_experiments.kpi:control_kpis"),
    "graph": ("sfc_experiments.api:run_experiment", "sfc_experiments.kpi:bag_kpis"),
}
#: the message definitions the graph's nodes exchange (built into sfc_interfaces, not imported from
#: the source tree)
GRAPH_DATA = ("sfc_interfaces/msg",)


# ------------------------------------------------------------------------------------ seeds
def dataset_seed(size: int, replica: int) -> int:
    """Seed of the dataset of (size, replica): deterministic, distinct per pair, recorded in the output."""
    return int(np.random.SeedSequence([2, size, replica]).generate_state(1, dtype=np.uint32)[0] >> 1)


def model_seed(size: int, replica: int, kind: str) -> int:
    """Training seed of model `kind` on the dataset of (size, replica)."""
    k = KINDS.index(kind) + 1
    return int(np.random.SeedSequence([2, size, replica, k]).generate_state(1, dtype=np.uint32)[0] >> 1)


# ------------------------------------------------------------------------------------ the import walk
def source_root() -> Path:
    from sfc_contract.paths import source_root as root

    r = root()
    if r is None:
        raise RuntimeError("case study 2 runs from a source checkout of sfc (sfc_contract is installed elsewhere)")
    return r


def python_packages(root: Path) -> Dict[str, Path]:
    """Top-level Python package name -> its directory, for every ``<dir>/<package>/__init__.py`` of
    the checkout (``sfc_bags/sfc_bags``, ``sfc_cli/sfc_cli``, ...)."""
    out = {}
    for init in sorted(root.glob("*/*/__init__.py")):
        pkg = init.parent
        if pkg.parent.name.startswith(".") or pkg.parent.name in ("ros_ws", "tests", "build", "install"):
            continue
        out.setdefault(pkg.name, pkg)
    return out


def _module_files(name: str, packages: Dict[str, Path]) -> List[Path]:
    """The files importing ``name`` runs: its parent packages' ``__init__.py`` and the module (an
    empty list for a module outside the project, or a name that is no module)."""
    parts = name.split(".")
    if parts[0] not in packages:
        return []
    base = packages[parts[0]].parent
    out = []
    for i in range(1, len(parts)):
        init = base.joinpath(*parts[:i], "__init__.py")
        if init.is_file():
            out.append(init)
    p = base.joinpath(*parts)
    if p.with_suffix(".py").is_file():
        out.append(p.with_suffix(".py"))
    elif (p / "__init__.py").is_file():
        out.append(p / "__init__.py")
    else:
        return []
    return out


def _module_name(path: Path, packages: Dict[str, Path]) -> str:
    for top, pkg in packages.items():
        try:
            rel = path.relative_to(pkg.parent)
        except ValueError:
            continue
        if rel.parts[0] == top:
            parts = list(rel.with_suffix("").parts)
            return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
    raise ValueError(f"{path}: not a module of the project")


def _imported_names(nodes: Iterable[ast.AST], module: str, is_package: bool) -> Set[str]:
    """Every module name the statements may import (``from a import b``: ``a`` and ``a.b``)."""
    names: Set[str] = set()
    pkg_parts = module.split(".") if is_package else module.split(".")[:-1]
    for node in _import_statements(nodes):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
            continue
        if node.level:
            base = pkg_parts[:len(pkg_parts) - node.level + 1]
            mod = ".".join(base + ([node.module] if node.module else []))
        else:
            mod = node.module or ""
        if mod:
            names.add(mod)
        names.update(f"{mod}.{a.name}" for a in node.names if a.name != "*")
    return names


def _import_statements(nodes: Iterable[ast.AST]) -> Iterator[ast.AST]:
    """The import statements among ``nodes`` and every statement nested in them (imports are
    statements: expressions need no visit)."""
    todo = list(nodes)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
            continue
        for name in ("body", "orelse", "finalbody", "handlers", "cases"):
            sub = getattr(node, name, None)
            if isinstance(sub, list):
                todo.extend(sub)


_PARSED: Dict[Path, Tuple[bytes, ast.Module]] = {}


def _parse(path: Path) -> ast.Module:
    """The syntax tree of ``path`` (kept while the file's bytes are the same)."""
    data = path.read_bytes()
    hit = _PARSED.get(path)
    if hit is None or hit[0] != data:
        hit = _PARSED[path] = (data, ast.parse(data, filename=str(path)))
    return hit[1]


def _statements(tree: ast.Module, function: Optional[str]) -> List[ast.AST]:
    """The whole module, or its top level and one function (the other functions' bodies left out)."""
    if function is None:
        return list(tree.body)
    return [n for n in tree.body
            if not (isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name != function)]


def task_files(entries: Iterable[str], root: Optional[Path] = None) -> List[Path]:
    """The project's source files the entry points (``module`` or ``module:function``) can import,
    transitively, sorted."""
    root = Path(root) if root is not None else source_root()
    packages = python_packages(root)
    seen: Set[Path] = set()
    todo: List[Tuple[Path, Optional[str]]] = []
    for entry in entries:
        module, _, function = entry.partition(":")
        files = _module_files(module, packages)
        if not files:
            raise ValueError(f"entry point {entry}: no module {module} under {root}")
        todo += [(f, None) for f in files[:-1]] + [(files[-1], function or None)]
    partial: Set[Tuple[Path, str]] = set()     # (module, function) walked: two functions of one module both count
    while todo:
        path, function = todo.pop()
        if path in seen or (function is not None and (path, function) in partial):
            continue
        if function is not None:
            partial.add((path, function))
        else:
            seen.add(path)
        tree = _parse(path)
        module = _module_name(path, packages)
        for name in _imported_names(_statements(tree, function), module, path.name == "__init__.py"):
            todo += [(f, None) for f in _module_files(name, packages)]
    return sorted(seen | {p for p, _ in partial})


def console_script_module(root: Path, package: str, executable: str) -> str:
    """The module of a node executable, from its package's setup.py (``exe = module:main``)."""
    packages = python_packages(root)
    setup = (packages[package].parent / "setup.py") if package in packages else None
    if setup is None or not setup.is_file():
        raise ValueError(f"{package}: no setup.py under {root}")
    m = re.search(rf"['\"]\s*{re.escape(executable)}\s*=\s*([\w.]+)\s*:\s*\w+", setup.read_text())
    if m is None:
        raise ValueError(f"{setup}: no console script {executable}")
    return m.group(1)


def _graph_spec(record: bool):
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario

    return closed_loop_graph(load_scenario("case_study_1"), "nn", record=record)


def code_files(kind: str, root: Optional[Path] = None) -> List[Path]:
    """Every file the result of a task of this kind depends on ("graph": "run" and the graph's)."""
    root = Path(root) if root is not None else source_root()
    if kind not in ENTRY_POINTS:
        raise ValueError(f"no task kind {kind!r}; known: {', '.join(ENTRY_POINTS)}")
    entries = list(ENTRY_POINTS[kind])
    data: List[Path] = []
    if kind in ("run", "graph"):
        spec = _graph_spec(record=kind == "graph")     # in-process: no recorder
        # the parameter files the nodes (and the in-process runner) read, as the spec names them
        data += [root / Path(n.params_file).relative_to(_bringup_root(n.params_file)) for n in spec.nodes
                 if n.params_file]
        if kind == "graph":
            entries = list(ENTRY_POINTS["run"]) + entries
            entries += [console_script_module(root, n.package, n.executable) for n in spec.nodes]
            for part in GRAPH_DATA:
                data += sorted((root / part).glob("*.msg"))
    files = set(task_files(entries, root)) | {p for p in data if p.is_file()}
    return sorted(files)


def _bringup_root(params_file: str) -> Path:
    """The checkout a spec's (absolute) parameter file lives in: the parent of ``sfc_bringup``."""
    p = Path(params_file)
    for parent in p.parents:
        if parent.name == "sfc_bringup":
            return parent.parent
    raise ValueError(f"{params_file}: not a file of sfc_bringup")


def code_digest(kind: str, root: Optional[Path] = None) -> str:
    """sha256 over the paths and contents of :func:`code_files` (16 hex digits)."""
    root = Path(root) if root is not None else source_root()
    h = hashlib.sha256()
    for f in code_files(kind, root):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def code_digests(root: Optional[Path] = None) -> Dict[str, str]:
    return {k: code_digest(k, root) for k in ("generate", "train", "run", "graph")}


# ------------------------------------------------------------------------------------ content keys
def content_key(kind: str, inputs: Dict[str, Any]) -> str:
    """The content key of a task: sha256 of its kind and inputs (canonical JSON)."""
    text = json.dumps({"task": kind, **inputs}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def dataset_key(spec: dict) -> str:
    return content_key("generate", {"size": spec["size"], "seed": spec["seed"], "options": GEN_OPTIONS,
                                    "code": spec["code"]})


def model_key(spec: dict, dataset_sha256: str) -> str:
    return content_key("train", {"kind": spec["kind"], "seed": spec["seed"], "options": spec["train_options"],
                                 "dataset_sha256": dataset_sha256, "code": spec["code"]})


def run_key(spec: dict, model_sha256: str) -> str:
    return content_key("run", {"kind": spec["kind"], "scenario": spec["scenario"], "runner": spec["runner"],
                               "model_sha256": model_sha256, "code": spec["code"]})


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
