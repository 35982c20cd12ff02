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
    from sfc_cli.inprocess import loop_config

    scenario = dataclasses.replace(load_scenario("case_study_1"), sample_time_s=100.0)
    cfg = loop_config(scenario, "cqr")
    assert cfg.plant.sample_time_s == cfg.estimator.sample_time_s == cfg.mpc_node.sample_time_s == 100.0


def test_a_surrogate_of_another_sample_time_is_refused_naming_both():
    from sfc_cli.inprocess import loop_config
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
