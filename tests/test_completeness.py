"""sfc_experiments.completeness on real MCAP bags: which steps are missing, the lines sfc run prints, the
KPI marks of --allow-incomplete; and sfc run's exit code 3 on a bag that lost messages (the
recorder stopped longer than the DDS lease), slow."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import ROOT

from sfc_bags.writer import BagWriter

pytestmark = pytest.mark.ros
SFC = os.path.join(ROOT, "bin", "sfc")
PREFIXES = (str(Path(ROOT) / "ros_ws" / "install"),)


def write_run(path, n: int, drop=(), held=(), diagnostics: bool = False) -> None:
    """A bag of an n-step lockstep run: outlet and NARX state 0..n, setpoints and applied setpoints
    0..n-1, and per step two foreign setpoints (a manual one, one faking source mpc with other
    flows); ``drop`` = (topic, step) pairs left out (for /sfc/setpoint: the controller's);
    ``diagnostics``: also the MPC's diagnostics 0..n-1."""
    from rclpy.serialization import serialize_message

    from sfc_interfaces.msg import FlowSetpoint, MpcDiagnostics, NarxState, OutletMeasurement

    w = BagWriter(path, ament_prefixes=PREFIXES)
    types = {"/sfc/plant/outlet": OutletMeasurement, "/sfc/estimator/narx_state": NarxState,
             "/sfc/setpoint": FlowSetpoint, "/sfc/plant/applied_setpoint": FlowSetpoint}
    if diagnostics:
        types["/sfc/mpc/diagnostics"] = MpcDiagnostics
    for topic, cls in types.items():
        w.add_topic(topic, f"sfc_interfaces/msg/{cls.__name__}")
    t = 1_000_000_000
    for k in range(n + 1):
        msgs = [("/sfc/plant/outlet", OutletMeasurement(step=k)),
                ("/sfc/estimator/narx_state", NarxState(step=k))]
        if k < n:
            mine = dict(q_pm_m3s=3e-7 + k * 1e-10, q_air_m3s=3e-7, q_tm_m3s=1e-5)
            msgs += [("/sfc/setpoint", FlowSetpoint(step=k, source="manual")),
                     ("/sfc/setpoint", FlowSetpoint(step=k, source="mpc", q_tm_m3s=1.5e-5)),
                     ("/sfc/setpoint", FlowSetpoint(step=k, source="mpc", **mine)),
                     ("/sfc/plant/applied_setpoint",
                      FlowSetpoint(step=k, source="mpc", held=k in held, **mine))]
            if diagnostics:
                msgs.append(("/sfc/mpc/diagnostics", MpcDiagnostics(step=k)))
        for topic, msg in msgs:
            ours = topic == "/sfc/setpoint" and msg.source == "mpc" and msg.q_tm_m3s == 1e-5
            if (ours and k in held) or ((topic, k) in drop and (topic != "/sfc/setpoint" or ours)):
                continue
            t += 1000
            w.write(topic, serialize_message(msg), t)
    w.close()


def test_complete_bag(tmp_path, ros_available):
    from sfc_experiments.completeness import check_bag

    write_run(tmp_path / "b", 12, held=(5, 6))    # two misses: no controller answer to record
    c = check_bag(tmp_path / "b", 12)
    assert c.complete and c.lines() == [] and c.table_lines() == []
    assert c.expected == {"outlet": 13, "narx_state": 13, "setpoint": 10, "applied_setpoint": 12}
    kpis = c.mark({"complete": True, "steps": 8})
    assert kpis["complete"] is True and kpis["missing"] == {}


def test_missing_steps_by_kind(tmp_path, ros_available):
    from sfc_experiments.completeness import check_bag

    drop = {("/sfc/plant/outlet", k) for k in range(3, 13)} | {("/sfc/setpoint", 4),
                                                              ("/sfc/plant/applied_setpoint", 11)}
    write_run(tmp_path / "b", 12, drop=drop)
    c = check_bag(tmp_path / "b", 12)
    assert not c.complete
    assert c.missing_counts() == {"outlet": 10, "setpoint": 1, "applied_setpoint": 1}
    lines = c.lines()
    assert len(lines) == 3
    assert "outlet (/sfc/plant/outlet): 10 of 13 steps missing, first 3, 4, 5, 6, 7, 8, 9, 10, ..." \
        in lines[0]
    assert "setpoint (/sfc/setpoint): 1 of 12 steps missing, first 4" in lines[1]  # fakes ignored
    kpis = c.mark({"complete": True})
    assert kpis["complete"] is False and kpis["missing"]["outlet"] == 10
    assert kpis["first_missing"]["applied_setpoint"] == [11]
    assert "missing steps: outlet 10, setpoint 1, applied_setpoint 1" in c.table_lines()[0]


def _recorder_pid(out: Path, timeout: float = 120.0) -> int:
    """The pid of the recorder that `sfc run --out OUT` started (its command line names OUT)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if any(b"recorder_node" in c for c in cmd) and any(str(out).encode() in c for c in cmd):
                return int(pid)
        time.sleep(0.1)
    raise AssertionError("the recorder of the run never started")


@pytest.mark.slow
@pytest.mark.parametrize("allow", [False, True], ids=["exit3", "allow_incomplete"])
def test_sfc_run_refuses_a_bag_that_lost_messages(tmp_path, ros_domain, allow):
    """The recorder stopped for 25 s (longer than the DDS lease: the plant's writers drop it and
    what they publish meanwhile never reaches it): exit 3 with one line per kind, or with
    --allow-incomplete the KPIs marked incomplete."""
    out = tmp_path / "run"
    args = [SFC, "run", "--steps", "400", "--domain-id", str(ros_domain), "--out", str(out),
            "--json", "--quiet", "--allow-holds"] + (["--allow-incomplete"] if allow else [])
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         stdin=subprocess.DEVNULL)
    pid = _recorder_pid(out)
    end = time.monotonic() + 180
    while not (out / "metadata.yaml").exists() or "outlet" not in (out / "metadata.yaml").read_text():
        assert time.monotonic() < end and p.poll() is None
        time.sleep(0.1)
    time.sleep(2.0)
    os.kill(pid, signal.SIGSTOP)
    time.sleep(25.0)
    os.kill(pid, signal.SIGCONT)
    stdout, stderr = p.communicate(timeout=900)
    assert "Traceback" not in stderr, stderr[-3000:]
    if not allow:
        assert p.returncode == 3, stdout[-2000:] + stderr[-3000:]
        lines = [ln for ln in stderr.splitlines() if "steps missing" in ln]
        assert any("outlet (/sfc/plant/outlet)" in ln for ln in lines), stderr
        assert "is incomplete: no KPIs" in stderr
    else:
        assert p.returncode == 0, stdout[-2000:] + stderr[-3000:]
        kpis = json.loads(stdout[: stdout.rindex("}") + 1])
        assert kpis["complete"] is False and kpis["missing"].get("outlet", 0) > 0, kpis
