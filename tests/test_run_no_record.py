"""`sfc run --no-record` (with and without --live): the closed loop runs to its last step, no bag
is written, no KPIs are asked of a bag that does not exist, exit code 0."""
from __future__ import annotations

import os
import re
import subprocess

from conftest import ROOT

SFC = os.path.join(ROOT, "bin", "sfc")
STEPS = 3          # control steps; case study 1 adds its 4 warm-up samples: steps 0..6


def _run(tmp_path, domain, *extra):
    out = tmp_path / "run"
    proc = subprocess.run([SFC, "run", "--model", "cqr", "--steps", str(STEPS), "--no-record",
                           "--domain-id", str(domain), "--out", str(out), "--quiet", *extra],
                          capture_output=True, text=True, timeout=600)
    return out, proc


def _plant_reached_the_end(logs) -> bool:
    text = (logs / "plant.log").read_text()
    return re.search(rf"max_steps={4 + STEPS - 1} reached .*misses 0", text) is not None


def test_no_record_runs_the_loop_and_writes_no_bag(tmp_path, ros_domain):
    """An existing --out is no reason to stop without a bag (nothing is written there; with a bag
    it is: 'exists: choose another --out')."""
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "keep.txt").write_text("mine")
    out, proc = _run(tmp_path, ros_domain)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"], "--no-record wrote into --out"
    logs = tmp_path / "run.logs"
    assert _plant_reached_the_end(logs), (logs / "plant.log").read_text()[-2000:]
    for text in (f"steps 0..{4 + STEPS - 1}", "no bag (--no-record)", str(logs)):
        assert text in proc.stdout, proc.stdout
    assert "does not exist" not in proc.stderr, proc.stderr


def test_no_record_live_serves_the_bridge_and_exits_0(tmp_path, ros_domain):
    out, proc = _run(tmp_path, ros_domain, "--live", "--live-port", "0")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert re.search(r"live view: .* ws://127\.0\.0\.1:\d+ ", proc.stdout), proc.stdout
    assert not out.exists()
    logs = tmp_path / "run.logs"
    assert _plant_reached_the_end(logs)
    # the plant waited for the bridge's outlet subscription: the bridge served the plant's topics
    bridge = (logs / "bridge.log").read_text()
    assert "bridging /sfc/plant/outlet" in bridge, bridge[-2000:]

