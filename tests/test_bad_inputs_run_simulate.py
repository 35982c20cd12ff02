"""Bad input to `sfc run` and `sfc simulate` found before any work starts (issue 18): one line naming
the problem and where, exit 2, no traceback, no node started (these used to end with exit 1, a wait
of 120 s, or a simulation without end)."""
from __future__ import annotations

import os
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SFC = os.path.join(ROOT, "bin", "sfc")


def sfc(*args, timeout=120):
    p = subprocess.run([SFC, *args], capture_output=True, text=True, timeout=timeout)
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    return p


def one_line(p) -> str:
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    return lines[0]


@pytest.fixture
def random_bytes(tmp_path):
    path = tmp_path / "noise.bin"
    path.write_bytes(bytes(range(256)) * 40 + os.urandom(2000))
    return str(path)


def test_run_model_path_missing_is_exit_2_naming_the_file(tmp_path):
    missing = str(tmp_path / "none.json")
    p = sfc("run", "--model", "nn", "--model-path", missing, "--out", str(tmp_path / "bag"), "--steps", "2")
    assert p.returncode == 2 and missing in one_line(p) and "not found" in one_line(p)
    assert not os.path.exists(tmp_path / "bag.logs")          # nothing started


def test_run_model_path_of_random_bytes_is_exit_2_naming_the_file(tmp_path, random_bytes):
    p = sfc("run", "--model", "nn", "--model-path", random_bytes, "--out", str(tmp_path / "bag"), "--steps", "2")
    assert p.returncode == 2 and random_bytes in one_line(p), p.stderr


def test_run_out_an_existing_regular_file_is_exit_2(tmp_path):
    out = tmp_path / "a_file"
    out.write_text("not a bag\n")
    p = sfc("run", "--model", "nn", "--out", str(out), "--steps", "2")
    assert p.returncode == 2 and str(out) in one_line(p) and "exists" in one_line(p)
    assert out.read_text() == "not a bag\n"


def test_run_domain_id_999_is_exit_2(tmp_path):
    p = sfc("run", "--model", "nn", "--domain-id", "999", "--out", str(tmp_path / "bag"), "--steps", "2")
    assert p.returncode == 2 and "--domain-id" in one_line(p) and "999" in one_line(p) and "0 .. 232" in one_line(p)


def test_simulate_schedule_with_time_1e300_is_exit_2_naming_the_line(tmp_path):
    csv = tmp_path / "inputs.csv"
    csv.write_text("time_s,q_pm_m3s,q_air_m3s,q_tm_m3s,w_cryst,c_in_kgkg,t_pm_in_k,t_tm_in_k\n"
                   "0,3.3e-7,3.3e-7,1e-5,0.01,0.2,323.15,323.15\n"
                   "1e300,3.3e-7,3.3e-7,1e-5,0.01,0.2,323.15,323.15\n")
    p = sfc("simulate", "--inputs", str(csv), "--output", str(tmp_path / "out.csv"))
    line = one_line(p)
    assert p.returncode == 2 and f"{csv}:3" in line and "1e300" in line, p.stderr
    assert not os.path.exists(tmp_path / "out.csv")


def test_simulate_schedule_of_random_bytes_is_exit_2_naming_the_file(tmp_path, random_bytes):
    p = sfc("simulate", "--inputs", random_bytes, "--output", str(tmp_path / "out.csv"))
    assert p.returncode == 2 and random_bytes in one_line(p), p.stderr
