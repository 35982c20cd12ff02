"""Checks of the package architecture: what each package imports against what its package.xml
declares, and the dependency graph of the repository's packages.

Used by tests/test_architecture.py on the real repository and on small synthetic packages (so the
checker itself is shown to fail where it must).
"""
from __future__ import annotations

import ast
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Set

#: the packages of this repository (their Python module has the package's name)
REPO_PACKAGES = frozenset({
    "sfc_contract", "sfc_ros", "sfc_plant", "sfc_estimator", "sfc_mpc_node", "sfc_training",
    "sfc_bags", "sfc_bringup", "sfc_testing", "sfc_interfaces", "sfc_foxglove",
})

#: ROS 2 packages a Python module of the same name comes from (declared under that name)
ROS_PACKAGES = frozenset({
    "rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "rosgraph_msgs",
    "diagnostic_msgs", "launch", "launch_ros", "launch_testing", "ament_index_python",
    "rosidl_runtime_py", "rosidl_parser", "rosbag2_py", "rpyutils", "rclpy_message_converter",
    "sensor_msgs", "geometry_msgs", "lifecycle_msgs", "action_msgs", "unique_identifier_msgs",
    "type_description_interfaces", "service_msgs", "statistics_msgs", "ros2cli", "ros2param",
})

#: third-party Python modules -> the rosdep key a package.xml declares for them
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "yaml": "python3-yaml",
    "scipy": "python3-scipy",
    "matplotlib": "python3-matplotlib",
    "torch": "python3-torch",
    "casadi": "python3-casadi",
    "numba": "python3-numba",
    "threadpoolctl": "python3-threadpoolctl",
    "mcap": "python3-mcap",
    "mcap_ros2": "python3-mcap-ros2",
    "rosbags": "python3-rosbags",
    "pandas": "python3-pandas",
    "do_mpc": "python3-do-mpc",
    "zstandard": "python3-zstandard",
    "lz4": "python3-lz4",
    "pytest": "python3-pytest",
    "setuptools": "python3-setuptools",
    "psutil": "python3-psutil",
    "PIL": "python3-pil",
    "sklearn": "python3-sklearn",
    "h5py": "python3-h5py",
    "tqdm": "python3-tqdm",
    "pyarrow": "python3-pyarrow",
    "websockets": "python3-websockets",
    "foxglove": "python3-foxglove-sdk",
}

#: modules of this repository that are not ROS packages: no package may import them
NOT_PACKAGES = {
    "sfc_cli": "the sfc command line (bin/sfc), not a ROS package; it uses the packages, not the "
               "other way round",
    "sfc_experiments": "the experiment layer (a plain Python package under sfc_cli), not a ROS package; "
                       "it uses the packages, not the other way round",
    "conftest": "the test suite's setup", "support": "the test suite's helpers",
}

#: package.xml elements that make a dependency available when the package's code runs
RUN_DEPEND_TAGS = ("depend", "exec_depend")
#: elements that put an edge into the package graph (any dependency but test-only)
GRAPH_DEPEND_TAGS = ("depend", "exec_depend", "build_depend", "build_export_depend")

#: files that are not the package's code: the setuptools build script runs under colcon's build
#: tool, not as part of the package
SKIP_FILES = frozenset({"setup.py"})
SKIP_DIRS = frozenset({"__pycache__", "build", "install", "log", ".pytest_cache"})


@dataclass
class Manifest:
    name: str
    path: Path
    depends: Dict[str, Set[str]] = field(default_factory=dict)   # tag -> names

    def declared(self, tags: Iterable[str] = RUN_DEPEND_TAGS) -> Set[str]:
        out: Set[str] = set()
        for tag in tags:
            out |= self.depends.get(tag, set())
        return out


@dataclass(frozen=True)
class Import:
    module: str          # top-level module name
    file: str            # relative to the repository root (or the scanned root)
    line: int
    optional: bool = False   # inside ``try: ... except ImportError`` (still to be declared)

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}" + (" (optional)" if self.optional else "")


def parse_manifest(path: Path) -> Manifest:
    """Name and dependencies of a package.xml (format 2 or 3)."""
    root = ET.parse(path).getroot()
    name_el = root.find("name")
    if name_el is None or not (name_el.text or "").strip():
        raise ValueError(f"{path}: no <name>")
    m = Manifest(name=name_el.text.strip(), path=Path(path))
    for tag in ("depend", "exec_depend", "build_depend", "build_export_depend", "test_depend",
                "buildtool_depend"):
        m.depends[tag] = {(e.text or "").strip() for e in root.findall(tag) if (e.text or "").strip()}
    return m


def find_manifests(root: Path) -> List[Manifest]:
    """Every package.xml one level below the repository root (sfc_*/)."""
    return [parse_manifest(p) for p in sorted(Path(root).glob("*/package.xml"))]


def python_files(package_dir: Path) -> List[Path]:
    out = []
    for dirpath, dirnames, filenames in os.walk(package_dir):
        dirnames[:] = sorted(d for d in dirnames if d not in SKIP_DIRS and not d.startswith("."))
        rel_depth = len(Path(dirpath).relative_to(package_dir).parts)
        for f in sorted(filenames):
            if f.endswith(".py") and not (rel_depth == 0 and f in SKIP_FILES):
                out.append(Path(dirpath) / f)
    return out


def own_modules(package_dir: Path) -> Set[str]:
    """Top-level Python modules a package provides: its directories with an __init__.py."""
    return {p.parent.name for p in Path(package_dir).glob("*/__init__.py")}


def imports_of(path: Path, rel_to: Optional[Path] = None) -> List[Import]:
    """Top-level module names of every absolute ``import x`` / ``from x import y`` in a file,
    at any depth (inside functions and try blocks too)."""
    text = Path(path).read_text(encoding="utf-8")
    tree = ast.parse(text, filename=str(path))
    name = str(Path(path).relative_to(rel_to)) if rel_to else str(path)
    guarded = _import_guarded_lines(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out.append(Import(alias.name.split(".")[0], name, node.lineno, node.lineno in guarded))
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module:
                out.append(Import(node.module.split(".")[0], name, node.lineno, node.lineno in guarded))
    return out


def _import_guarded_lines(tree) -> Set[int]:
    """Lines of the bodies of ``try`` blocks that catch ImportError / ModuleNotFoundError."""
    lines: Set[int] = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Try):
            continue
        caught = set()
        for h in node.handlers:
            for t in (h.type.elts if isinstance(h.type, ast.Tuple) else [h.type]):
                if isinstance(t, ast.Name):
                    caught.add(t.id)
        if caught & {"ImportError", "ModuleNotFoundError"}:
            for stmt in node.body:
                lines.update(range(stmt.lineno, (stmt.end_lineno or stmt.lineno) + 1))
    return lines


def required_key(module: str, repo_packages: Iterable[str] = REPO_PACKAGES) -> Optional[str]:
    """The package.xml name an import needs, '' for none (stdlib), None for an unknown module."""
    if module in sys.stdlib_module_names:
        return ""
    if module in repo_packages or module in ROS_PACKAGES:
        return module
    return ROSDEP_KEYS.get(module)


@dataclass
class PackageReport:
    name: str
    missing: Dict[str, List[str]] = field(default_factory=dict)   # key -> ["file:line", ...]
    unknown: Dict[str, List[str]] = field(default_factory=dict)   # module -> ["file:line", ...]
    forbidden: Dict[str, List[str]] = field(default_factory=dict)  # module -> ["file:line", ...]
    unused: Set[str] = field(default_factory=set)                 # declared, never imported

    @property
    def ok(self) -> bool:
        return not self.missing and not self.unknown and not self.forbidden


def check_package(manifest: Manifest, rel_to: Path, files: Optional[Iterable[Path]] = None,
                  repo_packages: Iterable[str] = REPO_PACKAGES) -> PackageReport:
    """Every import of the package's Python files (all of them, or ``files``) is declared.
    ``repo_packages``: the repository's package names (imports of those need a declaration)."""
    repo_packages = set(repo_packages)
    pkg_dir = manifest.path.parent
    own = own_modules(pkg_dir) | {manifest.name}
    declared = manifest.declared()
    report = PackageReport(manifest.name)
    used: Set[str] = set()
    for f in (python_files(pkg_dir) if files is None else files):
        for imp in imports_of(f, rel_to):
            if imp.module in own:
                continue
            key = required_key(imp.module, repo_packages)
            where = imp.where
            if imp.module in NOT_PACKAGES:
                report.forbidden.setdefault(imp.module, []).append(where)
            elif key is None:
                report.unknown.setdefault(imp.module, []).append(where)
            elif key:
                used.add(key)
                if key not in declared:
                    report.missing.setdefault(key, []).append(where)
    # what is declared as a library but never imported (informational: an executable the package
    # starts, e.g. the bringup's nodes, is a legitimate exec_depend without an import)
    report.unused = {d for d in declared if d not in used
                     and (d in repo_packages or d in ROS_PACKAGES or d in ROSDEP_KEYS.values())}
    return report


def package_graph(manifests: Iterable[Manifest]) -> Dict[str, Set[str]]:
    """Repository package -> the repository packages it declares (test-only dependencies aside)."""
    ms = list(manifests)
    names = {m.name for m in ms}
    return {m.name: {d for d in m.declared(GRAPH_DEPEND_TAGS) if d in names and d != m.name}
            for m in ms}


def find_cycle(graph: Dict[str, Set[str]]) -> Optional[List[str]]:
    """A dependency cycle as [a, b, ..., a], or None when the graph is acyclic."""
    WHITE, GREY, BLACK = 0, 1, 2
    color = {n: WHITE for n in graph}
    stack: List[str] = []

    def visit(n: str) -> Optional[List[str]]:
        color[n] = GREY
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if color.get(d, WHITE) == GREY:
                return stack[stack.index(d):] + [d]
            if color.get(d, WHITE) == WHITE:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        color[n] = BLACK
        return None

    for n in sorted(graph):
        if color[n] == WHITE:
            found = visit(n)
            if found:
                return found
    return None


def format_reports(reports: Iterable[PackageReport]) -> str:
    lines = []
    for r in reports:
        for key, where in sorted(r.missing.items()):
            lines.append(f"{r.name}: imports {key} without declaring it ({', '.join(where[:5])}"
                         f"{', ...' if len(where) > 5 else ''})")
        for mod, where in sorted(r.forbidden.items()):
            lines.append(f"{r.name}: imports {mod} ({NOT_PACKAGES[mod]}) ({', '.join(where[:5])})")
        for mod, where in sorted(r.unknown.items()):
            lines.append(f"{r.name}: imports {mod}, a module with no known rosdep key "
                         f"({', '.join(where[:5])}): add it to ROSDEP_KEYS or ROS_PACKAGES")
    return "\n".join(lines)
