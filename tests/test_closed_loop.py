"""End to end: plant, estimator, MPC and recorder as separate processes in closed loop (sfc run),
the recorded bag analysed; the controller's setpoints stay in the operating window."""
from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest
from conftest import ROOT
from support.nodes import scenario_file

from sfc_contract.window import FLOW_WINDOW_M3S as WINDOW

SFC = os.path.join(ROOT, "bin", "sfc")


def run_loop(tmp_path, model, steps, switch, domain, seed=3):
    """`sfc run` of case study 1 shortened to ``steps`` control steps, w_cryst stepping after
    ``switch`` of them; the bag and the KPIs."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    out = tmp_path / f"run_{model}_{seed}"
    proc = subprocess.run([SFC, "run", "--model", model, "--steps", str(steps),
                           "--scenario", scenario_file(tmp_path, switch),
                           "--seed", str(seed), "--domain-id", str(domain), "--out", str(out), "--json", "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout[: proc.stdout.rindex("}") + 1]
    return out, json.loads(text)


def setpoints(bag):
    from sfc_bags.reader import open_bag

    reader = open_bag(bag)
    rows = []
    for _raw, msg in reader.decoded(["/sfc/setpoint"]):
        rows.append((msg.step, msg.q_pm_m3s, msg.q_air_m3s, msg.q_tm_m3s, msg.source))
    return rows


@pytest.mark.parametrize("model", ["cqr"])
def test_closed_loop_case_study_runs_through_ros_topics(tmp_path, ros_domain, model):
    steps, switch = 14, 5
    bag, kpis = run_loop(tmp_path, model, steps, switch, ros_domain)
    assert kpis["complete"] is True
    assert kpis["steps"] == steps, kpis
    assert kpis["warmup_steps"] == 4
    assert kpis["fallbacks"] == 0 and kpis["failed_solves"] == 0, kpis
    assert np.isfinite(kpis["avg_stage_cost"]) and kpis["avg_stage_cost"] < 0
    assert np.isfinite(kpis["solve_time_max_s"]) and kpis["solve_time_max_s"] > 0
    rows = setpoints(bag)
    assert [r[0] for r in rows] == list(range(len(rows))), "one setpoint per step, in order"
    from sfc_bags.reader import open_bag  # the bag is in sim time: each outlet at its sample time

    reader = open_bag(bag)
    assert reader.run_end["end"] == "completed" and reader.run_end["verdict"] == "accepted", reader.run_end
    assert reader.warnings == []
    for raw, m in reader.decoded(["/sfc/plant/outlet"]):
        assert raw.log_time_ns == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, (m.step, raw.log_time_ns)
    assert len(rows) >= steps
    for step, q_pm, q_air, q_tm, source in rows:
        for name, value in zip(WINDOW, (q_pm, q_air, q_tm)):
            lo, hi = WINDOW[name]
            assert lo - 1e-15 <= value <= hi + 1e-15, f"step {step}: {name}={value} outside the window"
        assert source in ("mpc", "fallback")
    assert {r[4] for r in rows[4:]} == {"mpc"}
    for fig in ("outlet_d_quantiles.png", "flows.png", "mpc_solve_times.png"):
        assert os.path.getsize(os.path.join(bag, "analysis", "figures", fig)) > 1000


@pytest.mark.slow
def test_closed_loop_is_deterministic_for_a_seed(tmp_path, ros_domain):
    bag_a, _ = run_loop(tmp_path / "a", "bll", 10, 3, ros_domain, seed=5)
    bag_b, _ = run_loop(tmp_path / "b", "bll", 10, 3, ros_domain, seed=5)
    assert setpoints(bag_a) == setpoints(bag_b)
