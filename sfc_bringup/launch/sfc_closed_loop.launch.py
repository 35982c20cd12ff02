"""The closed loop on a full ROS 2 Jazzy install: plant, estimator, multi-stage MPC and recorder.

    ros2 launch sfc_bringup sfc_closed_loop.launch.py scenario:=case_study_1 model_kind:=cqr

Arguments:
  scenario          a scenario name (sfc_bringup/scenarios/<name>.yaml) or a YAML path
                    (default case_study_1, the same file `sfc run` reads)
  model_kind        nn | cqr | bll: the MPC's surrogate
  seed              plant seed ('' = the scenario's)
  max_steps         control steps ('' = the scenario's)
  record            true | false: run sfc_bags' recorder_node (default true)
  output_dir        bag directory for the recorder ('' = bags/runs/run_<UTC time>)
  live, live_port   true: also start the Foxglove bridge on that port (ws://localhost:8765)
  plant_params, estimator_params, mpc_params, recorder_params: the node parameter files
                    (default: share/sfc_bringup/config/<node>.yaml)
  authority_key_file  the deployment's command authority key (docs/authority.md: hex, mode 0600),
                    given to the plant and the MPC; 'auto' (default) makes a fresh random key for
                    this launch in a new private temporary directory. The command authority is
                    always on: '' is refused (run the nodes by hand for an unauthenticated test).
                    The plant, estimator and MPC get fresh key rings per launch (producer
                    authentication of the loop's messages) in another new private directory.

The graph -- which nodes, their parameter files, the scenario's values on top, the end of the
run -- is sfc_contract.graph.closed_loop_graph's, the same specification `sfc run` and the
in-process runner use. The plant owns /clock; every other node runs on sim time. The plant waits
for the MPC's setpoint publisher, for its outlet subscribers (the estimator, the recorder and the
bridge) and for the recorder's subscription to the MPC's diagnostics before it publishes step 0,
then runs in lockstep; when it has published its last step the launch shuts down (the recorder
finalises its bag on the shutdown's SIGINT).
"""
import os
import tempfile

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from sfc_contract.authority import create_key_file, load_key
from sfc_contract.graph import NODE_TABLE, closed_loop_graph
from sfc_contract.loop_auth import provision_keyrings
from sfc_contract.scenario import DEFAULT_SCENARIO, load_scenario

#: the roles whose parameter file is a launch argument <role>_params
FILE_ROLES = ("plant", "estimator", "mpc", "recorder")


def _config(name):
    return os.path.join(get_package_share_directory("sfc_bringup"), "config", name)


def _authority_key(value: str) -> str:
    """The key file of the launch argument authority_key_file ('auto': a fresh one)."""
    if value == "auto":
        return create_key_file(os.path.join(tempfile.mkdtemp(prefix="sfc-authority-"), "authority.key"))
    if not value:
        raise RuntimeError("authority_key_file:='' : the launch file always runs with the command authority "
                           "on; give a key file or 'auto' (docs/authority.md)")
    load_key(value)          # fail here, naming the file, not in two nodes
    return value


def _graph(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in
           ("scenario", "model_kind", "seed", "max_steps", "record", "output_dir", "live", "live_port",
            "authority_key_file") + tuple(f"{role}_params" for role in FILE_ROLES)}
    scenario = load_scenario(arg["scenario"]).with_overrides(
        seed=int(arg["seed"]) if arg["seed"] else None,
        control_steps=int(arg["max_steps"]) if arg["max_steps"] else None)
    spec = closed_loop_graph(
        scenario, arg["model_kind"], output_dir=arg["output_dir"],
        record=arg["record"].lower() == "true", live=arg["live"].lower() == "true",
        live_port=int(arg["live_port"]), authority_key_file=_authority_key(arg["authority_key_file"]),
        params_files={role: arg[f"{role}_params"] for role in FILE_ROLES},
        # producer authentication (docs/authority.md): fresh key rings per launch, one per node,
        # mode 0600, in a new private directory
        authority_keyrings=provision_keyrings(tempfile.mkdtemp(prefix="sfc-keyrings-")))
    actions, end = [], None
    for node in spec.nodes:
        action = Node(package=node.package, executable=node.executable, name=node.name, output="screen",
                      parameters=[*node.params_files, dict(node.parameters)])
        actions.append(action)
        if node.role == spec.end_role:
            end = action
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=end, on_exit=[EmitEvent(event=Shutdown(reason=f"{NODE_TABLE[spec.end_role][2]} finished"))])))
    return actions


def generate_launch_description():
    args = [
        DeclareLaunchArgument("scenario", default_value=DEFAULT_SCENARIO,
                              description="scenario name or YAML path"),
        DeclareLaunchArgument("model_kind", default_value="cqr",
                              description="surrogate of the MPC: nn | cqr | bll"),
        DeclareLaunchArgument("seed", default_value="", description="plant seed ('' = scenario's)"),
        DeclareLaunchArgument("max_steps", default_value="",
                              description="control steps ('' = scenario's)"),
        DeclareLaunchArgument("record", default_value="true",
                              description="record every topic with sfc_bags' recorder_node"),
        DeclareLaunchArgument("live", default_value="false",
                              description="also start the Foxglove bridge (sfc_foxglove bridge_node)"),
        DeclareLaunchArgument("live_port", default_value="8765", description="Foxglove bridge port"),
        DeclareLaunchArgument("output_dir", default_value="",
                              description="bag directory ('' = bags/runs/run_<UTC time>)"),
        DeclareLaunchArgument("authority_key_file", default_value="auto",
                              description="command authority key file for the plant and the MPC "
                                          "('auto' = a fresh one for this launch; docs/authority.md)"),
    ] + [DeclareLaunchArgument(f"{node}_params", default_value=_config(name),
                               description=f"{node} node parameter file")
         for node, name in ((role, NODE_TABLE[role][3]) for role in FILE_ROLES)]
    return LaunchDescription(args + [OpaqueFunction(function=_graph)])
