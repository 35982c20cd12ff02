"""The architecture, checked from the sources: each package declares in its package.xml what its
Python code imports, the repository's packages form an acyclic graph, the launch file and `sfc run`
run the same scenario, and no tracked file points outside the repository.

The import checker (tests/support/architecture.py) is shown to fail on small synthetic packages
first, so a green run on the repository means something.
"""
from __future__ import annotations

import argparse
import ast
import re
import subprocess
import textwrap
from pathlib import Path

import pytest
from conftest import ROOT
from support import architecture as arch

REPO = Path(ROOT)
LAUNCH_FILE = REPO / "sfc_bringup" / "launch" / "sfc_closed_loop.launch.py"


# ------------------------------------------------------------------------ the checker itself
def _package(root: Path, name: str, depends=(), sources=None) -> Path:
    d = root / name
    (d / name).mkdir(parents=True)
    deps = "\n".join(f"  <exec_depend>{x}</exec_depend>" for x in depends)
    (d / "package.xml").write_text(textwrap.dedent(f"""\
        <?xml version="1.0"?>
        <package format="3">
          <name>{name}</name>
          <version>0.0.0</version>
          <description>synthetic</description>
          <maintainer email="x@example.com">x</maintainer>
          <license>Apache-2.0</license>
        """) + deps + "\n</package>\n")
    (d / name / "__init__.py").write_text("")
    (d / "setup.py").write_text("from setuptools import setup\nsetup()\n")
    for rel, text in (sources or {}).items():
        (d / rel).parent.mkdir(parents=True, exist_ok=True)
        (d / rel).write_text(textwrap.dedent(text))
    return d


def test_checker_finds_an_undeclared_import_also_inside_a_function(tmp_path):
    _package(tmp_path, "sfc_ros", depends=["rclpy", "python3-numpy"], sources={
        "sfc_ros/a.py": """\
            import os, json                    # stdlib: nothing to declare
            import numpy as np                 # declared
            from . import b                    # relative: the package itself
            from sfc_ros import b as again     # the package itself
            import rclpy.node                  # declared

            def later():
                import yaml                    # not declared
                from sfc_contract.narx import LAG   # not declared
                return yaml, LAG
            """,
        "sfc_ros/b.py": "try:\n    import casadi\nexcept ImportError:\n    casadi = None\n",
        "launch/x.launch.py": "from launch import LaunchDescription\n",
    })
    [m] = arch.find_manifests(tmp_path)
    r = arch.check_package(m, tmp_path)
    assert not r.ok
    assert set(r.missing) == {"python3-yaml", "sfc_contract", "python3-casadi", "launch"}
    assert r.missing["python3-yaml"] == ["sfc_ros/sfc_ros/a.py:8"]
    assert r.missing["launch"] == ["sfc_ros/launch/x.launch.py:1"]
    assert r.missing["python3-casadi"] == ["sfc_ros/sfc_ros/b.py:2 (optional)"]   # still to be declared
    assert not r.unknown
    text = arch.format_reports([r])
    assert "sfc_ros: imports sfc_contract without declaring it (sfc_ros/sfc_ros/a.py:9)" in text
    # setup.py (setuptools) is the build script, not the package's code
    assert "python3-setuptools" not in r.missing


def test_checker_reports_a_module_it_cannot_map_and_one_no_package_may_import(tmp_path):
    _package(tmp_path, "sfc_contract", sources={"sfc_contract/a.py": "import frobnicator\n",
                                                "sfc_contract/b.py": "def f():\n    from sfc_cli import run\n"})
    [m] = arch.find_manifests(tmp_path)
    r = arch.check_package(m, tmp_path)
    assert not r.ok and r.unknown == {"frobnicator": ["sfc_contract/sfc_contract/a.py:1"]}
    assert r.forbidden == {"sfc_cli": ["sfc_contract/sfc_contract/b.py:2"]}
    assert "imports sfc_cli (the sfc command line" in arch.format_reports([r])


def test_checker_passes_a_package_that_declares_what_it_imports(tmp_path):
    _package(tmp_path, "sfc_plant", depends=["sfc_contract", "python3-yaml"],
             sources={"sfc_plant/a.py": "import yaml\nfrom sfc_contract import narx\n"})
    [m] = arch.find_manifests(tmp_path)
    assert arch.check_package(m, tmp_path).ok


def test_checker_finds_a_dependency_cycle(tmp_path):
    _package(tmp_path, "sfc_a", depends=["sfc_b", "rclpy"])
    _package(tmp_path, "sfc_b", depends=["sfc_c"])
    _package(tmp_path, "sfc_c", depends=["sfc_a"])
    _package(tmp_path, "sfc_d", depends=["sfc_a"])
    graph = arch.package_graph(arch.find_manifests(tmp_path))
    assert graph["sfc_a"] == {"sfc_b"}          # rclpy is not a repository package
    assert arch.find_cycle(graph) == ["sfc_a", "sfc_b", "sfc_c", "sfc_a"]
    graph["sfc_c"] = set()
    assert arch.find_cycle(graph) is None


def test_checker_reads_depend_and_exec_depend_not_test_depend(tmp_path):
    d = _package(tmp_path, "sfc_x")
    (d / "package.xml").write_text(
        '<?xml version="1.0"?>\n<package format="3"><name>sfc_x</name>'
        "<depend>std_msgs</depend><exec_depend>rclpy</exec_depend>"
        "<test_depend>python3-yaml</test_depend></package>\n")
    (d / "sfc_x" / "a.py").write_text("import std_msgs.msg\nimport rclpy\nimport yaml\n")
    [m] = arch.find_manifests(tmp_path)
    r = arch.check_package(m, tmp_path)
    assert set(r.missing) == {"python3-yaml"}


# ------------------------------------------------------------------------ the repository
def _manifests():
    ms = arch.find_manifests(REPO)
    names = {m.name for m in ms}
    # every package of the architecture is found; new ones count too
    assert set(arch.REPO_PACKAGES) <= names, set(arch.REPO_PACKAGES) - names
    # every package's directory is its name
    assert {m.name: m.path.parent.name for m in ms} == {m.name: m.name for m in ms}
    return ms


REPO_PACKAGE_NAMES = sorted({m.name for m in arch.find_manifests(REPO)} | set(arch.REPO_PACKAGES))


@pytest.mark.parametrize("package", REPO_PACKAGE_NAMES)
def test_package_declares_every_import(package):
    ms = _manifests()
    [m] = [m for m in ms if m.name == package]
    report = arch.check_package(m, REPO, repo_packages={x.name for x in ms})
    assert report.ok, "\n" + arch.format_reports([report])


def test_repository_packages_form_an_acyclic_graph():
    graph = arch.package_graph(_manifests())
    cycle = arch.find_cycle(graph)
    assert cycle is None, "dependency cycle: " + " -> ".join(cycle)


def test_launch_file_imports_are_declared_by_sfc_bringup():
    [m] = [m for m in _manifests() if m.name == "sfc_bringup"]
    imports = arch.imports_of(LAUNCH_FILE, REPO)
    assert {"launch", "launch_ros", "ament_index_python", "sfc_contract"} <= {i.module for i in imports}
    report = arch.check_package(m, REPO, files=[LAUNCH_FILE])
    assert report.ok, "\n" + arch.format_reports([report])


# ------------------------------------------------------------------------ one scenario, two readers
def _launch_tree():
    return ast.parse(LAUNCH_FILE.read_text(encoding="utf-8"))


def _default_scenario_of_launch_file(tree) -> str:
    """The default of the launch argument "scenario" -- DeclareLaunchArgument("scenario",
    default_value=...) or a row ("scenario", default, description) of the table the file declares
    its arguments from -- resolved to a string (a literal, or a name imported from
    sfc_contract.scenario)."""
    for node in ast.walk(tree):
        default = None
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "DeclareLaunchArgument" \
                and node.args and isinstance(node.args[0], ast.Constant) and node.args[0].value == "scenario":
            [default] = [k.value for k in node.keywords if k.arg == "default_value"]
        elif isinstance(node, ast.Tuple) and len(node.elts) == 3 and isinstance(node.elts[0], ast.Constant) \
                and node.elts[0].value == "scenario":
            default = node.elts[1]
        if default is not None:
            if isinstance(default, ast.Constant):
                return default.value
            assert isinstance(default, ast.Name), ast.dump(default)
            imported = {a.asname or a.name: n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                        for a in n.names}
            assert imported.get(default.id) == "sfc_contract.scenario", (default.id, imported)
            import sfc_contract.scenario as sc

            return getattr(sc, default.id)
    raise AssertionError("the launch file declares no 'scenario' argument")


def _calls_in(func: ast.FunctionDef) -> set:
    out = set()
    for n in ast.walk(func):
        if isinstance(n, ast.Call):
            f = n.func
            out.add(f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None))
    return out


def test_launch_file_and_sfc_run_start_the_same_graph(tmp_path):
    """One graph specification (sfc_contract.graph.closed_loop_graph): the launch file's
    ClosedLoopValues action and sfc run build their nodes from it, for the same case study 1 (the
    launch file's arguments are evaluated as written there)."""
    from sfc_cli import run as sfc_run
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.api import scenario_from_args

    tree = _launch_tree()
    launch_default = _default_scenario_of_launch_file(tree)
    parser = argparse.ArgumentParser()
    sfc_run.add_arguments(parser)
    args = parser.parse_args([])
    assert args.scenario == launch_default == "case_study_1"

    [values] = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "ClosedLoopValues"]
    [graph_fn] = [n for n in values.body if isinstance(n, ast.FunctionDef) and n.name == "execute"]
    calls = _calls_in(graph_fn)
    assert {"load_scenario", "with_overrides", "closed_loop_graph"} <= calls, calls
    assert "Node" in _calls_in(tree)
    assert not {"plant_parameters", "mpc_parameters"} & _calls_in(tree), "the launch file computes parameters itself"
    from sfc_experiments import api

    [spec_fn] = [n for n in ast.parse(Path(api.__file__).read_text()).body
                 if isinstance(n, ast.FunctionDef) and n.name == "graph_spec"]
    assert "closed_loop_graph" in _calls_in(spec_fn)
    assert api.load_scenario is load_scenario

    # the launch file's scenario with no seed / max_steps overrides ('' arguments)
    overrides = [n for n in ast.walk(graph_fn) if isinstance(n, ast.Call)
                 and getattr(n.func, "attr", None) == "with_overrides"]
    assert len(overrides) == 1
    # the launch file's own helpers (plain Python) evaluate the arguments, each '' here
    helpers = {}
    exec(compile(ast.Module([n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "_int"], []),
                 str(LAUNCH_FILE), "exec"), helpers)
    kwargs = {k.arg: eval(compile(ast.Expression(k.value), str(LAUNCH_FILE), "eval"),
                          helpers, {"arg": lambda name: ""})
              for k in overrides[0].keywords}
    assert kwargs == {"seed": None, "control_steps": None}
    scenario = scenario_from_args(args)
    assert scenario == load_scenario(launch_default).with_overrides(**kwargs)
    out = str(tmp_path / "bag")
    spec = api.graph_spec(sfc_run.request_from_args(args), scenario, out, "key")
    assert spec == closed_loop_graph(scenario, "cqr", output_dir=out, authority_key_file="key")
    assert spec.roles == ("recorder", "estimator", "mpc", "plant") and spec.end_role == "plant"
    plant = spec.node("plant").parameters
    # case study 1: seed 1, 4 warm-up + 150 control steps (outlets 0..153), w_cryst 0.01 -> 0.001
    # after 35 control steps, i.e. (4 + 35) x 50 s = 1950 s after step 0
    assert plant["seed"] == 1
    assert plant["max_steps"] == 4 + 150 - 1 == 153
    assert plant["feed_schedule_times_s"] == [1950.0] and plant["feed_schedule_w_cryst"] == [0.001]
    assert plant["w_cryst"] == 0.01 and plant["mode"] == "lockstep"
    assert {k: plant[k] for k in scenario.plant_parameters()} == scenario.plant_parameters()
    mpc = spec.node("mpc").parameters
    assert {k: mpc[k] for k in scenario.mpc_parameters()} == scenario.mpc_parameters()
    assert plant["authority_key_file"] == mpc["authority_key_file"] == "key"


# ------------------------------------------------------------------------ no path outside the repository
#: what points outside the repository (a machine's folders, a sibling checkout, the design notes
#: that are not part of it) or at the build machine of the ROS wheels
#: (assembled from parts, so that this file itself names none of them)
WORK, HOME, ROOT_DIR, SHARED, NOTES, WHEEL_BUILD = (
    "/" + "work/", "/" + "home/", "/" + "root/", ".." + "/shared", "DESIGN" + ".md", "/" + "opt/python")
FORBIDDEN = (WORK, HOME, ROOT_DIR, SHARED, NOTES, WHEEL_BUILD)
#: (file, string) pairs that are allowed, each for its reason
ALLOWED = {
    # rewrites exactly this prefix, which the PyPI ROS wheels' CMake files name, to the local one
    ("scripts/fix_ros_wheels.py", WHEEL_BUILD),
    # CI and tests may build the real ROS 2 command line from the sources CI keeps beside the
    # repository (the project rules' one exception); a plain clone has none and skips
    ("scripts/ros2cli.sh", SHARED),
}


def _tracked_text_files(repo: Path):
    out = subprocess.run(["git", "ls-files", "-z"], cwd=repo, capture_output=True, check=True).stdout
    for rel in out.decode().split("\0"):
        if not rel or re.fullmatch(r"bags/.*\.mcap", rel):
            continue
        path = repo / rel
        if not path.is_file():
            continue                  # deleted in the working tree, not yet committed
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue                  # binary
        yield rel, data.decode("utf-8", errors="replace")


def outside_references(repo: Path) -> list:
    """``file:line: 'string': line`` for every forbidden string in a tracked text file."""
    hits = []
    for rel, text in _tracked_text_files(repo):
        if (rel, None) in ALLOWED:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            for s in FORBIDDEN:
                if s in line and (rel, s) not in ALLOWED:
                    hits.append(f"{rel}:{lineno}: {s!r}: {line.strip()[:120]}")
    return hits


def test_no_tracked_file_references_a_path_outside_the_repository():
    hits = outside_references(REPO)
    assert not hits, f"{len(hits)} reference(s) outside the repository:\n" + "\n".join(hits)


def test_path_check_sees_a_planted_reference(tmp_path):
    """The scan itself, on a throwaway repository: a tracked text file with such a path is
    reported with its line; binary and untracked files are not read."""
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "a.md").write_text(f"fine\nsee {NOTES} and {HOME}me/x\n")
    (tmp_path / "b.bin").write_bytes(b"\0" + f"{HOME}x".encode())
    (tmp_path / "untracked.md").write_text(f"{ROOT_DIR}x\n")
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "fix_ros_wheels.py").write_text(f'BUILD = "{WHEEL_BUILD}/cp311"\n{ROOT_DIR}\n')
    subprocess.run(["git", "-C", str(tmp_path), "add", "a.md", "b.bin", "scripts"], check=True)
    hits = outside_references(tmp_path)
    assert [h.split(": ")[0:2] for h in hits] == [["a.md:2", repr(HOME)], ["a.md:2", repr(NOTES)],
                                                  ["scripts/fix_ros_wheels.py:2", repr(ROOT_DIR)]], hits


#: the packages a running graph installs and imports (the ROS packages); benchmarks live in sfc_bench
RUNTIME_DIRS = ("sfc_contract", "sfc_ros", "sfc_plant", "sfc_estimator", "sfc_mpc_node", "sfc_bags", "sfc_bringup",
                "sfc_testing", "sfc_foxglove", "sfc_interfaces")


def test_no_runtime_package_imports_a_benchmark_or_do_mpc():
    """Issue 26: every benchmark is in sfc_bench, and do-mpc (the benchmark's reference) is no
    dependency of a package the graph runs: neither an import (anywhere in a file, functions
    included) nor a package.xml dependency."""
    import ast
    from pathlib import Path

    found = []
    for sub in RUNTIME_DIRS:
        for path in sorted(Path(ROOT, sub).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                found += [f"{path.relative_to(ROOT)}: {n}" for n in names
                          if n.split(".")[0] in ("sfc_bench", "do_mpc")]
        xml = Path(ROOT, sub, "package.xml")
        if xml.is_file() and "do-mpc" in xml.read_text(encoding="utf-8"):
            found.append(f"{sub}/package.xml: do-mpc")
    assert not found, found
