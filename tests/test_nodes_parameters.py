"""Every parameter of every node of the closed loop is read-only at run time (issue 18): a set through
an rclpy parameter client is refused with the reason, for each parameter the node lists (command_mode,
use_sim_time and the MPC's force_failure included), and nothing changes."""
from __future__ import annotations

import pytest

from sfc_contract.paths import bringup_file
from sfc_ros.launcher import Graph

pytestmark = pytest.mark.ros


def _client_call(node, ex, srv_type, name, request, timeout=20.0):
    client = node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=60.0), name
    fut = client.call_async(request)
    ex.spin_until_future_complete(fut, timeout_sec=timeout)
    assert fut.done(), name
    node.destroy_client(client)
    return fut.result()


def test_every_parameter_of_every_node_is_refused_at_run_time(ros_available, ros_domain, tmp_path):
    import rclpy
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
    from rclpy.executors import SingleThreadedExecutor

    from sfc_contract.authority import create_key_file
    from sfc_contract.scenario import load_scenario

    key = create_key_file(str(tmp_path / "authority.key"))
    scenario = load_scenario("case_study_1").with_overrides(control_steps=400)
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        graph.start("recorder", "sfc_bags", "recorder_node", {"output_dir": str(tmp_path / "bag")},
                    params_files=[str(bringup_file("config", "recorder.yaml"))])
        graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True},
                    params_files=[str(bringup_file("config", "estimator.yaml"))])
        graph.start("mpc", "sfc_mpc_node", "mpc_node",
                    dict(scenario.mpc_parameters(), use_sim_time=True, model_kind="nn", authority_key_file=key),
                    params_files=[str(bringup_file("config", "mpc.yaml"))])
        graph.start("plant", "sfc_plant", "plant_node",
                    dict(scenario.plant_parameters(), startup_min_outlet_subscribers=1, authority_key_file=key,
                         max_steps=0),
                    params_files=[str(bringup_file("config", "plant.yaml"))])
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=ros_domain)
        try:
            node = rclpy.create_node("sfc_test_param_client", context=ctx)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            tried = {}
            for target in ("sfc_plant", "sfc_estimator", "sfc_mpc_node", "sfc_recorder"):
                names = list(_client_call(node, ex, ListParameters, f"/{target}/list_parameters",
                                          ListParameters.Request()).result.names)
                assert "use_sim_time" in names, (target, names)
                values = _client_call(node, ex, GetParameters, f"/{target}/get_parameters",
                                      GetParameters.Request(names=names)).values
                # one request per parameter, each with its current value (a set that would change nothing)
                for name, value in zip(names, values):
                    res = _client_call(node, ex, SetParameters, f"/{target}/set_parameters",
                                       SetParameters.Request(parameters=[Parameter(name=name, value=value)]))
                    r = res.results[0]
                    tried[f"{target}.{name}"] = (r.successful, r.reason)
                after = _client_call(node, ex, GetParameters, f"/{target}/get_parameters",
                                     GetParameters.Request(names=names)).values
                assert list(after) == list(values), target
            ex.shutdown(timeout_sec=1.0)
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
    assert len(tried) > 60, sorted(tried)
    accepted = sorted(k for k, (ok, _) in tried.items() if ok)
    assert accepted == [], accepted
    assert all(reason for _, reason in tried.values())
    for name in ("sfc_plant.command_mode", "sfc_plant.use_sim_time", "sfc_mpc_node.force_failure",
                 "sfc_mpc_node.use_sim_time", "sfc_estimator.use_sim_time", "sfc_recorder.use_sim_time"):
        assert "read-only" in tried[name][1], (name, tried[name])
    assert "sfc operator mode" in tried["sfc_plant.command_mode"][1]
