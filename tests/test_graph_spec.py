"""The graph specification (sfc_contract.graph) carries one sample time, one d90 limit and the
scenario's values to every node; a surrogate trained at another sample time is refused at load."""
import dataclasses

import pytest

from sfc_contract.graph import closed_loop_graph
from sfc_contract.scenario import Scenario, load_scenario
from sfc_contract.window import D90_MAX_M


def test_the_scenarios_sample_time_reaches_every_node_that_uses_one():
    scenario = dataclasses.replace(load_scenario("case_study_1"), sample_time_s=100.0)
    spec = closed_loop_graph(scenario, "cqr")
    assert spec.node("plant").parameters["sample_time_s"] == 100.0
    assert spec.node("estimator").parameters["sample_time_s"] == 100.0
    assert spec.node("mpc").parameters["sample_time_s"] == 100.0
    ol = closed_loop_graph(scenario, "nn", open_loop=True)
    assert ol.node("open_loop").parameters["sample_time_s"] == 100.0
    # the w_cryst step "after 35 control steps" is counted in the scenario's samples
    assert spec.node("plant").parameters["feed_schedule_times_s"] == [(4 + 35) * 100.0]


def test_the_in_process_configs_take_the_same_sample_time():
    from sfc_experiments.inprocess import loop_config

    scenario = dataclasses.replace(load_scenario("case_study_1"), sample_time_s=100.0)
    cfg = loop_config(scenario, "cqr")
    assert cfg.plant.sample_time_s == cfg.estimator.sample_time_s == cfg.mpc_node.sample_time_s == 100.0


def test_a_surrogate_of_another_sample_time_is_refused_naming_both():
    from sfc_experiments.inprocess import loop_config
    from sfc_mpc_node.answer import StateAnswerer

    scenario = dataclasses.replace(load_scenario("case_study_1"), sample_time_s=100.0)
    cfg = loop_config(scenario, "nn")
    with pytest.raises(ValueError) as err:
        StateAnswerer.build(cfg.mpc, cfg.mpc_node)
    text = str(err.value)
    assert "nn.json" in text and "50 s" in text and "sample_time_s = 100 s" in text and "\n" not in text


def test_one_d90_limit_for_scenarios_and_the_mpc():
    from sfc_mpc_node.mpc import MpcConfig

    assert Scenario(name="x").d90_max_m == MpcConfig().d90_max_m == D90_MAX_M == 600e-6


def test_the_plant_waits_for_every_listener_by_name_on_the_topics_they_discover_late():
    """A listener (recorder, bridge) subscribes to /sfc/mpc/diagnostics and the NARX state only once
    it has discovered their publishers, on a lossy link to another host seconds after they started:
    step 0 waits for it there by name, as on the outlet (a clean-clone CI run lost every NARX state
    of a 30 %-loss run when the gate named only the outlet and the diagnostics)."""
    scenario = load_scenario("case_study_1")
    gate = closed_loop_graph(scenario, "cqr", live=True).node("plant").parameters
    assert gate["startup_outlet_subscriber_nodes"] == "sfc_estimator,sfc_recorder,sfc_foxglove"
    assert gate["startup_diagnostics_subscriber_nodes"] == "sfc_recorder,sfc_foxglove"
    assert gate["startup_state_subscriber_nodes"] == "sfc_recorder,sfc_foxglove"
    unrecorded = closed_loop_graph(scenario, "cqr", record=False).node("plant").parameters
    assert unrecorded["startup_state_subscriber_nodes"] == ""


def test_the_estimator_and_the_mpc_wait_for_the_readers_of_their_outputs():
    """sfc_ros.readiness: the MPC subscribes to the state once the plant and the listeners read its
    setpoint (the listeners its diagnostics), the estimator to its inputs once the controller and the
    listeners read its state; the open-loop node has no such wait."""
    scenario = load_scenario("case_study_1")
    spec = closed_loop_graph(scenario, "cqr", live=True)
    assert spec.node("estimator").parameters["startup_min_state_subscribers"] == 3
    assert spec.node("mpc").parameters["startup_min_setpoint_subscribers"] == 3
    assert spec.node("mpc").parameters["startup_min_diagnostics_subscribers"] == 2
    bare = closed_loop_graph(scenario, "cqr", record=False)
    assert bare.node("estimator").parameters["startup_min_state_subscribers"] == 1
    assert bare.node("mpc").parameters["startup_min_diagnostics_subscribers"] == 0
    ol = closed_loop_graph(scenario, "nn", open_loop=True)
    assert "startup_min_setpoint_subscribers" not in ol.node("open_loop").parameters


def test_params_files_of_an_unknown_role_are_refused():
    """A misspelt role (here the node name in place of the role) would silently run the shipped
    parameter file: refused, naming the roles there are."""
    import pytest as _pytest

    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario
    with _pytest.raises(ValueError, match=r"unknown roles \['sfc_mpc_node'\]"):
        closed_loop_graph(load_scenario("case_study_1"), "cqr", params_files={"sfc_mpc_node": "x.yaml"})
