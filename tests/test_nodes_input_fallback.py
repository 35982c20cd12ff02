"""A controller with nothing valid on its state input answers with its fallback and says so (issue 18,
docs/authority.md): real plant, estimator, MPC (shipped NN) and recorder, the MPC's key ring holding
a wrong key for the estimator (so every genuine NARX state fails its tag, as after a botched key
rotation) and a rogue forging states 1000 steps ahead. Each step is answered with the fallback for
the step of the plant's authenticated feed (never a forged step number), the plant holds nothing, the
MPC's diagnostics give the reason, its report is the alarm, and sfc run's checks count the steps
(exit 3, under the alarm's 4)."""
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

RECORDED = ["/sfc/plant/applied_setpoint", "/sfc/plant/outlet", "/diagnostics", "/sfc/mpc/diagnostics",
            "/sfc/estimator/narx_state", "/sfc/plant/feed"]


def test_mpc_with_no_authenticated_state_answers_the_feeds_step_with_its_fallback(tmp_path, ros_domain):
    from sfc_bags.reader import open_bag
    from sfc_contract.authority import create_key_file, new_key
    from sfc_contract.scenario import load_scenario
    from sfc_experiments.alarms import alarms_in_bag
    from sfc_experiments.kpi import bag_kpis
    from sfc_experiments.verdict import judge

    scenario = load_scenario("case_study_1").with_overrides(control_steps=3, seed=5)
    rings = la.provision_keyrings(str(tmp_path))
    mpc_ring = la.load_keyring(rings["mpc"])
    mpc_ring[la.ESTIMATOR_ID] = new_key()             # not the estimator's key: every genuine state refused
    import os

    os.remove(rings["mpc"])
    la.write_keyring(rings["mpc"], mpc_ring)
    key = create_key_file(str(tmp_path / "authority.key"))
    bag = tmp_path / "bag"
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        rec = graph.start("recorder", "sfc_bags", "recorder_node",
                          {"output_dir": str(bag), "topics": RECORDED, "flush_interval_s": 0.2})
        graph.start("estimator", "sfc_estimator", "estimator_node",
                    {"use_sim_time": True, "authority_keyring_file": rings["estimator"]},
                    params_files=[str(bringup_file("config", "estimator.yaml"))])
        mpc = graph.start("mpc", "sfc_mpc_node", "mpc_node",
                          dict(scenario.mpc_parameters(), use_sim_time=True, model_kind="nn", authority_key_file=key,
                               authority_keyring_file=rings["mpc"], state_wait_timeout_s=1.0),
                          params_files=[str(bringup_file("config", "mpc.yaml"))])
        rogue = graph.start("rogue", "sfc_testing", "rogue_publisher", args=[
            "--topic", "narx_state", "--kind", "scaled", "--scale", "0.6", "--step-offset", "1000",
            "--rate-hz", "200", "--duration-s", "300", "--wait-timeout-s", "120"])
        plant = start_signed_plant(graph, scenario, key, rings["plant"], lockstep_timeout_s=30.0)
        plant.wait(timeout=300)
        stop_clean(plant)
        rogue.stop(signal.SIGINT, timeout_s=10)
        report = json.loads([ln for ln in rogue.output().splitlines() if ln.startswith("{")][-1])
        mpc_log = stop_clean(mpc)
        time.sleep(0.5)
        assert rec.stop() == 0, rec.tail()
    assert report["published"] > 0, report
    n = scenario.max_steps
    ring = la.load_keyring(rings["estimator"])
    v = la.InputVerifier(ring, {la.APPLIED: la.PLANT_ID})
    applied, diags, alarms = [], [], []
    for raw, msg in open_bag(bag).decoded(["/sfc/plant/applied_setpoint", "/sfc/mpc/diagnostics", "/diagnostics"]):
        if raw.topic == "/sfc/plant/applied_setpoint":
            tag = bytes(bytearray(msg.signer_tag))
            if v.check(la.APPLIED, msg, msg.signer_id, msg.signer_sequence, tag) is None:
                v.accept(la.APPLIED, msg.signer_id, msg.signer_sequence, tag)
                applied.append((msg.step, msg.source, msg.held))
        elif raw.topic == "/sfc/mpc/diagnostics":
            diags.append((msg.step, msg.fallback, msg.fallback_reason))
        else:
            for st in msg.status:
                level = st.level if isinstance(st.level, int) else ord(st.level)
                if st.name == "sfc_mpc_node: input authentication" and level == 2:
                    alarms.append({kv.key: kv.value for kv in st.values})
    # every step answered by the fallback: nothing held, nothing from a forged state
    assert applied == [(k, "fallback", False) for k in range(n)], applied
    # the steps answered are the plant's (its authenticated feed; the feed of its last sample, n, too),
    # never the forged 1000 ahead
    assert [d[0] for d in diags] in (list(range(n)), list(range(n + 1))), diags
    for step, fallback, reason in diags:
        assert fallback and reason.startswith(f"{la.NO_AUTHENTICATED_STATE} for step {step} "), (step, reason)
    assert "no authenticated NarxState for step" in mpc_log
    assert alarms and any("NarxState.bad_tag" in a["refused_by_reason"] for a in alarms), alarms[-1:]
    # what sfc run reads: the alarm (exit 4) and, under it, the steps counted (exit 3 without an alarm)
    assert alarms_in_bag(bag).any
    kpis = bag_kpis(bag)
    assert kpis["unauthenticated_input_steps"] in (n, n + 1), kpis        # (n: the last sample's)
    assert "no authenticated NARX state" in judge(kpis, allow_holds=True).reason
