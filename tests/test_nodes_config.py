"""The shipped node parameter files against the nodes' parameters.

* plant.yaml lists every parameter of the plant node (PlantNodeConfig) at its default; every key of
  plant.yaml and plant_realtime.yaml, and every plant parameter a shipped scenario sets, is a
  parameter and fits it (check_mapping: type, range, choices);
* the files load into the real nodes (rclpy silently ignores unknown keys, so a typo would
  otherwise go unnoticed), on a private domain;
* array parameters with an empty default take values from the command line ([1950.0] and [1950]);
* a malformed model parameter file, or an old pickle state file as initial_state, stops the plant
  with one line naming the file and exit code 2.
"""
import pytest

from sfc_contract.config import check_mapping, param_specs
from sfc_contract.paths import bringup_file
from sfc_contract.scenario import load_scenario
from sfc_contract.yamlio import load_yaml
from sfc_plant.config import PlantNodeConfig

PLANT_FILES = ["plant.yaml", "plant_realtime.yaml"]
NODE_FILES = PLANT_FILES + ["estimator.yaml"]
SCENARIOS = sorted(p.stem for p in bringup_file("scenarios").glob("*.yaml"))
#: where plant.yaml (the lockstep run file) departs from a default, on purpose
PLANT_YAML_CHOICES = {"startup_min_outlet_subscribers": 1}


def _parameters(name):
    path = bringup_file("config", name)
    (node_name, body), = load_yaml(path).items()
    return node_name, body["ros__parameters"], path


def test_plant_yaml_lists_every_parameter_at_its_default():
    _, params, _ = _parameters("plant.yaml")
    specs = {s.name: s for s in param_specs(PlantNodeConfig)}
    assert set(params) == set(specs), set(params) ^ set(specs)
    defaults = {name: spec.default for name, spec in specs.items()}
    assert {k: v for k, v in params.items() if v != defaults[k]} == PLANT_YAML_CHOICES
    assert all(defaults[k] != v for k, v in PLANT_YAML_CHOICES.items())


@pytest.mark.parametrize("name", PLANT_FILES)
def test_plant_parameter_files_fit_the_node(name):
    node_name, params, path = _parameters(name)
    assert node_name == "sfc_plant"
    assert check_mapping(PlantNodeConfig, params, where=f"{path.name}: ") == []


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_scenario_plant_parameters_fit_the_node(scenario):
    params = load_scenario(scenario).plant_parameters()
    assert check_mapping(PlantNodeConfig, params, where=f"{scenario}: ") == []
    # and on top of plant.yaml they make a valid configuration
    _, base, _ = _parameters("plant.yaml")
    cfg = PlantNodeConfig(**{**base, **params})
    assert cfg.max_steps == params["max_steps"] and cfg.feed_schedule_times_s == tuple(params["feed_schedule_times_s"])


def test_check_mapping_names_unknown_and_bad_values():
    problems = check_mapping(PlantNodeConfig, {"sample_time": 50.0, "mode": "fast", "seed": 1.5,
                                               "initial_q_tm_m3s": 1.0, "use_sim_time": True})
    assert problems == ["sample_time: not a parameter of PlantNodeConfig (did you mean 'sample_time_s'?)",
                        "mode: 'fast' is not one of lockstep, realtime",
                        "seed: expected int, got float (1.5)",
                        "initial_q_tm_m3s: 1.0 outside [8.333333333333333e-07, 1.6666666666666667e-05]"]


# ------------------------------------------------------------------------------ real nodes
def _node(ros_domain, node_name, cli_args):
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        if node_name == "sfc_plant":
            from sfc_plant.plant_node import PlantNode as cls
        else:
            from sfc_estimator.estimator_node import EstimatorNode as cls
        return ctx, cls(context=ctx, cli_args=["--ros-args", *cli_args])
    except BaseException:
        rclpy.try_shutdown(context=ctx)
        raise


def _close(ctx, node):
    import rclpy

    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
@pytest.mark.parametrize("name", NODE_FILES)
def test_param_file_keys_are_declared_and_loaded(ros_available, ros_domain, name):
    node_name, params, path = _parameters(name)
    ctx, node = _node(ros_domain, node_name, ["--params-file", str(path)])
    try:
        assert node.get_name() == node_name
        for key, value in params.items():
            assert node.has_parameter(key), f"{name}: {key} is not a parameter"
            got = node.get_parameter(key).value
            if isinstance(value, list):
                assert list(got or []) == value, key   # an empty YAML list loads as unset
            else:
                assert got == value, key
        if node_name == "sfc_plant":
            assert node.config == PlantNodeConfig(**params)    # the rest at their defaults
    finally:
        _close(ctx, node)


@pytest.mark.ros
@pytest.mark.parametrize("times, weights", [("[1950.0]", "[0.001]"), ("[1950]", "[0.001]"),
                                            ("[100.0, 1950.0]", "[0.005, 0.001]")])
def test_feed_schedule_from_the_command_line(ros_available, ros_domain, times, weights):
    ctx, node = _node(ros_domain, "sfc_plant", ["-p", f"feed_schedule_times_s:={times}",
                                                "-p", f"feed_schedule_w_cryst:={weights}",
                                                "-p", "steady_max_duration_s:=100.0"])
    try:
        expected = tuple(float(v) for v in times.strip("[]").split(","))
        assert node.config.feed_schedule_times_s == expected
        assert node.loop.runner.schedule.times_s == list(expected)
        assert node.config.feed_schedule_w_cryst[-1] == 0.001
    finally:
        _close(ctx, node)


def plant_refusal(ros_domain, tmp_path, **params) -> str:
    """The plant started with ``params`` exits 2 with one line and no traceback; that line."""
    from sfc_ros.launcher import Graph

    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        node = graph.start("plant", "sfc_plant", "plant_node", params=params)
        rc = node.wait(timeout=60)
        text = node.output()
    assert rc == 2, text
    lines = text.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


@pytest.mark.ros
def test_malformed_model_params_file_is_one_line_and_exit_code_2(ros_available, ros_domain, tmp_path):
    bad = tmp_path / "model.yaml"
    bad.write_text("[[[\n")
    line = plant_refusal(ros_domain, tmp_path, model_params_file=str(bad))
    assert line.startswith(f"sfc_plant: configuration error: model parameters {bad}: malformed YAML at line")


@pytest.mark.ros
def test_pickle_initial_state_is_one_line_and_exit_code_2(ros_available, ros_domain, tmp_path):
    import pickle

    old = tmp_path / "steady.pkl"
    old.write_bytes(pickle.dumps({"format": "sfc-sim-state", "version": 1}))
    line = plant_refusal(ros_domain, tmp_path, initial_state=str(old))
    assert line.startswith(f"sfc_plant: configuration error: {old}: a pickle simulator state"), line
