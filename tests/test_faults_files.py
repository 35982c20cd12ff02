"""Bad files, full and read-only file systems, existing and interrupted outputs: one line naming
the path and the problem, exit code 2, never a traceback, never a partial or replaced output.
The disks are real (a small tmpfs fills up, a read-only tmpfs refuses writes)."""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import ROOT
from support.fs import fill, tmpfs

from sfc_contract.outputs import OutputError, atomic_file, staged_directory
from sfc_ros.launcher import default_stop_signals

SFC = os.path.join(ROOT, "bin", "sfc")
REFERENCE = Path(ROOT) / "bags" / "reference"
SCHEDULE = ("time_s,q_pm_m3s,q_air_m3s,q_tm_m3s,w_cryst,c_in_kgkg,t_pm_in_k,t_tm_in_k\n"
            "0,3.3333e-7,3.3333e-7,1e-5,0.01,0.19,323.15,323.15\n")


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and "\n" not in err, err
    return err


def sfc(*args, timeout=300):
    p = subprocess.run([SFC, *map(str, args)], capture_output=True, text=True, timeout=timeout,
                       stdin=subprocess.DEVNULL)
    assert "Traceback" not in p.stderr + p.stdout, p.stderr[-3000:]
    return p


@pytest.fixture
def schedule(tmp_path):
    f = tmp_path / "in.csv"
    f.write_text(SCHEDULE)
    return f


# ------------------------------------------------------------------ YAML
@pytest.mark.parametrize("text,problem", [("[[[\n", "malformed YAML at line 2"),
                                          ("dt_s: 5.0\ndt_s: 10.0\n", "duplicate key 'dt_s'"),
                                          ("", "empty document"),
                                          ("# only a comment\n", "empty document")])
def test_simulate_params_bad_yaml_is_one_line(tmp_path, schedule, capsys, text, problem):
    from sfc_plant.sim.cli import main

    bad = tmp_path / "params.yaml"
    bad.write_text(text)
    out = tmp_path / "out.csv"
    assert main(["--inputs", str(schedule), "--output", str(out), "--params", str(bad)]) == 2
    err = one_line(capsys)
    assert str(bad) in err and problem in err, err
    assert not out.exists()


@pytest.mark.parametrize("text,problem", [("rosbag2_bagfile_information: {version: 9}\n"
                                           "rosbag2_bagfile_information: {version: 9}\n",
                                           "duplicate key"), ("", "empty document")])
def test_bag_metadata_duplicate_key_or_empty_is_refused(tmp_path, text, problem):
    import shutil

    from sfc_bags.reader import BagError, open_bag

    bag = tmp_path / "bag"
    shutil.copytree(REFERENCE, bag)
    (bag / "metadata.yaml").write_text(text)
    with pytest.raises(BagError, match=problem) as exc:
        open_bag(bag)
    assert "metadata.yaml" in str(exc.value)


# ------------------------------------------------------------------ existing outputs
def test_simulate_never_replaces_an_output_without_force(tmp_path, schedule, capsys):
    from sfc_plant.sim.cli import main

    out = tmp_path / "out.csv"
    out.write_text("precious\n")
    args = ["--inputs", str(schedule), "--output", str(out), "--duration", "100"]
    assert main(args) == 2
    err = one_line(capsys)
    assert str(out) in err and "exists" in err and "--force" in err
    assert out.read_text() == "precious\n"
    assert main(args + ["--force"]) == 0
    assert out.read_text().startswith("time_s,")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv", "out.csv"]   # no temp left


def test_generate_and_train_refuse_an_existing_output_before_working(tmp_path, capsys, monkeypatch):
    from sfc_training import datagen
    from sfc_training.cli import generate_main, train_main

    out = tmp_path / "d.npz"
    out.write_bytes(b"old")

    def no_generation(*_args, **_kwargs):
        raise AssertionError("generated before refusing the existing output")

    monkeypatch.setattr(datagen, "generate", no_generation)   # refused, not generated then refused
    assert generate_main(["--out", str(out), "--samples", "100000", "--no-progress"]) == 2
    err = one_line(capsys)
    assert str(out) in err and "exists" in err
    assert out.read_bytes() == b"old"
    model = tmp_path / "m.json"
    model.write_text("{}")
    assert train_main(["nn", "--data", str(tmp_path / "missing.npz"), "--out", str(model)]) == 2
    err = one_line(capsys)
    assert str(model) in err and "exists" in err
    assert model.read_text() == "{}"


def test_analyze_replaces_an_analysis_but_no_other_directory(tmp_path, capsys):
    from sfc_cli.analyze import main

    out = tmp_path / "an"
    assert main([str(REFERENCE), "--out", str(out), "--no-figures"]) == 0
    capsys.readouterr()
    assert main([str(REFERENCE), "--out", str(out), "--no-figures"]) == 0   # an earlier analysis
    capsys.readouterr()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert main([str(REFERENCE), "--out", str(mine), "--no-figures"]) == 2
    err = one_line(capsys)
    assert str(mine) in err and "not empty" in err and "--force" in err
    assert (mine / "notes.txt").read_text() == "keep"
    assert main([str(REFERENCE), "--out", str(mine), "--no-figures", "--force"]) == 0
    assert (mine / "summary.json").is_file() and not (mine / "notes.txt").exists()


# ------------------------------------------------------------------ interrupted


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_simulate_leaves_nothing_at_the_output(tmp_path, schedule, sig):
    out = tmp_path / "long.csv"
    # as a shell starts a foreground command: SIGINT / SIGTERM at their defaults, whatever this
    # process has (an ignored signal would stay ignored in the child)
    p = subprocess.Popen([SFC, "simulate", "--inputs", str(schedule), "--output", str(out),
                          "--duration", "5000000", "--no-progress"], stderr=subprocess.PIPE,
                         text=True, stdin=subprocess.DEVNULL, preexec_fn=default_stop_signals)
    try:
        end = time.monotonic() + 300                   # a budget against a hang, not a speed
        while not any(f.name.startswith(".long.csv") for f in tmp_path.iterdir()):
            assert time.monotonic() < end and p.poll() is None, p.stderr.read()
            time.sleep(0.05)
        time.sleep(1.0)                                # writing rows now
        p.send_signal(sig)
        _out, err = p.communicate(timeout=120)
    finally:                                           # never leave a 5e6 s simulation running
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    assert sorted(f.name for f in tmp_path.iterdir()) == ["in.csv"]


# ------------------------------------------------------------------ full and read-only disks
def test_simulate_on_a_full_disk(tmp_path, schedule, capsys):
    from sfc_plant.sim.cli import main

    with tmpfs(tmp_path / "small", size="64k") as small:
        out = Path(small) / "out.csv"
        assert main(["--inputs", str(schedule), "--output", str(out), "--duration", "200000",
                     "--no-progress"]) == 2
        err = one_line(capsys)
        assert str(out) in err and "No space left on device" in err, err
        assert os.listdir(small) == []                 # no partial output, no temporary file


def test_analyze_and_repair_on_full_and_read_only_disks(tmp_path, capsys):
    from sfc_bags.repair import main as repair_main
    from sfc_cli.analyze import main as analyze_main

    with tmpfs(tmp_path / "small", size="64k") as small, \
            tmpfs(tmp_path / "ro", size="64k", read_only=True) as ro:
        fill(small, leave_bytes=20_000)
        left = set(os.listdir(small))
        for cmd, args in (("analyze", [str(REFERENCE), "--out"]), ("repair", [str(REFERENCE)])):
            run = analyze_main if cmd == "analyze" else repair_main
            for where, problem in ((small, "No space left on device"),
                                   (ro, "not writable")):
                out = Path(where) / f"{cmd}_out"
                assert run(args + [str(out)]) == 2, (cmd, where)
                err = one_line(capsys)
                assert str(out) in err and problem in err, (cmd, err)
                assert not out.exists()
        assert set(os.listdir(small)) == left           # the staging directories are gone


def test_run_into_a_read_only_directory_is_refused_before_any_node(tmp_path):
    with tmpfs(tmp_path / "ro", size="64k", read_only=True) as ro:
        p = sfc("run", "--steps", "2", "--out", f"{ro}/bag", "--quiet")
        assert p.returncode == 2, p.stdout + p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and f"{ro}/bag" in lines[0] and "not writable" in lines[0], lines
        # no node ran: every error after the graph started names its logs, and nothing was printed
        assert "logs in" not in lines[0] and p.stdout == "", (lines, p.stdout)


# ------------------------------------------------------------------ the helpers themselves
def test_atomic_file_and_staged_directory(tmp_path):
    target = tmp_path / "f.txt"
    with atomic_file(target) as tmp:
        tmp.write_text("one")
        assert not target.exists()
    assert target.read_text() == "one"
    with pytest.raises(OutputError, match="exists"):
        with atomic_file(target) as tmp:
            pass
    with pytest.raises(KeyboardInterrupt):
        with atomic_file(target, force=True) as tmp:
            tmp.write_text("two")
            raise KeyboardInterrupt
    assert target.read_text() == "one" and sorted(os.listdir(tmp_path)) == ["f.txt"]
    with atomic_file(target, force=True) as tmp:       # a file appearing meanwhile: force only
        tmp.write_text("three")
    assert target.read_text() == "three"
    with pytest.raises(OutputError, match="not a regular file"):
        with atomic_file("/dev/null", force=True):
            pass
    d = tmp_path / "d"
    with staged_directory(d) as tmp:
        (tmp / "x").write_text("x")
    assert (d / "x").is_file()
    with pytest.raises(OutputError, match="not empty"):
        with staged_directory(d):
            pass
    with pytest.raises(RuntimeError):
        with staged_directory(d, force=True) as tmp:
            raise RuntimeError("boom")
    assert sorted(os.listdir(d)) == ["x"] and sorted(os.listdir(tmp_path)) == ["d", "f.txt"]


def test_no_yaml_reader_outside_the_strict_one():
    """Every YAML file the project reads goes through sfc_contract.yamlio (no yaml.safe_load /
    yaml.load in the packages)."""
    import re

    offenders = []
    for pkg in ("sfc_contract", "sfc_ros", "sfc_plant", "sfc_estimator", "sfc_mpc_node",
                "sfc_training", "sfc_bags", "sfc_bringup", "sfc_testing", "sfc_foxglove", "sfc_cli"):
        for path in (Path(ROOT) / pkg).rglob("*.py"):
            text = path.read_text(encoding="utf-8")
            for m in re.finditer(r"yaml\.(safe_load|load|full_load|unsafe_load)\(", text):
                if path.name != "yamlio.py":
                    offenders.append(f"{path.relative_to(ROOT)}: {m.group(0)}")
    assert not offenders, offenders


@pytest.mark.parametrize("text,problem", [("[[[\n", "malformed YAML"),
                                          ("sfc_estimator:\n  ros__parameters:\n    lag: 4\n"
                                           "    lag: 5\n", "duplicate key 'lag'"),
                                          ("", "empty document")])
def test_node_parameter_file_read_strictly(tmp_path, ros_domain, text, problem):
    """A node's --params-file is read strictly before rcl reads it (rcl itself takes the last of
    two keys and an empty file): one line naming the file, exit 2."""
    from sfc_ros.launcher import command, ros_env

    f = tmp_path / "estimator.yaml"
    f.write_text(text)
    p = subprocess.run(command("sfc_estimator", "estimator_node", params_files=[str(f)]),
                       env=ros_env(ros_domain), capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("sfc_estimator: ")]
    assert len(lines) == 1 and str(f) in lines[0] and problem in lines[0], p.stderr


@pytest.mark.ros
def test_run_onto_a_full_disk_ends_with_the_recorders_line(tmp_path):
    """sfc run whose bag fills a small tmpfs: the recorder stops with one line, sfc run reports
    it and exits 2 (no KPIs from a bag that stopped), nothing hangs, no traceback."""
    from sfc_ros.launcher import allocate_domain, release_domain

    domain = allocate_domain()
    try:
        with tmpfs(tmp_path / "small", size="400k") as small:
            p = sfc("run", "--steps", "150", "--out", f"{small}/bag", "--quiet",
                    "--domain-id", domain, timeout=600)
            assert p.returncode == 2, p.stdout[-2000:] + p.stderr[-2000:]
            lines = [ln for ln in p.stderr.splitlines() if ln.startswith("sfc run: ")]
            assert len(lines) == 1 and "recorder" in lines[0], p.stderr
            assert f"{small}/bag" in lines[0] and "No space left on device" in lines[0], lines[0]
            from sfc_bags.reader import open_bag
            assert open_bag(f"{small}/bag").message_count > 0       # readable, what it had
    finally:
        release_domain(domain)
