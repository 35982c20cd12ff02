"""The committed real closed-loop run (case study 1, CQR) reads and analyses: 150 MPC steps after
the 4 warm-up samples, the w_cryst step in the feed, every setpoint inside the operating window, and
other tools (rosbags) read it too.

Made with older models: `sfc run --model cqr --seed 1` at commit a19c2f5 (2026-12-14), with the CQR
artifact and the plant of then, before the slug-length fix and the retrained models (41113b0);
rewritten in sim time at fd6ed8d (bags/examples/case_study_1_cqr/README.md). So its KPIs (7/150
steps violating) are that run's, not today's Table 2 (14/150 for CQR): the figures pinned below
describe this bag, not the shipped models."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sfc_bags.analyze import analyze
from sfc_contract.units import M3S_PER_ML_MIN as ML_MIN
from sfc_experiments.kpi import bag_kpis

EXAMPLE = Path(__file__).resolve().parents[1] / "bags" / "examples" / "case_study_1_cqr"


def test_example_run_analyses_to_the_case_study(tmp_path):
    summary, tables, figures = analyze(EXAMPLE, out_dir=tmp_path)
    assert summary.complete
    k = bag_kpis(EXAMPLE)
    assert k["steps"] == 150 and k["warmup_steps"] == 4 and k["warmup_source"] == "estimator"
    assert k["fallbacks"] == 0 and k["failed_solves"] == 0
    assert 0 <= k["violation_share"] < 0.2          # CQR keeps d90 mostly inside its limit
    assert k["solve_time_max_s"] < 5.0
    feed = pd.read_csv(tmp_path / "tables" / "sfc__plant__feed.csv")
    outlet = pd.read_csv(tmp_path / "tables" / "sfc__plant__outlet.csv")
    t_switch = outlet.loc[outlet["step"] == 4 + 35, "header_stamp"].iloc[0]
    assert set(feed.loc[feed["header_stamp"] < t_switch, "w_cryst"]) == {0.01}
    assert set(feed.loc[feed["header_stamp"] >= t_switch, "w_cryst"]) == {0.001}
    sp = pd.read_csv(tmp_path / "tables" / "sfc__setpoint.csv")
    assert (sp["source"].iloc[4:] == "mpc").all()
    for col, (lo, hi) in {"q_pm_m3s": (10, 50), "q_air_m3s": (10, 50), "q_tm_m3s": (50, 1000)}.items():
        assert np.all(sp[col] >= lo * ML_MIN - 1e-15) and np.all(sp[col] <= hi * ML_MIN + 1e-15)
    assert len(figures) == 5


def test_example_run_says_what_made_it():
    """The bag's metadata and its README name the command, the commit and the older model."""
    from sfc_bags.reader import open_bag

    custom = open_bag(EXAMPLE).metadata["custom_data"]
    assert "sfc run --model cqr --seed 1" in custom["sfc_made_with_command"]
    assert "a19c2f5" in custom["sfc_made_with_command"]
    assert "a19c2f5" in custom["sfc_made_with_model"] and "0d66548d" in custom["sfc_made_with_model"]
    readme = (EXAMPLE / "README.md").read_text(encoding="utf-8")
    assert all(w in readme for w in ("a19c2f5", "0d66548d", "7 of 150", "not** what today's"))


def test_example_run_kpis_are_the_bags_own_figures():
    """The KPIs of the committed run (made with the older models, see the module docstring), as
    computed before the KPIs moved to sfc_experiments.kpi (the old rule and the estimator's valid
    flag agree on this run: steps 0..3 not valid, no failed solve)."""
    k = bag_kpis(EXAMPLE)
    assert (k["steps"], k["warmup_steps"], k["failed_solves"], k["fallbacks"]) == (150, 4, 0, 0)
    assert k["violation_share"] == pytest.approx(7 / 150, rel=1e-12)
    assert k["avg_relative_violation"] == pytest.approx(0.002500844742381114, rel=1e-12)
    assert k["avg_stage_cost"] == pytest.approx(-39.4641734284577, rel=1e-12)
    assert k["solve_time_mean_s"] == pytest.approx(0.029020248360008435, rel=1e-12)
    assert k["solve_time_max_s"] == pytest.approx(0.050749221999922156, rel=1e-12)


def test_example_run_reads_with_rosbags():
    from rosbags.highlevel import AnyReader

    with AnyReader([EXAMPLE]) as reader:
        conns = [c for c in reader.connections if c.topic == "/sfc/plant/outlet"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]
    assert len(msgs) == 154
    assert [m.step for m in msgs] == list(range(154))
    assert all(m.d10_m <= m.d50_m <= m.d90_m for m in msgs)
