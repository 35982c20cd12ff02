"""A bag says how its run ended, and its metadata.yaml is checked against the MCAP (issue 27, item 4).

* a bag directory without metadata.yaml, or one whose counts differ from the MCAP's, is read
  from the MCAP with a warning naming the file (``BagReader.warnings``; ``sfc analyze`` prints it);
* the experiment API writes how the run ended into its bag (``custom_data.sfc_run_end``:
  completed / stopped / interrupted, the detail, the verdict); ``sfc analyze`` prints it and
  refuses the control KPIs of a run that did not complete unless ``--allow-cut``.
"""
from __future__ import annotations

import os
import shutil
import subprocess

import pytest
import yaml

from sfc_bags.reader import open_bag
from sfc_bags.runend import record_run_end

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SFC = os.path.join(ROOT, "bin", "sfc")
EXAMPLE = os.path.join(ROOT, "bags", "examples", "case_study_1_cqr")


@pytest.fixture
def bag(tmp_path):
    dst = tmp_path / "bag"
    shutil.copytree(EXAMPLE, dst, ignore=shutil.ignore_patterns("analysis"))
    return dst


def _edit_metadata(bag, edit):
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    edit(doc["rosbag2_bagfile_information"])
    meta.write_text(yaml.safe_dump(doc, sort_keys=False))


def test_the_shipped_example_reads_without_a_warning(bag):
    assert open_bag(bag).warnings == []


def test_a_bag_without_metadata_is_read_from_the_mcap_with_a_warning(bag):
    (bag / "metadata.yaml").unlink()
    reader = open_bag(bag)
    assert reader.message_count > 0
    assert len(reader.warnings) == 1 and "metadata.yaml: missing" in reader.warnings[0], reader.warnings


def test_a_message_count_the_mcap_does_not_hold_is_named(bag):
    _edit_metadata(bag, lambda info: info.update(message_count=999999))
    reader = open_bag(bag)
    assert any("message_count 999999" in w and f"holds {reader.message_count}" in w for w in reader.warnings), \
        reader.warnings


def test_a_topic_count_the_mcap_does_not_hold_is_named(bag):
    def edit(info):
        info["topics_with_message_count"][0]["message_count"] += 7
    _edit_metadata(bag, edit)
    assert any("has message_count" in w for w in open_bag(bag).warnings)


def test_sfc_analyze_prints_the_warning(bag, tmp_path):
    (bag / "metadata.yaml").unlink()
    p = subprocess.run([SFC, "analyze", str(bag), "--out", str(tmp_path / "a"), "--no-figures"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "warning" in p.stderr and "metadata.yaml: missing" in p.stderr


def test_record_run_end_round_trip(bag):
    assert open_bag(bag).run_end == {}
    assert record_run_end(bag, "stopped", "estimator exited with -9", "none: the run did not complete")
    assert open_bag(bag).run_end == {"end": "stopped", "detail": "estimator exited with -9",
                                     "verdict": "none: the run did not complete", "restarts": []}
    assert open_bag(bag).warnings == []              # the counts are untouched
    assert record_run_end(bag, "completed", "63 steps", "accepted", restarts=["mpc died (...) 1", "mpc died 2"])
    assert open_bag(bag).run_end["restarts"] == ["mpc died (...) 1", "mpc died 2"]
    with pytest.raises(ValueError):
        record_run_end(bag, "exploded")
    assert not record_run_end(bag.parent / "no_bag", "completed")


def test_sfc_analyze_refuses_the_kpis_of_a_cut_run_unless_asked(bag, tmp_path):
    record_run_end(bag, "stopped", "estimator exited with -9 at 40.1 s wall")
    p = subprocess.run([SFC, "analyze", str(bag), "--out", str(tmp_path / "a"), "--no-figures"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "run: stopped - estimator exited with -9 at 40.1 s wall" in p.stdout
    assert "control KPIs: none" in p.stdout and "--allow-cut" in p.stdout
    assert not (tmp_path / "a" / "kpis.json").exists()
    p = subprocess.run([SFC, "analyze", str(bag), "--out", str(tmp_path / "b"), "--no-figures", "--allow-cut"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "control KPIs of a run stopped before its end (--allow-cut)" in p.stdout
    assert (tmp_path / "b" / "kpis.json").exists()


def test_sfc_analyze_of_a_completed_run_says_so(bag, tmp_path):
    record_run_end(bag, "completed", "154 plant steps in 40.0 s wall", "accepted")
    p = subprocess.run([SFC, "analyze", str(bag), "--out", str(tmp_path / "a"), "--no-figures"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and "run: completed" in p.stdout and "verdict of the run: accepted" in p.stdout
    assert (tmp_path / "a" / "kpis.json").exists()


@pytest.mark.parametrize("raised, end", [(RuntimeError("estimator exited with -9"), "stopped"),
                                         (KeyboardInterrupt(), "interrupted")])
def test_the_experiment_api_writes_how_a_cut_run_ended(tmp_path, monkeypatch, raised, end):
    """The API's own path: the nodes' part raises once the bag exists (a node died, Ctrl-C)."""
    from sfc_experiments import api
    from sfc_experiments.request import RunRequest

    out = tmp_path / "bag"

    def nodes(request, scenario, out_, log_dir):
        shutil.copytree(EXAMPLE, out_, ignore=shutil.ignore_patterns("analysis"))
        raise raised

    monkeypatch.setattr(api, "_run_graph_nodes", nodes)
    request = RunRequest(model="nn", out=str(out))
    with pytest.raises(type(raised)):
        api._run_graph(request, api.scenario_of(request))
    got = open_bag(out).run_end
    assert got["end"] == end and got["verdict"].startswith("none"), got
    if end == "stopped":
        assert got["detail"] == "estimator exited with -9"
