"""The in-process closed loop (sfc_experiments.inprocess) against the real ROS node graph: for the same
scenario, seeds and surrogate, the applied setpoints and the outlet series are BIT-IDENTICAL -- the
graph run through the experiment API (sfc_experiments.run_experiment) on a private domain and read
back from its bag with sfc_bags.reader, the in-process run here and in a Dask worker process (where the sweep runs it).
20 control steps of case study 1 with the w_cryst step after 10 of them."""
from __future__ import annotations

import os

import numpy as np
import pytest
from support.nodes import scenario_file
from support.series import closed_loop_series

STEPS = 20
SWITCH_AFTER = 10


def _assert_identical(graph: dict, run, where: str) -> None:
    K = len(run.outlet_step) - 1
    assert K == len(graph["outlet_step"]) - 1, (where, K, graph["outlet_step"])
    # the applied setpoints: every step, every bit
    assert np.array_equal(graph["applied_step"], run.applied_step), where
    assert graph["applied_q_m3s"].tobytes() == run.applied_q_m3s.tobytes(), (
        where, np.max(np.abs(graph["applied_q_m3s"] - run.applied_q_m3s)))
    assert graph["applied_source"] == run.applied_source, where
    assert graph["applied_held"] == run.applied_held.tolist(), where
    # the outlet series: steps, stamps, the six outputs, the particle count
    assert np.array_equal(graph["outlet_step"], run.outlet_step), where
    stamps = np.array([int(round(t * 1e9)) for t in run.outlet_t_s])
    assert np.array_equal(graph["outlet_stamp_ns"], stamps), where
    assert graph["outlet_y"].tobytes() == run.outlet_y.tobytes(), (
        where, np.nanmax(np.abs(graph["outlet_y"] - run.outlet_y)))
    assert np.array_equal(graph["particle_count"], run.particle_count), where


def _inprocess_in_worker(scenario, model):
    """run_inprocess in a Dask worker process of a LocalCluster (the sweep's environment)."""
    from distributed import Client, LocalCluster

    from sfc_experiments.inprocess import run_inprocess

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        return client.submit(run_inprocess, scenario, model, pure=False).result(timeout=300)


@pytest.mark.parametrize("model", [
    "cqr",
    pytest.param("nn", marks=pytest.mark.slow),     # 10 s each; CQR (three scenarios) in the default suite
    pytest.param("bll", marks=pytest.mark.slow),
])
def test_inprocess_loop_is_bit_identical_to_the_ros_graph(tmp_path, ros_domain, model):
    from sfc_experiments import RunRequest, run_experiment
    from sfc_experiments.inprocess import run_inprocess

    scenario_path = scenario_file(tmp_path, SWITCH_AFTER)
    res = run_experiment(RunRequest(scenario=scenario_path, control_steps=STEPS, model=model, domain_id=ros_domain,
                                    quiet=True, timeout_s=300.0, out=str(tmp_path / "bag"), analyze=False))
    scenario = res.scenario
    assert scenario.control_steps == STEPS and res.exit_codes["plant"] == 0
    assert res.verdict.accepted, res.verdict.reason
    graph = closed_loop_series(res.bag)

    run = run_inprocess(scenario, model)
    # the run covers what the graph did: warm-up + 20 answered steps, the feed step inside it
    assert len(run.outlet_step) == scenario.max_steps + 1 == scenario.warmup_steps + STEPS
    assert sorted(set(run.feed_w_cryst)) == [0.001, 0.01]
    assert run.plant_counters["misses"] == 0 and run.plant_counters["refused"] == 0
    _assert_identical(graph, run, "in-process, this process")
    # the feed the graph published is the one the in-process plant applied
    stamps = [int(round(t * 1e9)) for t in run.outlet_t_s]
    assert [w for _, w in graph["feed_w_cryst"]] == [float(w) for w in run.feed_w_cryst]
    assert [t for t, _ in graph["feed_w_cryst"]] == stamps

    # and the KPIs the sweep takes from the in-process run are the bag's (solve times aside)
    from sfc_experiments.kpi import bag_kpis

    mine, theirs = run.kpis(), bag_kpis(res.bag)
    assert set(mine) == set(theirs), set(mine) ^ set(theirs)
    for key, value in theirs.items():
        if key.startswith("solve_time"):
            continue
        if key == "avg_stage_cost":     # a mean over the same values, summed in another order
            assert mine[key] == pytest.approx(value, rel=1e-12)
        else:
            assert mine[key] == value, (key, mine[key], value)

    if model == "cqr":      # the sweep runs it in a Dask worker: the same bits there
        _assert_identical(graph, _inprocess_in_worker(scenario, model), "in-process, Dask worker")


def test_inprocess_configs_are_the_nodes_parameter_files_plus_the_scenario(tmp_path):
    """The configurations the in-process runner builds are what the nodes get from their parameter
    files and the graph specification's single values (sfc_contract.graph.closed_loop_graph, what
    sfc run and the launch file give the nodes), the plant's wall-time gating aside."""
    import dataclasses

    from sfc_contract.config import param_specs
    from sfc_contract.graph import closed_loop_graph
    from sfc_contract.scenario import load_scenario
    from sfc_estimator.narx import EstimatorConfig
    from sfc_experiments.inprocess import file_parameters, loop_config, node_config
    from sfc_mpc_node.mpc import MpcConfig
    from sfc_mpc_node.node_config import MpcNodeConfig
    from sfc_plant.config import PlantNodeConfig

    gating = {"startup_min_outlet_subscribers", "startup_min_setpoint_publishers", "startup_timeout_s",
              "startup_min_diagnostics_subscribers", "startup_settle_s", "exit_linger_s",
              "startup_outlet_subscriber_nodes", "startup_diagnostics_subscriber_nodes",
              "startup_state_subscriber_nodes", "startup_min_state_subscribers", "startup_min_setpoint_subscribers",
              "startup_match_timeout_s"}
    scenario = load_scenario(scenario_file(tmp_path, SWITCH_AFTER)).with_overrides(control_steps=STEPS, seed=7)
    cfg = loop_config(scenario, "bll")
    spec = closed_loop_graph(scenario, "bll", output_dir=str(tmp_path / "bag"))
    for node, short, cls, mine in (("sfc_plant", "plant", PlantNodeConfig, cfg.plant),
                                   ("sfc_mpc_node", "mpc", MpcConfig, cfg.mpc),
                                   ("sfc_mpc_node", "mpc", MpcNodeConfig, cfg.mpc_node),
                                   ("sfc_estimator", "estimator", EstimatorConfig, cfg.estimator)):
        values = dict(file_parameters(node, spec.node(short).params_file), **spec.node(short).parameters)
        names = {s.name for s in param_specs(cls)}
        theirs = node_config(cls, {k: v for k, v in values.items() if k in names})
        for f in dataclasses.fields(cls):
            if f.name not in gating:
                assert getattr(mine, f.name) == getattr(theirs, f.name), (node, f.name)
    assert cfg.plant.seed == 7 and cfg.plant.max_steps == scenario.max_steps
    assert cfg.plant.feed_schedule_w_cryst == (0.001,) and cfg.plant.mode == "lockstep"
    assert cfg.mpc_node.model_kind == "bll" and os.path.isfile(cfg.mpc_node.artifact_path())
    assert cfg.mpc.d90_max_m == scenario.d90_max_m
