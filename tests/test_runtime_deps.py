"""The runtime without torch (issue 17): requirements.txt is what the graph and `make demo` need,
requirements-dev.txt the rest (training, case study 2, tests); constraints.txt pins both.

The behaviour is checked by running the demo's own command with every dev-only package made
unimportable (a directory of packages whose import fails, first on PYTHONPATH, inherited by every
node process): what `make demo` runs must never import them. A fresh clone's `make demo` in a venv
with the runtime alone is the full check (README: install sizes and times).
"""
from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

from conftest import ROOT

#: the distributions only requirements-dev.txt has, and the modules they provide
DEV_ONLY = {"torch": "torch", "do-mpc": "do_mpc", "dask": "dask", "distributed": "distributed",
            "rosbags": "rosbags", "websockets": "websockets", "pytest": "pytest", "ruff": None}


def _pins(path: Path) -> dict:
    out = {}
    for ln in path.read_text().splitlines():
        ln = ln.split("#")[0].strip()
        if not ln or ln.startswith("-r "):
            continue
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)(\[[^\]]+\])?==(\S+)", ln)
        assert m, f"{path.name}: {ln!r} is not pinned as name==version"
        out[m.group(1).lower().replace("_", "-")] = m.group(3)
    return out


def test_requirements_split_and_pinned():
    runtime, dev = _pins(Path(ROOT, "requirements.txt")), _pins(Path(ROOT, "requirements-dev.txt"))
    constraints = _pins(Path(ROOT, "constraints.txt"))
    assert "-r requirements.txt" in Path(ROOT, "requirements-dev.txt").read_text().splitlines()
    assert set(dev) == set(DEV_ONLY), set(dev) ^ set(DEV_ONLY)
    assert not set(runtime) & set(dev)
    for name, version in {**runtime, **dev}.items():
        assert constraints.get(name) == version, (name, version, constraints.get(name))
    assert {"numpy", "casadi", "mcap", "ros-jazzy-rclpy"} <= set(runtime)


def test_demo_command_runs_without_the_dev_dependencies(tmp_path, ros_domain):
    """make demo's tracking sweep (open- and closed-loop graphs, the bags' KPIs and figure; the
    case-study sweep runs the same code per model), 3 steps, with torch, do-mpc, dask, distributed,
    rosbags, websockets and pytest unimportable in the command and in every node."""
    block = tmp_path / "blocked"
    for module in filter(None, DEV_ONLY.values()):
        (block / module).mkdir(parents=True)
        (block / module / "__init__.py").write_text(
            f"raise ImportError('{module} is not part of the runtime (requirements.txt)')\n")
    from sfc_ros.launcher import ros_env

    env = ros_env(ros_domain)
    env["PYTHONPATH"] = f"{block}{os.pathsep}{env.get('PYTHONPATH', '')}"
    p = subprocess.run([f"{ROOT}/bin/sfc", "sweep", "--scenario", "tracking", "--compare-open-loop",
                        "--models", "nn", "--steps", "3", "--out-dir", str(tmp_path / "out"),
                        "--domain-id", str(ros_domain)],
                       env=env, capture_output=True, text=True, timeout=1200, stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert (tmp_path / "out" / "tracking.png").is_file()
    logs = "".join(f.read_text(errors="replace") for f in (tmp_path / "out").rglob("*.log"))
    assert "is not part of the runtime" not in p.stderr + logs
