"""Analysis of bags: tidy tables, PNG figures and summary (sfc_bags.analyze), and the control KPIs
of the experiment layer (sfc_experiments.kpi) that `sfc analyze` prints beside them (no ROS needed)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap_ros2._dynamic import serialize_dynamic

from sfc_bags import msgdefs
from sfc_bags.analyze import analyze, table_name
from sfc_bags.reader import open_bag
from sfc_bags.repair import main as repair_main
from sfc_bags.writer import BagWriter
from sfc_cli.analyze import main as analyze_main  # sfc analyze: sfc_bags tables + sfc_cli KPIs
from sfc_experiments.kpi import bag_kpis, kpis_from_bag

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "bags" / "reference"
PREFIXES = (str(ROOT / "ros_ws" / "install"),)
PNG = b"\x89PNG\r\n\x1a\n"


def test_reference_is_small_and_complete():
    size = sum(f.stat().st_size for f in REFERENCE.iterdir())
    assert size < 1_000_000
    r = open_bag(REFERENCE)
    assert r.complete and r.message_count > 100
    for t in ("/clock", "/sfc/plant/outlet", "/sfc/setpoint", "/sfc/mpc/diagnostics",
              "/sfc/plant/feed", "/sfc/estimator/narx_state"):
        assert r.topics[t].count > 0, t


def test_analyze_reference_tables_figures_kpis(tmp_path, capsys):
    out = tmp_path / "an"
    assert analyze_main([str(REFERENCE), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    r = open_bag(REFERENCE)
    for topic, info in r.topics.items():
        df = pd.read_csv(out / "tables" / f"{table_name(topic)}.csv")
        assert len(df) == info.count, topic
        assert df["t_s"].min() >= 0 and df["t_s"].max() <= r.duration_ns / 1e9 + 1e-9
        assert f"{topic}" in printed
    outlet = pd.read_csv(out / "tables" / "sfc__plant__outlet.csv")
    assert {"t_s", "header_stamp", "step", "d10_m", "d50_m", "d90_m", "t_pm_k"} <= set(outlet.columns)
    assert (outlet["d10_m"] <= outlet["d50_m"]).all() and (outlet["d50_m"] <= outlet["d90_m"]).all()
    diag = pd.read_csv(out / "tables" / "sfc__mpc__diagnostics.csv")
    n_pred = int(diag["n_scenarios"].iloc[0] * diag["horizon"].iloc[0])
    assert f"predicted_d90_m_{n_pred - 1}" in diag.columns
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert figs == sorted(["outlet_d_quantiles.png", "temperatures_concentration.png", "flows.png",
                           "w_cryst.png", "mpc_solve_times.png",
                           "case_study.png"])   # sfc analyze: the experiment layer's case-study figure
    for f in (out / "figures").glob("*.png"):
        data = f.read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, f
    # KPIs recomputed here from the tables, independently of sfc_experiments.kpi: the answers before the
    # estimator's first valid state are the warm-up (the synthetic publisher's steps 0..3)
    lim = diag["d90_max_m"].max()
    narx = pd.read_csv(out / "tables" / "sfc__estimator__narx_state.csv")
    first_valid = int(narx.loc[narx["valid"].astype(bool), "step"].min())
    assert first_valid == 4
    diag = diag[diag["step"] >= first_valid]
    d90 = outlet.set_index("step").loc[diag["step"], "d90_m"].to_numpy()
    share = np.mean(d90 > lim)
    rel = np.mean(np.maximum(0, d90 - lim) / lim)
    assert f"share of steps violating d90:      {100 * share:.1f} %" in printed
    assert f"average relative d90 violation:    {100 * rel:.2f} %" in printed
    assert f"{diag['solve_time_s'].mean():.3f} / {diag['solve_time_s'].max():.3f} s" in printed
    assert f"{diag['stage_cost'].mean():.4g}" in printed
    assert f"control KPIs over {len(diag)} MPC steps after 4 warm-up steps" in printed
    assert f"failed solves / fallbacks:         {(~diag['success']).sum()} / {diag['fallback'].sum()}" in printed
    assert 0 <= share <= 1 and 0 <= rel
    assert (out / "summary.txt").read_text().strip() in printed
    assert "KPI" not in (out / "summary.txt").read_text()          # the bag summary has no KPIs
    assert json.loads((out / "kpis.json").read_text())["steps"] == len(diag)


def write_loop_bag(path, d90s, solve, cost, success, valid=None):
    """A bag of outlet + MPC diagnostics (+ NARX states with the given valid flags) per step."""
    types = ("sfc_interfaces/msg/OutletMeasurement", "sfc_interfaces/msg/MpcDiagnostics",
             "sfc_interfaces/msg/NarxState")
    enc = {t: serialize_dynamic(t, msgdefs.full_definition(t, PREFIXES))[t] for t in types}
    w = BagWriter(path, ament_prefixes=PREFIXES)
    w.add_topic("/sfc/plant/outlet", types[0])
    w.add_topic("/sfc/mpc/diagnostics", types[1])
    if valid is not None:
        w.add_topic("/sfc/estimator/narx_state", types[2])
    for k, (d, st, c, ok) in enumerate(zip(d90s, solve, cost, success)):
        hdr = {"stamp": {"sec": 50 * k, "nanosec": 0}, "frame_id": ""}
        t_ns = 10**9 * (k + 1)
        w.write("/sfc/plant/outlet", enc[types[0]](dict(
            header=hdr, step=k, t_pm_k=316.0, t_tm_k=316.0, c_pm_kgkg=0.18, d10_m=2e-4,
            d50_m=3e-4, d90_m=d, particle_count=10)), t_ns)
        if valid is not None:
            w.write("/sfc/estimator/narx_state", enc[types[2]](dict(
                header=hdr, step=k, lag=4, output_names=[], input_names=[], y_history=[],
                u_history=[], w_cryst=0.01, valid=valid[k],
                reason="" if valid[k] else "history not full")), t_ns + 500)
        w.write("/sfc/mpc/diagnostics", enc[types[1]](dict(
            header=hdr, step=k, model_kind="nn", success=ok, fallback=not ok,
            status="x", fallback_reason="" if ok else "solver failed", solve_time_s=st, iterations=5,
            cost=c * 20, stage_cost=c, n_scenarios=1, horizon=2, predicted_d90_m=[d, d],
            d90_max_m=600e-6, backoff_m=0.0, q_pm_m3s=1e-7, q_air_m3s=1e-7, q_tm_m3s=1e-5)), t_ns + 1000)
    w.close()
    return path


def test_kpis_on_a_bag_with_known_answers(tmp_path):
    bag = write_loop_bag(tmp_path / "known", d90s=[500e-6, 660e-6, 600e-6, 720e-6],
                         solve=[1.0, 2.0, 4.0, 1.0], cost=[-4.0, -5.0, -6.0, -1.0],
                         success=[True, True, True, False])
    summ, tabs, figs = analyze(bag, tmp_path / "out")
    k = bag_kpis(bag)
    assert k["steps"] == 4 and k["warmup_steps"] == 0 and k["warmup_source"] == "none"
    assert k["violation_share"] == pytest.approx(0.5)             # 660 and 720 um > 600 um
    assert k["avg_relative_violation"] == pytest.approx((0.1 + 0.2) / 4)
    assert k["avg_stage_cost"] == pytest.approx(-4.0)
    assert k["solve_time_mean_s"] == pytest.approx(2.0) and k["solve_time_max_s"] == 4.0
    assert k["failed_solves"] == 1 and k["fallbacks"] == 1
    assert len(tabs) == 2
    assert {p.name for p in figs} == {"outlet_d_quantiles.png", "temperatures_concentration.png",
                                      "mpc_solve_times.png"}
    rates = {name: rate for name, _t, _c, rate in summ.topics}
    assert rates["/sfc/plant/outlet"] == pytest.approx(3 / (3 + 1e-6), rel=1e-5)
    assert not hasattr(summ, "kpis")                              # sfc_bags computes no KPIs


def test_warmup_is_the_estimators_and_an_early_failed_solve_counts(tmp_path, capsys):
    """Steps 0..3: the estimator's history fills (not valid), the MPC answers with fallbacks. Step 4,
    the first answer to a valid state, is a failed solve with a fallback: a control step, counted
    (the old rule "warm-up = the steps before the first successful solve" dropped it). Step 7's
    state is not valid (a rejected measurement mid-run): its fallback counts too."""
    valid = [False] * 4 + [True] * 3 + [False] + [True] * 2
    success = [False] * 4 + [False, True, True, False, True, True]
    d90s = [500e-6] * 4 + [700e-6, 500e-6, 500e-6, 650e-6, 500e-6, 500e-6]
    solve = [9.0] * 4 + [3.0, 1.0, 1.0, 2.0, 1.0, 1.0]
    cost = [100.0] * 4 + [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0]
    bag = write_loop_bag(tmp_path / "early", d90s, solve, cost, success, valid)
    k = kpis_from_bag(str(bag), 600e-6)
    assert k["warmup_steps"] == 4 and k["warmup_source"] == "estimator" and k["steps"] == 6
    assert k["failed_solves"] == 2 and k["fallbacks"] == 2        # steps 4 and 7
    assert k["invalid_state_steps"] == 1                          # step 7
    assert k["violation_share"] == pytest.approx(2 / 6)           # 700 and 650 um
    assert k["avg_relative_violation"] == pytest.approx((100 / 600 + 50 / 600) / 6)
    assert k["avg_stage_cost"] == pytest.approx(-3.5)
    assert k["solve_time_mean_s"] == pytest.approx(9.0 / 6) and k["solve_time_max_s"] == 3.0
    assert json.loads((bag / "analysis" / "kpis.json").read_text())["failed_solves"] == 2
    assert analyze_main([str(bag), "--out", str(tmp_path / "an"), "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "control KPIs over 6 MPC steps after 4 warm-up steps" in printed
    assert "failed solves / fallbacks:         2 / 2" in printed
    assert "answers to a not valid state:      1 (counted)" in printed
    # no valid state at all: every answer is warm-up
    never = write_loop_bag(tmp_path / "never", d90s[:3], solve[:3], cost[:3], success[:3], [False] * 3)
    assert bag_kpis(never) == {"steps": 0, "warmup_steps": 3, "warmup_source": "estimator",
                               "d90_limit_m": 600e-6, "unauthenticated_input_steps": 0, "deadline_passed_steps": 0}
    assert analyze_main([str(never), "--out", str(tmp_path / "an2"), "--no-figures"]) == 0
    assert "the MPC never answered a valid NARX state (3 warm-up steps)" in capsys.readouterr().out


def test_bad_output_paths_give_one_line(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me")
    assert analyze_main([str(REFERENCE), "--out", str(a_file)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"sfc analyze: {a_file}: exists and is not a directory"
    assert analyze_main([str(REFERENCE), "--out", str(a_file / "sub")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(a_file) in err and "not a directory" in err
    assert a_file.read_text() == "keep me"
    # sfc repair BAG FILE, and an existing bag as the output: refused, nothing replaced
    assert repair_main([str(REFERENCE), str(a_file)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"sfc repair: {a_file}: exists and is not a directory"
    assert a_file.read_text() == "keep me"
    before = {p.name: p.stat().st_mtime_ns for p in REFERENCE.iterdir()}
    assert repair_main([str(tmp_path / "nope"), str(tmp_path / "out")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert repair_main([str(REFERENCE), str(REFERENCE)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(REFERENCE) in err and "exists and is not empty" in err
    assert {p.name: p.stat().st_mtime_ns for p in REFERENCE.iterdir()} == before
    assert repair_main([str(REFERENCE), str(tmp_path / "copy")]) == 0
    assert open_bag(tmp_path / "copy").message_count == open_bag(REFERENCE).message_count
