"""The controller's inputs authenticated end to end (issue 18), against real processes: the plant, the
estimator, the real MPC (shipped NN) and the recorder, each with its own key ring, and a rogue_publisher
attacking one input topic. For the same seed the attacked run's applied setpoints and outlet series are
bit-identical to a clean run's, and the consumer's alarm names the rogue."""
from __future__ import annotations

import json
import signal
import time

import pytest
from support.nodes import start_signed_plant, stop_clean

from sfc_contract import loop_auth as la
from sfc_contract.paths import bringup_file
from sfc_ros.launcher import Graph

pytestmark = pytest.mark.ros

CONTROL_STEPS = 8
RECORDED = ["/sfc/plant/applied_setpoint", "/sfc/plant/outlet", "/diagnostics", "/sfc/mpc/diagnostics",
            "/sfc/estimator/narx_state", "/sfc/plant/feed"]


def _scenario():
    from sfc_contract.scenario import load_scenario

    return load_scenario("case_study_1").with_overrides(control_steps=CONTROL_STEPS, seed=5)


def run_loop(tmp_path, domain, name, rogue_args=()):
    """One closed loop (estimator, MPC, plant, recorder; the rogue if given, started before the plant);
    returns (bag, keyrings, rogue report or None, plant log)."""
    from sfc_contract.authority import create_key_file

    scenario = _scenario()
    out = tmp_path / name
    out.mkdir()
    rings = la.provision_keyrings(str(out), roles=("plant", "estimator", "mpc", "recorder"))
    key = create_key_file(str(out / "authority.key"))
    bag = out / "bag"
    with Graph(domain, str(out / "logs")) as graph:
        rec = graph.start("recorder", "sfc_bags", "recorder_node",
                          {"output_dir": str(bag), "topics": RECORDED, "flush_interval_s": 0.2})
        graph.start("estimator", "sfc_estimator", "estimator_node",
                    # the runs are compared bit for bit: no wall-clock budget may decide anything (at
                    # load 10-18 a solve past the MPC's 5 s deadline answered with its fallback)
                    {"use_sim_time": True, "authority_keyring_file": rings["estimator"],
                     "input_wait_timeout_s": 120.0},
                    params_files=[str(bringup_file("config", "estimator.yaml"))])
        graph.start("mpc", "sfc_mpc_node", "mpc_node",
                    dict(scenario.mpc_parameters(), use_sim_time=True, model_kind="nn", authority_key_file=key,
                         authority_keyring_file=rings["mpc"], deadline_s=120.0, state_wait_timeout_s=120.0),
                    params_files=[str(bringup_file("config", "mpc.yaml"))])
        rogue = None
        if rogue_args:
            rogue = graph.start("rogue", "sfc_testing", "rogue_publisher",
                                args=["--duration-s", "300", "--wait-timeout-s", "120", *rogue_args])
        plant = start_signed_plant(graph, scenario, key, rings["plant"], lockstep_timeout_s=300.0)
        plant.wait(timeout=900)
        text = stop_clean(plant)
        report = None
        if rogue is not None:
            rogue.stop(signal.SIGINT, timeout_s=10)
            lines = [ln for ln in rogue.output().splitlines() if ln.startswith("{")]
            assert lines, rogue.output()[-2000:]
            report = json.loads(lines[-1])
        time.sleep(0.5)
        assert rec.stop() == 0, rec.tail()
    return bag, rings, report, text


def genuine_series(bag, rings):
    """The applied setpoints and the outlet samples of the bag that verify under the run's recorder
    ring (sfc_experiments.authenticated, as sfc run reads its bag; the bag records the rogue's too), as exact
    tuples."""
    from sfc_bags.reader import open_bag
    from sfc_experiments.authenticated import BagFilter

    keep = BagFilter.from_file(rings["recorder"])
    applied, outlet = [], []
    for raw, msg in open_bag(bag).decoded(["/sfc/plant/applied_setpoint", "/sfc/plant/outlet"]):
        if not keep(raw.topic, msg):
            continue
        if raw.topic.endswith("applied_setpoint"):
            applied.append((msg.step, msg.q_pm_m3s, msg.q_air_m3s, msg.q_tm_m3s, msg.source, msg.held))
        else:
            outlet.append((msg.step, msg.t_pm_k, msg.t_tm_k, msg.c_pm_kgkg, msg.d10_m, msg.d50_m, msg.d90_m,
                           msg.particle_count))
    return applied, outlet


def input_auth_reports(bag, node):
    from sfc_bags.reader import open_bag

    out = []
    for _, msg in open_bag(bag).decoded(["/diagnostics"]):
        for st in msg.status:
            if st.name == f"{node}: input authentication":
                level = st.level if isinstance(st.level, int) else ord(st.level)
                out.append((level, st.message, {kv.key: kv.value for kv in st.values}))
    return out


@pytest.fixture(scope="module")
def clean(tmp_path_factory, ros_available):
    from sfc_ros.launcher import allocate_domain, release_domain

    tmp = tmp_path_factory.mktemp("clean")
    domain = allocate_domain()
    try:
        bag, rings, _, text = run_loop(tmp, domain, "clean")
    finally:
        release_domain(domain)
    applied, outlet = genuine_series(bag, rings)
    n = _scenario().max_steps
    assert [a[0] for a in applied] == list(range(n)), applied
    assert [o[0] for o in outlet] == list(range(n + 1))
    assert not any(a[5] for a in applied) and {a[4] for a in applied[_scenario().warmup_steps:]} == {"mpc"}
    # a clean run raises no input alarm anywhere (sfc run would exit 0)
    for node in ("sfc_estimator", "sfc_mpc_node", "sfc_plant"):
        reps = input_auth_reports(bag, node)
        assert reps and all(level == 0 for level, _, _ in reps), (node, reps[:3])
    from sfc_experiments.alarms import alarms_in_bag

    assert not alarms_in_bag(bag).any, alarms_in_bag(bag).lines()
    return applied, outlet, run_kpis(bag, rings)


def run_kpis(bag, rings) -> dict:
    """The run's KPIs as sfc run computes them (through its recorder ring), without the wall-clock
    solve times and the count of samples left out."""
    from sfc_experiments.kpi import bag_kpis

    k = bag_kpis(bag, rings["recorder"])
    assert k["authenticated_samples"] is True
    return {key: v for key, v in k.items() if not key.startswith("solve_time")
            and key not in ("refused_samples", "refused_by_topic")}


ATTACKS = {
    # valid-looking outlet samples of the next step with half the sizes (the estimator took them before)
    "outlet_lower_d90": (["--topic", "outlet", "--kind", "scaled", "--scale", "0.3", "--step-offset", "1",
                          "--rate-hz", "400"], "sfc_estimator"),
    # a NARX state of another operating point for the very step the MPC answers
    "state_other_point": (["--topic", "narx_state", "--kind", "scaled", "--scale", "0.6", "--rate-hz", "400"],
                          "sfc_mpc_node"),
    # the genuine signed outlet samples of earlier steps, re-sent
    "replayed_outlet": (["--topic", "outlet", "--kind", "replay", "--rate-hz", "400"], "sfc_estimator"),
    # a second /clock publisher at random times
    "fake_clock": (["--topic", "clock", "--kind", "random", "--rate-hz", "1000"], "sfc_plant"),
}
SLOW_ATTACKS = {
    # one sample 1000 steps ahead from a rogue that takes the plant's node name
    "outlet_future_as_plant": (["--topic", "outlet", "--kind", "scaled", "--scale", "1.0", "--step-offset", "1000",
                                "--rate-hz", "50", "--node-name", "sfc_plant"], "sfc_estimator"),
    "replayed_state": (["--topic", "narx_state", "--kind", "replay", "--rate-hz", "400"], "sfc_mpc_node"),
}


@pytest.mark.parametrize("attack", list(ATTACKS) + [pytest.param(a, marks=pytest.mark.slow) for a in SLOW_ATTACKS])
def test_an_attacked_input_changes_nothing_applied_and_the_alarm_names_the_rogue(attack, clean, tmp_path,
                                                                                 ros_domain):
    args, consumer = {**ATTACKS, **SLOW_ATTACKS}[attack]
    bag, rings, report, text = run_loop(tmp_path, ros_domain, attack, args)
    assert report["published"] > 100, report            # it really attacked
    applied, outlet = genuine_series(bag, rings)
    assert applied == clean[0]                          # bit-identical: every flow of every step
    assert outlet == clean[1]
    # and the KPIs sfc run computes from the bag (the rogue's samples are in it: left out)
    assert run_kpis(bag, rings) == clean[2]
    reps = input_auth_reports(bag, consumer)
    alarms = [(msg, kv) for level, msg, kv in reps if level == 2]
    assert alarms, reps[-3:]
    rogue_name = "sfc_plant" if "as_plant" in attack else "/sfc_rogue"
    assert any(rogue_name in msg for msg, _ in alarms), alarms[:3]
    assert "_NODE_NAME_UNKNOWN_" not in json.dumps(reps)
    # what sfc run reads from the bag: the alarm, naming the rogue, so it exits EXIT_ALARM (4)
    from sfc_experiments.alarms import alarms_in_bag
    from sfc_experiments.exits import Exit

    summary = alarms_in_bag(bag)
    assert summary.any and Exit.ALARM == 4
    assert any(rogue_name in line for line in summary.lines()), summary.lines()
    if attack == "fake_clock":
        assert any("not 'sfc_plant' on /clock: /sfc_rogue" in msg for msg, _ in alarms)
    elif "replayed" in attack:
        assert any("replayed_sequence" in kv["refused_by_reason"] for _, kv in alarms)
    elif attack != "outlet_future_as_plant":
        assert any("bad_tag" in kv["refused_by_reason"] for _, kv in alarms)


def test_sfc_run_with_a_rogue_on_the_outlet_exits_4_naming_it(tmp_path, ros_domain):
    """`sfc run` itself (its own key rings, recorder, KPIs) with a rogue forging outlet samples on its
    domain: the run completes, the alarm lines name the rogue, exit code 4 (docs/authority.md)."""
    import os
    import subprocess

    sfc = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bin", "sfc")
    with Graph(ros_domain, str(tmp_path / "rogue_logs")) as graph:
        rogue = graph.start("rogue", "sfc_testing", "rogue_publisher", args=[
            "--topic", "outlet", "--kind", "scaled", "--scale", "0.3", "--step-offset", "1", "--rate-hz", "200",
            "--duration-s", "600", "--wait-timeout-s", "300"])
        p = subprocess.run([sfc, "run", "--model", "nn", "--steps", "3", "--domain-id", str(ros_domain),
                            "--out", str(tmp_path / "bag"), "--quiet"], capture_output=True, text=True, timeout=600)
        rogue.stop(signal.SIGINT, timeout_s=10)
    assert p.returncode == 4, (p.returncode, p.stderr[-3000:])
    alarms = [ln for ln in p.stderr.splitlines() if "authority ALARM from sfc_estimator: input authentication" in ln]
    assert alarms and "/sfc_rogue" in alarms[0], p.stderr[-3000:]
    assert "Traceback" not in p.stderr
