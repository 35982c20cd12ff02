"""The estimator's parameters come from one dataclass (EstimatorConfig): the shipped parameter file
names every parameter at its default, and the node declares exactly these parameters."""
from __future__ import annotations

import subprocess

import pytest

from sfc_contract.config import check_mapping, param_specs
from sfc_contract.paths import bringup_file
from sfc_contract.yamlio import load_yaml
from sfc_estimator.narx import EstimatorConfig, NarxEstimator

YAML = bringup_file("config", "estimator.yaml")


def shipped() -> dict:
    doc = load_yaml(YAML)
    assert list(doc) == ["sfc_estimator"]
    return doc["sfc_estimator"]["ros__parameters"]


def test_parameter_file_lists_every_parameter_at_its_default():
    values = shipped()
    specs = {s.name: s for s in param_specs(EstimatorConfig)}
    assert check_mapping(EstimatorConfig, values, f"{YAML.name}: ") == []
    assert set(values) - {"use_sim_time"} == set(specs), "every parameter is documented, no other key"
    for name, value in values.items():
        if name != "use_sim_time":
            assert value == specs[name].default and type(value) is type(specs[name].default), name


def test_config_defaults_are_the_cores_and_bad_values_are_named():
    cfg = EstimatorConfig()
    core, plain = cfg.estimator(), NarxEstimator()
    for name in ("lag", "sample_time_s", "time_tol_s", "psd_smoothing_alpha", "quantile_order_tol_m"):
        assert getattr(core, name) == getattr(plain, name) == getattr(cfg, name), name
    assert cfg.applied_input_topic == "/sfc/plant/applied_setpoint"
    with pytest.raises(ValueError, match=r"lag: 0 outside \[1, 64\]"):
        EstimatorConfig(lag=0)
    with pytest.raises(ValueError, match="psd_smoothing_alpha: 1.5 outside"):
        EstimatorConfig(psd_smoothing_alpha=1.5)
    assert check_mapping(EstimatorConfig, {"lagg": 4}) == \
        ["lagg: not a parameter of EstimatorConfig (did you mean 'lag'?)"]


@pytest.mark.ros
def test_node_declares_the_config_with_descriptors(ros_available, ros_domain):
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from sfc_estimator.estimator_node import EstimatorNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = EstimatorNode(context=ctx, cli_args=["--ros-args", "--params-file", str(YAML)])
        for name, value in shipped().items():
            assert node.get_parameter(name).value == value, name
        for spec in param_specs(EstimatorConfig):
            desc = node.describe_parameters([spec.name])[0]
            assert desc.description == spec.full_description() and desc.read_only, spec.name
            ranges = list(desc.floating_point_range) + list(desc.integer_range)
            assert [(r.from_value, r.to_value) for r in ranges] == \
                ([(spec.lo, spec.hi)] if spec.lo is not None else []), spec.name
        assert node.config == EstimatorConfig()
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
@pytest.mark.parametrize("arg,fragment", [("lag:=0", "lag"), ("sample_time_s:=0.5", "sample_time_s"),
                                          ("wait_for_feed_each_sample:=3", "wait_for_feed_each_sample")])
def test_executable_refuses_a_bad_value_in_one_line(ros_available, ros_domain, arg, fragment):
    from sfc_ros.launcher import executable, ros_env

    p = subprocess.run([executable("sfc_estimator", "estimator_node"), "--ros-args", "-p", arg],
                       env=ros_env(ros_domain), capture_output=True, text=True, timeout=60)
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, p.stderr
    assert len(err) == 1 and err[0].startswith("sfc_estimator: ") and fragment in err[0], p.stderr
