"""The paper's open- vs closed-loop experiment in the experiment layer: the `tracking` scenario, the
d50 tracking errors and the figures from tables, `sfc run --open-loop`'s node parameters, and
`sfc sweep --compare-open-loop` through the ROS graph (a short run: the figures; slow: the
closed loop tracks d50 better than the open loop under the disturbance)."""
from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import ROOT

from sfc_contract import topics
from sfc_contract.config import check_mapping
from sfc_contract.paths import bringup_file
from sfc_contract.scenario import load_scenario
from sfc_contract.window import W_CRYST_WINDOW
from sfc_mpc_node.mpc import MpcConfig
from sfc_mpc_node.open_loop_config import OpenLoopNodeConfig

SFC = os.path.join(ROOT, "bin", "sfc")
PNG = b"\x89PNG\r\n\x1a\n"


def test_tracking_scenario_is_the_papers_third_experiment():
    s = load_scenario("tracking")
    assert (s.warmup_steps, s.control_steps, s.seed) == (4, 80, 1)
    assert s.initial_flows == {"q_pm_m3s": pytest.approx(3.3333333333333335e-07),
                               "q_air_m3s": pytest.approx(3.3333333333333335e-07), "q_tm_m3s": 1e-05}
    ws = [s.w_cryst] + [c.w_cryst for c in s.w_cryst_schedule]
    assert ws == [0.002, 0.004, 0.001, 0.003]
    assert [c.after_control_steps for c in s.w_cryst_schedule] == [20, 40, 60]
    assert all(W_CRYST_WINDOW[0] <= w <= 0.005 for w in ws) and len(set(ws)) == len(ws)
    mpc = s.mpc_parameters()
    assert mpc["objective"] == "tracking" and mpc["d50_target_m"] == 5e-4
    assert check_mapping(MpcConfig, mpc) == []
    cfg = MpcConfig(**mpc)
    assert cfg.r_mtm < MpcConfig().r_mtm                        # moves the flows can afford
    # sfc run --open-loop: the open-loop node plans over the scenario's control steps; the plant waits
    from sfc_contract.graph import closed_loop_graph

    spec = closed_loop_graph(s, "nn", output_dir="/nonexistent/bag", open_loop=True)
    assert spec.roles == ("recorder", "estimator", "open_loop", "plant")
    ol = dict(spec.node("open_loop").parameters)
    assert ol["plan_steps"] == 80 and ol["model_kind"] == "nn" and ol["objective"] == "tracking"
    node_keys = {k: v for k, v in ol.items() if k in OpenLoopNodeConfig.__dataclass_fields__}
    assert check_mapping(OpenLoopNodeConfig, node_keys) == []
    assert check_mapping(MpcConfig, {k: v for k, v in ol.items() if k in MpcConfig.__dataclass_fields__}) == []
    closed = closed_loop_graph(s, "nn", output_dir="/nonexistent/bag").node("mpc").parameters
    # the same experiment; the MPC alone waits for the readers of its outputs (sfc_ros.readiness)
    waits = {"startup_min_setpoint_subscribers", "startup_min_diagnostics_subscribers"}
    assert {k: v for k, v in closed.items() if k not in waits} == {k: v for k, v in ol.items() if k != "plan_steps"}
    assert {k: closed[k] for k in waits} == {"startup_min_setpoint_subscribers": 2,
                                             "startup_min_diagnostics_subscribers": 1}
    assert spec.node("plant").parameters["lockstep_timeout_s"] >= 180.0
    assert spec.node("plant").parameters["authority_controller"] == "sfc_open_loop"


def _tables(d50_um, valid_from=4, target=500e-6, n_scen=1, horizon=3, json_pred=False):
    """Synthetic topic tables of a run: outlets 0..n-1, MPC answers to every step, NARX valid from
    ``valid_from``."""
    n = len(d50_um)
    steps = np.arange(n)
    outlet = pd.DataFrame({"step": steps, "header_stamp": 50.0 * steps, "d50_m": np.asarray(d50_um) * 1e-6,
                           "d90_m": (np.asarray(d50_um) + 90.0) * 1e-6})
    narx = pd.DataFrame({"step": steps, "header_stamp": 50.0 * steps, "valid": steps >= valid_from,
                         "w_cryst": 0.002})
    diag = {"step": steps, "header_stamp": 50.0 * steps, "n_scenarios": n_scen, "horizon": horizon,
            "d90_max_m": 6e-4, "fallback": steps < valid_from, "success": steps >= valid_from,
            "solve_time_s": 0.01, "stage_cost": 0.0, "model_kind": "cqr" if n_scen > 1 else "nn",
            "status": "Solve_Succeeded"}
    diag = pd.DataFrame(diag)
    # scenario b of the answer to step k predicts 500 um + 10 um (b - middle) + 0.1 um k, row-major
    hs = [max(horizon - k % 2, 1) for k in steps] if json_pred else [horizon] * n   # json: lengths differ

    def pred(k):
        return [5e-4 + 1e-5 * (b - n_scen // 2) + 1e-7 * k for b in range(n_scen) for _ in range(hs[k])]

    if json_pred:
        diag["predicted_d90_m"] = [json.dumps(pred(k)) for k in steps]
        diag["horizon"] = hs
    else:
        for i in range(n_scen * horizon):
            diag[f"predicted_d90_m_{i}"] = [pred(k)[i] for k in steps]
    flows = pd.DataFrame({"step": steps, "header_stamp": 50.0 * steps, "q_pm_m3s": 3.3e-7, "q_air_m3s": 3.3e-7,
                          "q_tm_m3s": 1e-5})
    feed = pd.DataFrame({"header_stamp": [0.0, 300.0], "w_cryst": [0.002, 0.004]})
    return {topics.OUTLET: outlet, topics.NARX_STATE: narx, topics.MPC_DIAGNOSTICS: diag,
            topics.APPLIED_SETPOINT: flows, topics.FEED: feed}


def test_tracking_errors_count_the_control_steps_after_the_warm_up():
    from sfc_experiments.tracking import tracking_errors

    d50 = [100.0] * 4 + [510.0, 490.0, 530.0, 470.0, 500.0]     # the warm-up (4 steps) far off: not counted
    e = tracking_errors(_tables(d50), 500e-6)
    assert e["steps"] == 5 and e["warmup_steps"] == 4
    assert e["d50_rmse_um"] == pytest.approx(np.sqrt((100 + 100 + 900 + 900 + 0) / 5))
    assert e["d50_mean_abs_um"] == pytest.approx(16.0)
    with pytest.raises(RuntimeError, match="no "):
        tracking_errors({topics.OUTLET: _tables(d50)[topics.OUTLET]}, 500e-6)


@pytest.mark.parametrize("json_pred", [False, True], ids=["expanded", "json"])
def test_first_step_band_of_the_diagnostics(json_pred):
    """Expanded columns (equal lengths) and JSON text (the open loop's shrinking horizon) alike."""
    from sfc_experiments.figures import first_step_band, predicted_d90

    tabs = _tables([500.0] * 6, n_scen=3, horizon=4, json_pred=json_pred)
    diag = tabs[topics.MPC_DIAGNOSTICS]
    rows = predicted_d90(diag)
    assert [r.shape[0] for r in rows] == [3] * 6
    lo, mid, hi = first_step_band(diag)
    k = np.arange(6)
    assert np.allclose(lo, 4.9e-4 + 1e-7 * k) and np.allclose(mid, 5e-4 + 1e-7 * k)
    assert np.allclose(hi, 5.1e-4 + 1e-7 * k)


def test_figures_from_tables_are_pngs(tmp_path):
    from sfc_experiments.figures import case_study_figure
    from sfc_experiments.tracking import comparison_figure, tracking_errors

    tabs = _tables([400.0, 420.0, 450.0, 480.0, 505.0, 495.0, 510.0, 490.0], n_scen=3)
    p = case_study_figure(tabs, tmp_path / "figures" / "case_study.png")
    assert p.read_bytes().startswith(PNG) and p.stat().st_size > 5000
    assert case_study_figure({topics.OUTLET: tabs[topics.OUTLET]}, tmp_path / "none.png") is None
    e = tracking_errors(tabs, 500e-6)
    q = comparison_figure({"open_loop": (tabs, e), "closed_loop": (tabs, e)}, 500e-6, tmp_path / "tracking.png")
    assert q.read_bytes().startswith(PNG) and q.stat().st_size > 5000


def tracking_scenario(directory, steps, schedule, name="tracking_short") -> str:
    """The tracking scenario with another length and w_cryst schedule [(after, w), ...]."""
    doc = yaml.safe_load(bringup_file("scenarios", "tracking.yaml").read_text())
    doc.update(name=name, control_steps=int(steps),
               w_cryst_schedule=[{"after_control_steps": a, "w_cryst": w} for a, w in schedule])
    path = os.path.join(str(directory), f"{name}.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump(doc, fh, sort_keys=False)
    load_scenario(path)
    return path


def compare(tmp_path, domain, scenario, seed=1, timeout=900):
    out = tmp_path / "cmp"
    proc = subprocess.run([SFC, "sweep", "--scenario", scenario, "--compare-open-loop", "--models", "nn",
                           "--seeds", str(seed), "--domain-id", str(domain), "--out-dir", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((out / "tracking.json").read_text())
    return out, {r["controller"]: r for r in result["runs"]}, proc.stdout


@pytest.mark.ros
@pytest.mark.slow       # 32 s (make demo runs it); the open-loop node and the tracking KPIs have default tests
def test_compare_open_loop_writes_the_errors_and_the_figures(tmp_path, ros_domain):
    scenario = tracking_scenario(tmp_path, 8, [(4, 0.004)])
    out, runs, stdout = compare(tmp_path, ros_domain, scenario)
    assert set(runs) == {"open_loop", "closed_loop"}
    for label, r in runs.items():
        assert r["seed"] == 1 and r["steps"] == 8 and r["warmup_steps"] == 4 and r["fallbacks"] == 0, r
        assert r["applied_mpc_share"] == 1.0, r           # the plant applied the (signed) controller's flows
        assert np.isfinite(r["d50_rmse_um"]) and r["d50_rmse_um"] >= r["d50_mean_abs_um"] > 0
        fig = out / label / "analysis" / "figures" / "case_study.png"
        assert fig.read_bytes().startswith(PNG) and fig.stat().st_size > 5000, fig
    png = out / "tracking.png"
    assert png.read_bytes().startswith(PNG) and png.stat().st_size > 10000
    assert "d50 RMSE" in (out / "tracking.txt").read_text() and "figure:" in stdout
    # the open loop's diagnostics: one planning solve, then the plan
    from sfc_bags.analyze import load_tables

    diag = load_tables(out / "open_loop", only=[topics.MPC_DIAGNOSTICS])[topics.MPC_DIAGNOSTICS]
    counted = diag[diag["step"] >= 4]
    assert counted["status"].iloc[0].startswith("Solve") and counted["solve_time_s"].iloc[0] > 0
    assert (counted["status"].iloc[1:] == "open_loop").all() and (counted["solve_time_s"].iloc[1:] == 0).all()
    assert list(counted["horizon"]) == list(range(8, 0, -1))
    # sfc analyze draws the case-study figure of a bag too
    proc = subprocess.run([SFC, "analyze", str(out / "closed_loop"), "--out", str(tmp_path / "an")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "an" / "figures" / "case_study.png").read_bytes().startswith(PNG)


@pytest.mark.slow
@pytest.mark.ros
def test_closed_loop_tracks_d50_clearly_better_than_the_open_loop_under_the_disturbance(tmp_path, ros_domain):
    """The issue's requirement, on a shortened schedule (48 control steps, w_cryst 0.002 -> 0.004
    after 16 -> 0.001 after 32; seed 1): the closed loop's d50 tracking error is below the open
    loop's, both as RMSE and as mean absolute error."""
    scenario = tracking_scenario(tmp_path, 48, [(16, 0.004), (32, 0.001)])
    _out, runs, _ = compare(tmp_path, ros_domain, scenario)
    o, c = runs["open_loop"], runs["closed_loop"]
    assert o["steps"] == c["steps"] == 48 and o["fallbacks"] == c["fallbacks"] == 0
    assert o["applied_mpc_share"] == c["applied_mpc_share"] == 1.0
    assert c["d50_rmse_um"] < o["d50_rmse_um"], (c, o)
    assert c["d50_mean_abs_um"] < o["d50_mean_abs_um"], (c, o)
