"""Command authority against real processes: the plant, the estimator, the authorized controller (the
real MPC on the shipped NN, or the instant responder) and a hostile rogue_publisher flooding
/sfc/setpoint, each its own process on the test's private domain (sfc_ros.launcher.Graph), recorded
by the recorder (the topics the checks read; not the flood itself)."""
from __future__ import annotations

import json
import signal
import time
from collections import defaultdict

import pytest
from support.nodes import stop_clean

from sfc_contract.graph import plant_startup_gate
from sfc_contract.paths import bringup_file
from sfc_plant.command_authority import MAX_MESSAGE_CHARS
from sfc_ros.launcher import Graph

pytestmark = pytest.mark.ros

ML = 1e-6 / 60.0
#: the floods' offered rates [msg/s]: a rate the plant refuses with room to spare on a shared 2-core
#: machine (default suite), and 5000 msg/s (slow: whether a Python consumer refuses 5000 forged samples
#: a second depends on its share of the CPU; at load 13-14 the plant got ~0.36 core and refused ~3000/s,
#: its reader filled, the controller's answer waited for a heartbeat and a step was missed -- a capacity,
#: measured by `sfc bench` as flood_misses, not a behaviour; make test-all runs it)
FLOOD_RATES = [1500, pytest.param(5000, marks=pytest.mark.slow, id="5000")]
SEED = 11
#: the topics the checks read (the flood on /sfc/setpoint is not recorded: the plant's view is what counts)
RECORDED = ["/sfc/plant/applied_setpoint", "/sfc/plant/outlet", "/diagnostics", "/sfc/mpc/diagnostics",
            "/sfc/estimator/narx_state", "/sfc/plant/feed"]


@pytest.fixture(scope="module")
def steady_file(steady_states):
    return steady_states(SEED)


@pytest.fixture
def key_file(tmp_path):
    from sfc_contract.authority import create_key_file

    return create_key_file(str(tmp_path / "authority.key"))


def start_recorder(graph, bag):
    return graph.start("recorder", "sfc_bags", "recorder_node",
                       {"output_dir": str(bag), "topics": RECORDED, "flush_interval_s": 0.2})


def start_rogue(graph, *args):
    return graph.start("rogue", "sfc_testing", "rogue_publisher", args=list(args))


def rogue_report(rogue) -> dict:
    rogue.stop(signal.SIGINT, timeout_s=10)
    lines = [ln for ln in rogue.output().splitlines() if ln.startswith("{")]
    assert lines, rogue.output()[-2000:]
    return json.loads(lines[-1])


def start_plant(graph, steady_file, key_file, controller, max_steps, **params):
    # a rogue reading the outlet makes a count too: the estimator and the recorder by name
    base = dict(initial_state=steady_file, seed=SEED, max_steps=max_steps, lockstep_timeout_s=5.0,
                **plant_startup_gate(["recorder"], mpc_diagnostics=False), startup_settle_s=0.5,
                exit_linger_s=0.5, authority_key_file=key_file, authority_controller=controller)
    base.update(params)
    return graph.start("plant", "sfc_plant", "plant_node", base)


def authority_reports(bag):
    """The plant's command authority statuses in the bag: [(level, message, {key: value})]."""
    from sfc_bags.reader import open_bag

    out = []
    for _, msg in open_bag(bag).decoded(["/diagnostics"]):
        for st in msg.status:
            if st.name == "sfc_plant: command authority":
                level = st.level if isinstance(st.level, int) else ord(st.level)
                out.append((level, st.message, {kv.key: kv.value for kv in st.values}))
    return out


def applied_of(bag):
    from sfc_bags.reader import open_bag

    return [msg for _, msg in open_bag(bag).decoded(["/sfc/plant/applied_setpoint"])]


def window_counts(reports) -> dict:
    counts = defaultdict(int)
    for _, _, kv in reports:
        for key, value in kv.items():
            if key.startswith("window."):
                counts[key[len("window."):]] += int(value)
    return dict(counts)


def finish(graph, plant, rec, timeout):
    """Wait for the plant to exit after max_steps, let the recorder flush, stop it; the plant's log."""
    plant.wait(timeout=timeout)
    text = stop_clean(plant)
    time.sleep(0.5)
    assert rec.stop() == 0, rec.tail()
    return text


# ----------------------------------------------------------------------------------------- tests
@pytest.mark.parametrize("rate", FLOOD_RATES)
def test_rogue_flood_applies_nothing_the_mpc_commands_every_step(ros_available, ros_domain, tmp_path,
                                                                 key_file, rate):
    """The real MPC (shipped NN) commands; a rogue at ``rate`` msg/s answers the very step the plant waits
    for with valid flows, source mpc and controller_id sfc_mpc_node, without the key. Nothing of it is
    applied, every step is the MPC's, the run's KPIs say so, the alarm names the rogue."""
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.kpi import bag_kpis
    from sfc_experiments.verdict import judge

    scenario = load_scenario("case_study_1").with_overrides(control_steps=30)
    bag = tmp_path / "bag"
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        rec = start_recorder(graph, bag)
        graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                    params_files=[str(bringup_file("config", "estimator.yaml"))])
        graph.start("mpc", "sfc_mpc_node", "mpc_node",
                    dict(scenario.mpc_parameters(), use_sim_time=True, model_kind="nn", authority_key_file=key_file),
                    params_files=[str(bringup_file("config", "mpc.yaml"))])
        rogue = start_rogue(graph, "--rate-hz", str(rate), "--duration-s", "60", "--kind", "valid")
        plant = graph.start("plant", "sfc_plant", "plant_node",
                            dict(scenario.plant_parameters(), **plant_startup_gate(["recorder"]),
                                 startup_timeout_s=120.0,
                                 startup_settle_s=1.0, exit_linger_s=0.5, lockstep_timeout_s=10.0,
                                 authority_key_file=key_file),
                            params_files=[str(bringup_file("config", "plant.yaml"))])
        text = finish(graph, plant, rec, timeout=150)
        rep = rogue_report(rogue)
    assert rep["published"] > 2 * rate, rep      # it really flooded (a count: the rate is the machine's)
    assert rep["outlets_seen"] > 20                                            # and followed the steps
    kpis = bag_kpis(str(bag))
    assert kpis["applied_mpc_share"] == 1.0 and kpis["applied_steps"] >= 29, kpis
    assert kpis["applied_other_steps"] == 0 and kpis["applied_hold_steps"] == 0
    assert judge(kpis).accepted, judge(kpis).reason
    # every applied setpoint is the MPC's own answer (its diagnostics carry what it published)
    from sfc_bags.reader import open_bag

    sent = {msg.step: (msg.q_pm_m3s, msg.q_air_m3s, msg.q_tm_m3s)
            for _, msg in open_bag(bag).decoded(["/sfc/mpc/diagnostics"])}
    applied = applied_of(bag)
    assert [a.step for a in applied] == list(range(scenario.max_steps))
    for a in applied:
        assert (a.q_pm_m3s, a.q_air_m3s, a.q_tm_m3s) == sent[a.step] and not a.held
        assert a.controller_id == "sfc_mpc_node" and a.q_tm_m3s != 900 * ML
    reports = authority_reports(bag)
    counts = window_counts(reports)
    # refused: before step 0 as not started, after it for the missing tag; how many fall on either
    # side is the machine's speed (a quiet machine runs the 30 steps in under a second of flooding)
    assert sum(counts.values()) > rate and counts.get("bad_tag", 0) > 0, counts
    assert set(counts) <= {"bad_tag", "not_started"}, counts
    alarms = [(msg, kv) for level, msg, kv in reports if level == 2]
    assert alarms and all("/sfc_rogue" in kv["unauthorized_publishers"] for _, kv in alarms)
    assert "ALARM: not the controller on /sfc/setpoint: /sfc_rogue" in alarms[0][0]
    assert "misses 0" in text and "unauthorized publisher(s) on /sfc/setpoint: /sfc_rogue" in text


@pytest.mark.parametrize("rate", FLOOD_RATES)
def test_rogue_flood_is_refused_the_responder_commands_every_step(ros_available, ros_domain, tmp_path,
                                                                 steady_file, key_file, rate):
    """The same with the instant responder as the authorized controller (signing with the key)."""
    from sfc_experiments.kpi import bag_kpis

    n = 150
    bag = tmp_path / "bag"
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        rec = start_recorder(graph, bag)
        graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True})
        graph.start("responder", "sfc_testing", "responder",
                    {"trigger": "narx_state", "source": "mpc", "use_sim_time": True, "authority_key_file": key_file})
        rogue = start_rogue(graph, "--rate-hz", str(rate), "--duration-s", "30", "--kind", "valid",
                            "--controller-id", "sfc_responder")
        time.sleep(1.0)
        plant = start_plant(graph, steady_file, key_file, "sfc_responder", n)
        text = finish(graph, plant, rec, timeout=60)
        rep = rogue_report(rogue)
    assert rep["published"] > rate, rep
    applied = applied_of(bag)
    assert [a.step for a in applied] == list(range(n))
    assert all(a.controller_id == "sfc_responder" and a.q_tm_m3s == 600 * ML and not a.held for a in applied)
    kpis = bag_kpis(str(bag))          # no MPC diagnostics here: no KPIs, but the plant's own count
    assert kpis == {}
    assert "misses 0" in text
    counts = window_counts(authority_reports(bag))
    assert counts.get("bad_tag", 0) > rate / 5, counts


@pytest.mark.parametrize("rate", FLOOD_RATES)
def test_invalid_flood_nan_and_100kB_strings_loses_no_authorized_answer(ros_available, ros_domain, tmp_path,
                                                                         steady_file, key_file, rate):
    """``rate`` msg/s (the 5000 one: 4800) of NaN setpoints and setpoints with a 100 kB source: every
    step is the responder's, none missed; the refusals are counted per reason; nothing of the 100 kB
    strings reaches a log line or a diagnostics value, and the plant logs a bounded amount."""
    n = 200
    bag = tmp_path / "bag"
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        rec = start_recorder(graph, bag)
        graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True})
        graph.start("responder", "sfc_testing", "responder",
                    {"trigger": "narx_state", "source": "mpc", "use_sim_time": True, "authority_key_file": key_file})
        rogue = start_rogue(graph, "--rate-hz", str(min(rate, 4800)), "--duration-s", "30", "--kind", "mixed",
                            "--controller-id", "sfc_responder", "--string-chars", "100000")
        time.sleep(1.0)
        plant = start_plant(graph, steady_file, key_file, "sfc_responder", n)
        text = finish(graph, plant, rec, timeout=60)
        rep = rogue_report(rogue)
    assert rep["by_kind"].get("huge", 0) > rate / 5 and rep["by_kind"].get("nan", 0) > rate / 5, rep
    applied = applied_of(bag)
    assert [a.step for a in applied] == list(range(n))
    bad = [(a.step, a.source, a.controller_id, a.held) for a in applied
           if a.controller_id != "sfc_responder" or a.held]
    assert not bad and "misses 0" in text, (bad, text[-3000:])
    reports = authority_reports(bag)
    counts = window_counts(reports)
    assert counts.get("oversized_field", 0) > rate / 10 and counts.get("bad_tag", 0) > rate / 10, counts
    assert any(level == 2 for level, _, _ in reports)                    # the alarm
    for _, msg, kv in reports:
        assert "xxxxxxxxxx" not in msg and all("xxxxxxxxxx" not in v for v in kv.values())
    assert "xxxxxxxxxx" not in text
    # a bounded log whatever the flood: a refusal summary only with an authority report (one a
    # period), none per refusal, each line bounded
    summaries = text.count("setpoints in the last")
    assert 0 < summaries <= len(reports), (summaries, len(reports))
    assert max(map(len, text.splitlines())) <= MAX_MESSAGE_CHARS + 200


def test_manual_mode_is_switched_by_a_signed_operator_request_and_only_the_operator_commands(
        ros_available, ros_domain, tmp_path, steady_file, key_file):
    """command_mode through the parameter service: refused with the reason. A request signed with
    another key (`sfc operator mode manual --key OTHER`): refused, exit 1, an alarm. The operator's
    signed request (`sfc operator mode manual --key K`): applied, logged with its signer and sequence,
    reported; from then on the responder's setpoints are refused, the operator's signed manual ones
    applied (the operator is a signing rogue_publisher named sfc_operator, answering the awaited step)."""
    import os
    import subprocess

    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor

    from sfc_contract.authority import create_key_file

    sfc = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bin", "sfc")
    other_key = create_key_file(str(tmp_path / "other.key"))
    bag = tmp_path / "bag"
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        rec = start_recorder(graph, bag)
        graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True})
        graph.start("responder", "sfc_testing", "responder",
                    {"trigger": "narx_state", "source": "mpc", "use_sim_time": True, "authority_key_file": key_file})
        plant = start_plant(graph, steady_file, key_file, "sfc_responder", 0, lockstep_timeout_s=0.5,
                            realtime_max_setpoint_age_steps=1)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=ros_domain)
        try:
            node = rclpy.create_node("sfc_test_operator_console", context=ctx)
            client = node.create_client(SetParameters, "/sfc_plant/set_parameters")
            assert client.wait_for_service(timeout_sec=30.0)
            time.sleep(2.0)                     # some steps under the controller
            req = SetParameters.Request(parameters=[Parameter(name="command_mode", value=ParameterValue(
                type=ParameterType.PARAMETER_STRING, string_value="manual"))])
            fut = client.call_async(req)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            ex.spin_until_future_complete(fut, timeout_sec=10.0)
            result = fut.result().results[0]
            assert not result.successful and "read-only at run time" in result.reason
            assert "sfc operator mode" in result.reason
            ex.shutdown(timeout_sec=1.0)
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
        env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
        forged = subprocess.run([sfc, "operator", "mode", "manual", "--key", other_key, "--timeout", "20"],
                                capture_output=True, text=True, timeout=120, env=env)
        assert forged.returncode == 1, forged
        assert "the plant refused the request" in forged.stderr and "does not verify" in forged.stderr
        ok = subprocess.run([sfc, "operator", "mode", "manual", "--key", key_file, "--timeout", "30"],
                            capture_output=True, text=True, timeout=120, env=env)
        assert ok.returncode == 0, ok
        assert "command_mode manual confirmed by sfc_plant" in ok.stdout and "operator-signed request" in ok.stdout
        operator = start_rogue(graph, "--rate-hz", "200", "--duration-s", "4", "--kind", "valid",
                               "--node-name", "sfc_operator", "--controller-id", "sfc_operator",
                               "--source", "manual", "--key-file", key_file, "--q-tm-ml-min", "800")
        operator.wait(timeout=30)
        text = stop_clean(plant)
        time.sleep(0.3)
        assert rec.stop() == 0, rec.tail()
    assert "command_mode controller -> manual" in text and "operator-signed request (signer 'sfc_operator'" in text
    applied = applied_of(bag)
    sources = [(a.source, a.controller_id, a.held) for a in applied]
    first_manual = next(i for i, s in enumerate(sources) if s[0] == "manual" and not s[2])
    before = sources[:first_manual]
    # the responder's answers, then (manual mode, the operator not yet there) its last one held
    assert all(s[:2] == ("mpc", "sfc_responder") for s in before), before
    n_ctl = sum(not held for _, _, held in before)
    assert n_ctl > 3 and all(held for _, _, held in before[n_ctl:]), before
    operator_steps = [a for a in applied[first_manual:] if not a.held]
    assert operator_steps and all(a.controller_id == "sfc_operator" and a.q_tm_m3s == 800 * ML
                                  for a in operator_steps)
    reports = authority_reports(bag)
    assert any(kv["command_mode"] == "manual" and "controller -> manual" in kv["last_mode_change"]
               and "operator-signed request" in kv["last_mode_change"] for _, _, kv in reports)
    assert window_counts(reports).get("not_in_command", 0) > 0          # the responder, refused
