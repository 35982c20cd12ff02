"""The experiment API's one verdict (sfc_experiments.verdict), its exit codes (sfc_experiments.exits,
README's table), the KPIs it reads (passed deadlines, solver fallbacks), the request's checks
(ConfigError), the MPC deadline and solver the graph gets, and sfc sweep marking every run its
verdict rejects -- a held step and a forced controller loss -- in its table and its exit code."""
from __future__ import annotations

import json
import os
import re
import subprocess

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT

from sfc_experiments import ConfigError, Exit, RunRequest, check_request, judge, run_experiment, scenario_of
from sfc_experiments.exits import MEANING, table_markdown, worst
from sfc_experiments.kpi import control_kpis, format_table2

SFC = os.path.join(ROOT, "bin", "sfc")


def tables(n=6, fallback_reason=None, solver_used=None):
    """Topic tables of an n-step run, every state valid, every step applied from the MPC."""
    steps = np.arange(n)
    diag = {"step": steps, "d90_max_m": 6e-4, "solve_time_s": 0.05, "stage_cost": -40.0, "success": True,
            "fallback": [bool(r) for r in (fallback_reason or [""] * n)],
            "fallback_reason": fallback_reason or [""] * n}
    if solver_used is not None:
        diag["solver_used"] = solver_used
    return {"/sfc/mpc/diagnostics": pd.DataFrame(diag),
            "/sfc/estimator/narx_state": pd.DataFrame({"step": steps, "valid": True}),
            "/sfc/plant/outlet": pd.DataFrame({"step": steps, "d90_m": 5e-4}),
            "/sfc/plant/applied_setpoint": pd.DataFrame({"step": steps, "source": "mpc", "held": False})}


class FakeCheck:
    def __init__(self, complete):
        self.complete = complete

    def lines(self):
        return [] if self.complete else ["bag: outlet (/sfc/plant/outlet): 1 of 7 steps missing, first 3"]


class FakeAlarms:
    def __init__(self, n):
        self.n = n

    def lines(self):
        return [f"authority ALARM from sfc_plant: command authority: {self.n} ERROR report(s)"] if self.n else []


# ------------------------------------------------------------------------------ the verdict
def test_a_clean_run_is_accepted_with_exit_0():
    v = judge(control_kpis(tables()), FakeCheck(True), FakeAlarms(0))
    assert v.accepted and v.exit_code == Exit.OK and v.label() == "accepted" and v.reasons == ()


def test_each_item_rejects_with_its_code_and_the_most_serious_decides():
    held = control_kpis(tables())
    held.update(applied_hold_steps=2, applied_hold_share=2 / 6)
    v = judge(held)
    assert not v.accepted and v.exit_code == Exit.REJECTED and "2 step(s) held the previous setpoint" in v.reason
    assert judge(held, allow_holds=True).accepted
    assert judge(dict(held, applied_other_steps=1, applied_other_share=1 / 6), allow_holds=True).exit_code == 3
    assert judge(None, FakeCheck(False)).exit_code == Exit.REJECTED
    assert judge(None, FakeCheck(False), allow_incomplete=True).accepted
    assert judge(held, FakeCheck(False), FakeAlarms(1)).exit_code == Exit.ALARM          # alarm over the rest
    lost = judge(held, FakeCheck(False), FakeAlarms(1), controller_lost="plant: controller 'sfc_mpc_node' lost")
    assert lost.exit_code == Exit.CONTROLLER_LOST and lost.reason.startswith("controller lost (plant: ")
    assert [c for c, _ in lost.reasons] == [Exit.CONTROLLER_LOST, Exit.ALARM, Exit.REJECTED, Exit.REJECTED]
    assert judge({"unauthenticated_input_steps": 1}).exit_code == Exit.REJECTED
    d = lost.to_dict()
    assert d["accepted"] is False and d["exit_code"] == 5 and len(d["reasons"]) == 4


def test_fallbacks_are_counted_not_rejected_and_a_passed_deadline_rejects():
    reasons = ["", "solver failed: Maximum_Iterations_Exceeded", "", "", "", ""]
    k = control_kpis(tables(fallback_reason=reasons))
    assert k["fallbacks"] == 1 and k["deadline_passed_steps"] == 0
    v = judge(k)
    assert v.accepted and v.fallbacks == 1
    reasons[3] = "deadline exceeded: 6.120 s > 5.000 s"
    k = control_kpis(tables(fallback_reason=reasons))
    assert k["deadline_passed_steps"] == 1 and k["fallbacks"] == 2
    reasons[4] = "solver failed: Maximum_WallTime_Exceeded"                  # Ipopt's max_wall_time = deadline_s
    assert control_kpis(tables(fallback_reason=reasons))["deadline_passed_steps"] == 2
    v = judge(k)
    assert v.exit_code == Exit.REJECTED and "passed the scenario's deadline_s" in v.reason


def test_solver_fallbacks_count_ipopt_answers_when_sqp_was_asked_for_and_old_bags_have_none():
    used = ["sqp", "ipopt", "sqp", "ipopt", "ipopt", "sqp"]
    k = control_kpis(tables(solver_used=used), requested_solver="sqp")
    assert k["solver_fallbacks"] == 3 and k["solver_used"] == {"ipopt": 3, "sqp": 3}
    assert control_kpis(tables(solver_used=["ipopt"] * 6), requested_solver="ipopt")["solver_fallbacks"] == 0
    assert "solver_fallbacks" not in control_kpis(tables(solver_used=used))           # requested unknown
    old = control_kpis(tables(), requested_solver="sqp")                               # no solver_used field
    assert "solver_fallbacks" not in old and "solver_used" not in old
    unfilled = control_kpis(tables(solver_used=[""] * 6), requested_solver="sqp")       # a writer that leaves it ''
    assert "solver_fallbacks" not in unfilled and "solver_used" not in unfilled
    assert judge(k).accepted and judge(k).solver_fallbacks == 3
    assert "solver fallbacks" in format_table2({"nn": k}) and "solver fallbacks" not in format_table2({"nn": old})


def test_table2_marks_every_rejected_run():
    ok, held = control_kpis(tables()), dict(control_kpis(tables()), applied_hold_steps=6, applied_hold_share=1.0)
    table = format_table2({"nn": held, "cqr": ok, "bll": {}},
                          {"nn": judge(held), "cqr": judge(ok), "bll": judge(controller_lost="plant: lost")})
    verdict_row = [ln for ln in table.splitlines() if ln.startswith("verdict")][0]
    assert verdict_row.split()[1:] == ["REJECTED", "-", "accepted", "-", "REJECTED", "-"]
    assert "NN: rejected: 6 step(s) held the previous setpoint" in table
    assert "BLL: rejected: controller lost (plant: lost)" in table and "CQR: rejected" not in table


# ------------------------------------------------------------------------------ exit codes
def test_exit_codes_are_one_table_and_readme_shows_it():
    assert [int(c) for c in MEANING] == [0, 1, 2, 3, 4, 5, 130] and set(MEANING) == set(Exit)
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as fh:
        readme = fh.read()
    assert table_markdown() in readme, "README's exit-code table differs from sfc_experiments.exits"
    with open(os.path.join(ROOT, "docs", "faults.md"), encoding="utf-8") as fh:
        assert table_markdown() in fh.read(), "docs/faults.md's exit-code table differs from sfc_experiments.exits"
    assert worst([0, 3, 5, 4]) == Exit.CONTROLLER_LOST and worst([0, 3, 4]) == Exit.ALARM
    assert worst([0, 0]) == Exit.OK and worst([]) == Exit.OK and worst([0, 1]) == Exit.FAILED


def test_the_controller_lost_code_has_one_home():
    """sfc run's 5 is the exit table's; the plant's 4 is sfc_plant.lockstep's only."""
    out = subprocess.run(["git", "grep", "-n", "-E", r"EXIT_CONTROLLER_LOST\s*=[^=]", "--", "*.py"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    assert [ln.split(":")[0] for ln in out.splitlines()] == ["sfc_plant/sfc_plant/lockstep.py"], out


# ------------------------------------------------------------------------------ the request
def test_the_graph_gets_no_deadline_unless_the_scenario_sets_one_and_the_requested_solver(tmp_path):
    from sfc_contract.graph import NO_DEADLINE_S
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.api import graph_spec, requested_solver

    request = RunRequest(model="nn")
    spec = graph_spec(request, scenario_of(request), str(tmp_path / "bag"))
    assert NO_DEADLINE_S == 0.0 and spec.node("mpc").parameters["deadline_s"] == 0.0
    assert "solver" not in spec.node("mpc").parameters
    from sfc_experiments.inprocess import file_parameters
    from sfc_mpc_node.mpc import MpcConfig

    in_file = file_parameters("sfc_mpc_node", spec.node("mpc").params_file).get("solver", MpcConfig().solver)
    assert requested_solver(spec) == in_file
    set_one = load_scenario("case_study_1")
    set_one = set_one.with_overrides(mpc=dict(set_one.mpc, deadline_s=2.5))
    request = RunRequest(scenario=set_one, model="nn", mpc_solver="ipopt")
    spec = graph_spec(request, scenario_of(request), str(tmp_path / "bag"))
    assert spec.node("mpc").parameters["deadline_s"] == 2.5 and spec.node("mpc").parameters["solver"] == "ipopt"
    assert requested_solver(spec) == "ipopt"
    # the in-process runner builds the same configuration
    from sfc_experiments.inprocess import loop_config

    cfg = loop_config(scenario_of(request), "nn")
    assert cfg.mpc.deadline_s == 2.5 and cfg.mpc.solver == "ipopt"
    assert loop_config(scenario_of(RunRequest(model="nn")), "nn").mpc.deadline_s == 0.0


@pytest.mark.parametrize("changes, needle", [
    ({"model": "gp"}, "--model 'gp'"),
    ({"domain_id": 999}, "--domain-id 999"),
    ({"mpc_solver": "newton"}, "--mpc-solver 'newton'"),
    ({"scenario": "no_such_scenario"}, "scenario no_such_scenario"),
    ({"control_steps": 0}, "control_steps"),
])
def test_what_a_user_wrote_wrong_is_a_config_error(changes, needle):
    with pytest.raises(ConfigError) as err:
        check_request(RunRequest(**changes))
    assert needle in str(err.value)


def test_a_model_file_of_another_kind_is_a_config_error(tmp_path):
    from sfc_contract import paths

    with pytest.raises(ConfigError, match="holds a 'nn' artifact, --model is 'cqr'"):
        check_request(RunRequest(model="cqr", model_path=str(paths.model_path("nn"))))
    with pytest.raises(ConfigError, match="exists"):
        check_request(RunRequest(out=str(tmp_path)))


def test_a_programming_error_propagates_with_its_traceback(monkeypatch):
    """sfc run reports the errors of a run in one line; anything else is not turned into one."""
    from sfc_cli import run as sfc_run

    def broken(request):
        raise KeyError("a bug")

    monkeypatch.setattr(sfc_run, "run_experiment", broken)
    with pytest.raises(KeyError, match="a bug"):
        sfc_run.main(["--model", "nn", "--steps", "2", "--no-record"])
    monkeypatch.setattr(sfc_run, "run_experiment", lambda request: (_ for _ in ()).throw(TimeoutError("slow")))
    assert sfc_run.main(["--model", "nn", "--steps", "2", "--no-record"]) == Exit.FAILED


def test_sfc_run_refuses_an_unknown_mpc_solver_in_one_line(tmp_path):
    p = subprocess.run([SFC, "run", "--model", "nn", "--mpc-solver", "newton", "--out", str(tmp_path / "b")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stderr.strip().count("\n") == 0 and "--mpc-solver 'newton'" in p.stderr and "Traceback" not in p.stderr
    assert not os.path.exists(tmp_path / "b")


# ------------------------------------------------------------------------------ the sweep marks rejections
def test_sweep_marks_a_forced_controller_loss_and_exits_5(tmp_path, monkeypatch, capsys):
    """The sweep takes each run's verdict: a run whose plant lost its controller (what
    run_experiment returns then, forced here) is rejected in the table and gives exit 5."""
    from sfc_cli import sweep
    from sfc_experiments.request import RunResult

    def fake_run(request):
        scenario = scenario_of(request)
        if request.model == "cqr":
            verdict = judge(controller_lost="plant: controller 'sfc_mpc_node' lost (misses 3); logs in x")
            return RunResult(request=request, scenario=scenario, verdict=verdict, bag=request.out, wall_s=1.0)
        kpis = control_kpis(tables())
        return RunResult(request=request, scenario=scenario, verdict=judge(kpis), kpis=kpis, bag=request.out,
                         wall_s=1.0)

    monkeypatch.setattr(sweep, "run_experiment", fake_run)
    rc = sweep.main(["--models", "nn", "cqr", "--steps", "6", "--out-dir", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == Exit.CONTROLLER_LOST
    table = (tmp_path / "table2.txt").read_text()
    assert "CQR: rejected: controller lost (plant: controller 'sfc_mpc_node' lost" in table
    assert "NN: rejected" not in table and "CQR: rejected" in out
    assert "sfc sweep: cqr: rejected: controller lost" in err and "(exit 5)" in err
    saved = json.loads((tmp_path / "table2.json").read_text())
    assert saved["cqr"]["verdict"]["exit_code"] == 5 and saved["nn"]["verdict"]["accepted"] is True


@pytest.mark.ros
def test_sweep_with_every_step_held_exits_3_and_says_rejected(tmp_path, ros_domain):
    """The issue's case: a lockstep timeout of 1 ms, shorter than any Ipopt solve of the MPC (asked
    for with --mpc-solver: the condensed SQP answers some NN steps within 1 ms here), so the plant
    holds the control steps; sfc run rejects that run, and so does the sweep, in its table and
    its exit code."""
    out = tmp_path / "sweep"
    p = subprocess.run([SFC, "sweep", "--case-study", "1", "--models", "nn", "--steps", "6", "--lockstep-timeout",
                        "0.001", "--mpc-solver", "ipopt", "--domain-id", str(ros_domain), "--out-dir", str(out),
                        "--quiet"], capture_output=True, text=True, timeout=600)
    assert p.returncode == Exit.REJECTED, p.stdout[-3000:] + p.stderr[-3000:]
    table = (out / "table2.txt").read_text()
    assert re.search(r"^verdict\s+REJECTED", table, re.M), table
    assert re.search(r"^NN: rejected: \d+ step\(s\) held the previous setpoint", table, re.M), table
    saved = json.loads((out / "table2.json").read_text())["nn"]
    assert saved["verdict"]["accepted"] is False and saved["verdict"]["held_steps"] >= 1
    assert saved["applied_hold_share"] > 0 and saved["solver_requested"] == "ipopt"
    from sfc_bags.reader import open_bag

    end = open_bag(out / "nn").run_end           # the bag keeps how its run ended, and its verdict
    assert end["end"] == "completed" and end["verdict"].startswith("rejected: "), end


@pytest.mark.slow
@pytest.mark.ros
def test_sweep_with_the_controller_killed_exits_5_and_says_rejected(tmp_path, ros_domain):
    """A real controller loss, forced as tests/test_two_hosts.py does (host B's estimator and MPC
    SIGKILLed mid-run; the plant ends the run with its exit code 4 once the controller is gone for
    controller_lost_timeout_s): the sweep's table says rejected and the sweep exits 5."""
    from sfc_cli import two_hosts

    why = two_hosts.unavailable()
    if why:
        pytest.skip(f"two hosts: {why}")
    out = tmp_path / "sweep"
    p = subprocess.run([SFC, "sweep", "--case-study", "1", "--models", "cqr", "--steps", "150", "--two-hosts",
                        "--kill-side", "b:5", "--domain-id", str(ros_domain), "--out-dir", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == Exit.CONTROLLER_LOST, p.stdout[-3000:] + p.stderr[-3000:]
    table = (out / "table2.txt").read_text()
    assert re.search(r"^CQR: rejected: controller lost \(plant: controller 'sfc_mpc_node' lost", table, re.M), table


def test_the_cli_has_no_second_copy_of_the_model_kinds():
    """The model kinds live in sfc_mpc_node.surrogate.artifact.KINDS; the CLI and the experiment
    layer take them from there."""
    out = subprocess.run(["git", "grep", "-n", "-E", r"\(\"nn\", \"cqr\", \"bll\"\)|\[\"nn\", \"cqr\", \"bll\"\]",
                          "--", "sfc_cli", "sfc_experiments"], cwd=ROOT, capture_output=True, text=True).stdout
    assert out == "", out
    from sfc_case_study2.digests import KINDS as CS2_KINDS

    from sfc_experiments import model_kinds
    from sfc_mpc_node.surrogate.artifact import KINDS

    assert model_kinds() == tuple(KINDS) and CS2_KINDS is KINDS



def test_a_passed_deadline_is_a_verdict_item_and_no_deadline_gives_none():
    """The real MPC in process (sfc_experiments' in-process runner, 3 control steps): with the
    scenario's deadline_s shorter than any solve every counted answer is a 'deadline exceeded'
    fallback and the verdict rejects the run; without one (deadline_s 0 in lockstep) none is."""
    from sfc_contract.scenario import load_scenario

    base = load_scenario("case_study_1").with_overrides(control_steps=3)
    free = scenario_of(RunRequest(scenario=base, model="nn"))
    res = run_experiment(RunRequest(scenario=free, model="nn", runner="inprocess"))
    assert res.series.config.mpc.deadline_s == 0.0
    assert res.kpis["deadline_passed_steps"] == 0 and res.verdict.accepted, res.verdict.reason
    tight = base.with_overrides(mpc=dict(base.mpc, deadline_s=1e-9))
    res = run_experiment(RunRequest(scenario=tight, model="nn", runner="inprocess"))
    assert res.series.config.mpc.deadline_s == 1e-9
    reasons = [d["fallback_reason"] for d in res.series.diagnostics]
    passed = [r for r in reasons if r.startswith(("deadline exceeded", "solver failed: Maximum_WallTime_Exceeded"))]
    assert res.kpis["deadline_passed_steps"] == len(passed) == 3, reasons       # the 3 counted steps
    assert not res.verdict.accepted and res.verdict.exit_code == Exit.REJECTED
    assert "passed the scenario's deadline_s" in res.verdict.reason
