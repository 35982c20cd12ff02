"""Where the applied flows came from (sfc_experiments.kpi, from /sfc/plant/applied_setpoint): the shares of
MPC / fallback / held / other over the control steps, Table 2's rows, the summary line, and `sfc run`
warning and exiting 3 on holds (unless --allow-holds) or another source."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT

from sfc_experiments.kpi import applied_kpis, control_kpis, format_table2, summary_lines
from sfc_experiments.verdict import judge


def applied_warnings(kpis, allow_holds=False):
    """The verdict's rejecting items of these KPIs (sfc_experiments.verdict.judge)."""
    return [text for _, text in judge(kpis, allow_holds=allow_holds).reasons]


def tables(sources, held, warmup=2):
    """Topic tables of a run of len(sources) steps whose first ``warmup`` states are not valid."""
    n = len(sources)
    steps = np.arange(n)
    diag = pd.DataFrame({"step": steps, "d90_max_m": 6e-4, "solve_time_s": 0.05, "stage_cost": -40.0,
                         "success": True, "fallback": [s == "fallback" for s in sources]})
    narx = pd.DataFrame({"step": steps, "valid": steps >= warmup})
    outlet = pd.DataFrame({"step": steps, "d90_m": 5e-4})
    applied = pd.DataFrame({"step": steps, "source": sources, "held": held})
    return {"/sfc/mpc/diagnostics": diag, "/sfc/estimator/narx_state": narx, "/sfc/plant/outlet": outlet,
            "/sfc/plant/applied_setpoint": applied}


def test_shares_over_the_control_steps_counts_over_the_run():
    sources = ["fallback", "fallback", "mpc", "mpc", "fallback", "mpc", "manual", "mpc"]
    held = [False, False, False, False, False, True, False, False]
    k = control_kpis(tables(sources, held))
    assert k["applied_steps"] == 6                     # steps 2..7 (the warm-up: steps 0, 1)
    assert k["applied_mpc_share"] == pytest.approx(3 / 6) and k["applied_fallback_share"] == pytest.approx(1 / 6)
    assert k["applied_hold_share"] == pytest.approx(1 / 6) and k["applied_other_share"] == pytest.approx(1 / 6)
    assert k["applied_hold_steps"] == 1 and k["applied_other_steps"] == 1 and k["applied_held_known"]
    warnings = applied_warnings(k)
    assert len(warnings) == 2 and "neither from the MPC nor from its fallback" in warnings[0]
    assert "held the previous setpoint" in warnings[1] and "--allow-holds" in warnings[1]
    assert applied_warnings(k, allow_holds=True) == warnings[:1]     # another source is never accepted
    table = format_table2({"cqr": k})
    assert "applied from controller           50.0 %" in table and "applied held" in table
    line = [ln for ln in summary_lines(k) if "applied flows" in ln][0]
    assert "50.0 / 16.7 / 16.7 / 16.7 % of 6 control steps" in line


def test_the_controllers_run_has_no_warning_and_old_bags_have_no_held_flag():
    k = control_kpis(tables(["fallback", "fallback", "mpc", "mpc", "fallback"], [False] * 5))
    assert k["applied_mpc_share"] == pytest.approx(2 / 3) and applied_warnings(k) == []
    old = tables(["mpc"] * 4, [False] * 4)
    old["/sfc/plant/applied_setpoint"] = old["/sfc/plant/applied_setpoint"].drop(columns="held")
    k = control_kpis(old)
    assert not k["applied_held_known"] and k["applied_mpc_share"] == 1.0
    assert "no held flag in this bag" in [ln for ln in summary_lines(k) if "applied" in ln][0]
    assert applied_kpis(None, 0) == {} and applied_warnings({}) == []
    # a repeated step counts once (its last publication)
    t = tables(["mpc"] * 4, [False] * 4)
    t["/sfc/plant/applied_setpoint"] = pd.concat([t["/sfc/plant/applied_setpoint"], pd.DataFrame(
        {"step": [3], "source": ["manual"], "held": [False]})])
    assert control_kpis(t)["applied_other_steps"] == 1


@pytest.mark.slow
def test_sfc_run_exits_3_on_held_steps_unless_allowed(tmp_path, ros_domain):
    """A lockstep timeout shorter than the MPC's answers (1 ms; Ipopt, which never solves that fast):
    the control steps are holds; sfc run says so and exits 3, with --allow-holds 0 (the bag is
    incomplete by design: --allow-incomplete)."""
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "sfc_cli") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    base = [sys.executable, "-m", "sfc_cli", "run", "--model", "nn", "--steps", "6", "--lockstep-timeout", "0.001",
            "--mpc-solver", "ipopt",
            "--allow-incomplete", "--quiet", "--domain-id", str(ros_domain)]
    p = subprocess.run(base + ["--out", str(tmp_path / "strict")], env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 3, p.stdout + p.stderr
    assert "sfc run: WARNING:" in p.stderr and "held the previous setpoint" in p.stderr
    assert "applied held" in p.stdout
    p = subprocess.run(base + ["--out", str(tmp_path / "relaxed"), "--allow-holds"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "WARNING" not in p.stderr
