"""Setup timings: the no-op re-run of scripts/setup.sh (and, on request, a fresh setup).

`setup_noop_s` is what a developer pays on every `make test`. A fresh setup downloads ~6 GB and is
measured only with SFC_BENCH_FRESH_SETUP=1: a fresh `git clone` of this checkout into a temporary
folder, set up from nothing (pip's download cache, if any, is reused as on any machine).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time

from sfc_cli.main import ROOT


def _timed(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def run(quick: bool = False) -> list[tuple[str, float, str]]:
    env = dict(os.environ)
    env.pop("SFC_FORCE", None)
    setup = os.path.join(ROOT, "scripts", "setup.sh")
    rows = [("setup_noop_s", _timed(["bash", setup], env), "s")]
    if os.environ.get("SFC_BENCH_FRESH_SETUP") == "1":
        tmp = tempfile.mkdtemp(prefix="sfc-fresh-clone-")
        try:
            clone = os.path.join(tmp, "sfc")
            subprocess.run(["git", "clone", "-q", ROOT, clone], check=True)
            env_fresh = {k: v for k, v in env.items() if not k.startswith(("SFC_", "AMENT_", "COLCON_"))}
            fresh_s = _timed(["bash", os.path.join(clone, "scripts", "setup.sh")], env_fresh)
            rows.append(("setup_fresh_clone_s", fresh_s, "s"))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return rows
