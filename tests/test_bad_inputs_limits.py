"""`sfc run` refuses what would later kill a node or never end (issue 27, item 1): a wall-time
budget that is no positive number, a run longer than it can hold, a live view port or address
that cannot be listened on. One line naming the option, exit 2, no traceback, nothing created."""
from __future__ import annotations

import math
import os
import socket
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SFC = os.path.join(ROOT, "bin", "sfc")


def refused(tmp_path, *args) -> str:
    out = tmp_path / "bag"
    p = subprocess.run([SFC, "run", "--model", "nn", "--out", str(out), *args], capture_output=True, text=True,
                       timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, (p.returncode, p.stderr[-3000:])
    assert not any(tmp_path.glob("bag*")), list(tmp_path.iterdir())
    return lines[0]


@pytest.mark.parametrize("value", ["nan", "-1", "0", "inf"])
def test_timeout_not_a_positive_number(tmp_path, value):
    assert "--timeout" in refused(tmp_path, "--steps", "2", "--timeout", value)


def test_steps_beyond_what_a_run_holds_names_the_estimate(tmp_path):
    line = refused(tmp_path, "--steps", "2000000000")
    assert "--steps" in line and "MB" in line and "at most 1,000,000" in line, line


def test_scenario_control_steps_beyond_what_a_run_holds(tmp_path):
    scen = tmp_path / "long.yaml"
    scen.write_text("name: long\ncontrol_steps: 1000000000000\n")
    assert "control_steps" in refused(tmp_path, "--scenario", str(scen))


@pytest.mark.parametrize("args, said", [
    (["--live-port", "70000"], "--live-port"),
    (["--live-port", "-1"], "--live-port"),
    (["--live-address", "999.1.1.1"], "--live-address 999.1.1.1: not an IP address"),
])
def test_live_port_and_address_are_parsed(tmp_path, args, said):
    assert said in refused(tmp_path, "--steps", "2", "--live", *args)


def test_a_busy_live_port_is_refused(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        line = refused(tmp_path, "--steps", "2", "--live", "--live-port", str(port))
    assert f"--live-port {port}" in line and "cannot be listened on" in line, line


def test_check_limits_on_a_request():
    """The same checks through the experiment API (a script's RunRequest, not the CLI)."""
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.api import MAX_RUN_STEPS, check_limits
    from sfc_experiments.errors import ConfigError
    from sfc_experiments.request import RunRequest

    scenario = load_scenario("case_study_1")
    check_limits(RunRequest(model="nn", runner="inprocess"), scenario)
    with pytest.raises(ConfigError, match="--timeout"):
        check_limits(RunRequest(model="nn", timeout_s=math.nan, runner="inprocess"), scenario)
    long = scenario.with_overrides(control_steps=MAX_RUN_STEPS + 1)
    with pytest.raises(ConfigError, match="at most"):
        check_limits(RunRequest(model="nn", runner="inprocess"), long)


# ------------------------------------------------------------------------------ every command's options
def sfc_refused(tmp_path, *args, timeout=120) -> str:
    """``sfc ARGS`` exits 2 with one line and no traceback, within ``timeout``; that line."""
    p = subprocess.run([SFC, *args], capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, (args, p.returncode, p.stderr[-3000:])
    return lines[0]


def test_a_misspelt_option_names_the_nearest(tmp_path):
    line = sfc_refused(tmp_path, "run", "--stpes", "3")
    assert line.startswith("sfc run: unrecognized arguments: --stpes (did you mean '--steps'?)"), line


def test_a_misspelt_command_names_the_nearest(tmp_path):
    assert "did you mean 'sweep'" in sfc_refused(tmp_path, "swep")


@pytest.mark.parametrize("args, said", [
    (["run", "--domain-id", "500"], "--domain-id"),
    (["sweep", "--domain-id", "500"], "--domain-id"),
    (["replay", "some_bag", "--rate", "nan"], "--rate"),
    (["replay", "some_bag", "--rate", "-2"], "--rate"),
    (["generate", "--out", "d.npz", "--samples", "1000000000000000"], "--samples"),
    (["generate", "--out", "d.npz", "--burn-in", "-50"], "--burn-in"),
    (["operator", "mode", "manual", "--key", "k", "--timeout", "nan"], "--timeout"),
    (["operator", "mode", "manual", "--key", "k", "--timeout", "-5"], "--timeout"),
])
def test_numbers_out_of_range_are_refused_while_parsing(tmp_path, args, said):
    assert said in sfc_refused(tmp_path, *args, timeout=60)
    assert not [p for p in tmp_path.iterdir()], list(tmp_path.iterdir())     # nothing created


def test_sweep_out_dir_that_is_a_file(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x\n")
    assert "--out-dir" in sfc_refused(tmp_path, "sweep", "--models", "nn", "--steps", "2", "--out-dir", str(f))
    assert f.read_text() == "x\n"


def test_sweep_over_an_existing_bag_is_refused_before_any_run(tmp_path):
    out = tmp_path / "sweep"
    (out / "bll").mkdir(parents=True)
    (out / "bll" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    line = sfc_refused(tmp_path, "sweep", "--models", "nn", "bll", "--steps", "2", "--out-dir", str(out))
    assert "bll" in line and "exists" in line, line
    assert sorted(p.name for p in out.iterdir()) == ["bll"]          # the NN run did not start
