"""`sfc new-controller NAME [--dir D] [--build]`: a controller package of your own, from the example.

Writes ``D/NAME``, a ROS 2 ament_python package that is a copy of the example PID
(sfc_pid_controller) under your name: the package, its module and executable ``NAME``, its node
``NAME``, its class, its test. Edit ``compute`` in ``D/NAME/NAME/NAME.py``; build it with colcon in
``D`` (``--build`` does it now), source ``D/install/setup.bash`` and run it in the MPC's place:
``sfc run --controller NAME/NAME`` (docs/controllers.md). The package is written outside the sfc
checkout: your controller lives in your repository, sfc is what it is installed against.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from sfc_contract import paths

#: the example's files (relative to its package directory) the new package is made of
TEMPLATE_FILES = ("package.xml", "setup.py", "setup.cfg", "resource/sfc_pid_controller",
                  "sfc_pid_controller/__init__.py", "sfc_pid_controller/pid_controller.py", "test/test_pid.py")
EXAMPLE = "sfc_pid_controller"
NAME_RE = re.compile(r"^[a-z][a-z0-9_]{1,62}$")


def camel(name: str) -> str:
    return "".join(part.capitalize() for part in name.split("_") if part)


def renames(name: str) -> dict:
    """The example's names -> the new package's (longest first: one pass, so NAME may contain them)."""
    return {"sfc_pid_controller": name, "pid_controller": name, "PidController": camel(name),
            "PidConfig": camel(name) + "Config", "sfc_pid": name, 'kind = "pid"': f'kind = "{name}"',
            "--controller pid": f"--controller {name}/{name}", "test_pid": f"test_{name}"}


def rename(text: str, table: dict) -> str:
    pattern = re.compile("|".join(re.escape(k) for k in sorted(table, key=len, reverse=True)))
    return pattern.sub(lambda m: table[m.group(0)], text)


def check_name(name: str) -> str:
    """'' when NAME can be a new controller package, else why not."""
    if not NAME_RE.match(name):
        return (f"{name!r}: a ROS 2 package name: lower-case letters, digits and underscores, starting with a "
                "letter, 2 to 63 characters")
    if name in paths.SOURCE_DIRS or name.startswith("sfc_"):
        return f"{name!r}: the sfc_ names are the project's own; choose another"
    return ""


def write_package(name: str, directory: str) -> Path:
    """Write the package ``directory/name`` (ValueError naming the problem)."""
    problem = check_name(name)
    if problem:
        raise ValueError(problem)
    target = Path(directory).resolve() / name
    root = paths.source_root()
    if root is not None and (target == root or root in target.parents):
        raise ValueError(f"--dir {directory}: inside the sfc checkout {root}; a controller package lives in your "
                         "own repository (e.g. --dir ~/my_controllers)")
    if target.exists():
        raise ValueError(f"{target}: exists; choose another NAME or --dir")
    source = paths.share_dir(EXAMPLE)
    table = renames(name)
    for rel in TEMPLATE_FILES:
        if not (source / rel).is_file():
            raise ValueError(f"the example package {source} lacks {rel} (an incomplete install)")
    for rel in TEMPLATE_FILES:
        out = target / rename(rel, table)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(rename((source / rel).read_text(), table))
    return target


def build(directory: Path, name: str) -> int:
    """colcon build of the new package in ``directory`` (its build/, install/, log/ there)."""
    colcon = shutil.which("colcon") or os.path.join(os.environ.get("SFC_VENV", ""), "bin", "colcon")
    cmd = [colcon, "--log-level", "error", "build", "--symlink-install", "--base-paths", name,
           "--event-handlers", "console_direct-", "console_cohesion-"]
    print("  $ " + " ".join(cmd[:1] + cmd[3:7]), flush=True)
    return subprocess.run(cmd, cwd=str(directory)).returncode


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="sfc new-controller", description=__doc__.splitlines()[0])
    parser.add_argument("name", metavar="NAME", help="the package's name (also its module, executable and node)")
    parser.add_argument("--dir", default=".", help="where the package directory goes (default: here)")
    parser.add_argument("--build", action="store_true", help="also build it with colcon in --dir")
    args = parser.parse_args(argv)
    try:
        target = write_package(args.name, args.dir)
    except (ValueError, FileNotFoundError) as exc:
        print(f"sfc new-controller: {exc}", file=sys.stderr)
        return 2
    ws = target.parent
    n = args.name
    print(f"created {target}: a controller package, a copy of the example PID ({EXAMPLE})")
    print(f"  edit   {target / n / (n + '.py')}   (compute(state) -> flows; docs/controllers.md)")
    print(f"  build  cd {ws} && colcon build --symlink-install --base-paths {n}")
    print(f"  use    source {ws / 'install' / 'setup.bash'} && sfc run --controller {n}/{n}")
    print(f"  test   pytest {target / 'test'}   (and topic-level tests with the sfc_graph fixture)")
    if args.build:
        rc = build(ws, n)
        if rc != 0:
            print(f"sfc new-controller: colcon build failed (exit {rc}); see {ws / 'log'}", file=sys.stderr)
            return 1
        print(f"built: {ws / 'install'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
