"""The closed loop on a full ROS 2 Jazzy install: plant, estimator, multi-stage MPC and recorder.

    ros2 launch sfc_bringup sfc_closed_loop.launch.py scenario:=case_study_1 model_kind:=cqr
    ros2 launch sfc_bringup sfc_closed_loop.launch.py controller:=pid   # a user's controller instead
    ros2 launch sfc_bringup sfc_closed_loop.launch.py --show-args      # every argument, described

The graph -- which nodes, their parameter files, the scenario's values on top, the end of the
run -- is sfc_contract.graph.closed_loop_graph's, the same specification `sfc run` and the
in-process runner use. In this file:

* every argument is a ``DeclareLaunchArgument`` with its description (:data:`ARGUMENTS`);
* every node of the graph is a launch_ros ``Node`` of this description; the recorder runs under
  ``IfCondition(record)``, the Foxglove bridge under ``IfCondition(live)``, and the plant's start-up
  gate counts them from the same two conditions (launch's own reading of a boolean: true / false /
  1 / 0, anything else is launch's error);
* exactly one controller commands the plant: the MPC of ``model_kind`` while ``controller`` is ''
  (its default), else the user's controller it names (sfc_contract.graph.controller_target:
  ``pid``, the example sfc_pid_controller, or ``PACKAGE/EXECUTABLE``, docs/controllers.md) in the
  MPC's place, under ``UnlessCondition`` of the same test. Its package, executable and node name
  are the graph's, set by :class:`ClosedLoopValues` (launch_ros' ``name=`` remaps the node to it:
  the plant's ``authority_controller``); its keys are the MPC's (the authority key, the ``mpc``
  key ring), its parameters ``controller_params`` (if given) then its values file. A value that
  is not a controller, a package or executable that is not installed, and ``controller_params``
  without ``controller`` or not a parameter file are refused before any node starts;
* :class:`ClosedLoopValues` -- one action, run once before the nodes -- reads the scenario,
  provisions the run's keys and writes each node's values (the scenario's and the graph's, on top
  of its parameter file) into the run's log directory (``ros2 launch``'s own,
  ``<ROS_LOG_DIR>/<launch run>/sfc/``):

  - ``sfc/<role>.yaml``: the values file each node is given after its parameter file; kept on
    purpose, the record of what each node ran with (no secret in it: key files by path only);
  - ``sfc/keys/`` (mode 0700): ``authority.key`` (with ``authority_key_file:=auto``) and one key
    ring per producer (``plant``, ``estimator``, ``mpc``: ``<role>.keyring``, mode 0600, fresh per
    launch); removed once every node of the run has exited (they read them at start-up; nothing
    after the run needs them). Only a launch killed outright (SIGKILL) leaves them there.

* the MPC (or the controller in its place) and the estimator (sfc_contract.graph.RESTART_POLICIES)
  are respawned when they die (launch_ros ``respawn``, ``respawn_delay`` the policy's delay; launch
  counts no restarts, ``sfc run`` does), in the short-lease DDS profile
  ``config/fastdds_restartable.xml`` so that the ghost has left before the new process comes back.
  The plant (from its checkpoint) and the recorder (into the same bag) restart under ``sfc run``
  only, which keeps what they resume from.

The plant owns /clock; every other node runs on sim time. The plant waits for the controller's
setpoint publisher, for its outlet subscribers (the estimator, the recorder and the bridge) and for
the recorder's subscription to the controller's diagnostics (/sfc/mpc/diagnostics) before it
publishes step 0, then runs in lockstep; when it has published its last step the launch shuts down
(the recorder finalises its bag on the shutdown's SIGINT).
"""
import os
import shutil
from numbers import Integral, Real

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from launch import Action, LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition, UnlessCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.logging import launch_config
from launch.substitutions import EqualsSubstitution, LaunchConfiguration, SubstitutionFailure
from launch_ros.actions import Node
from launch_ros.substitutions import ExecutableInPackage

from sfc_contract.authority import create_key_file, load_key
from sfc_contract.graph import (
    NODE_TABLE,
    RESTART_POLICIES,
    START_ORDER,
    closed_loop_graph,
    controller_target,
    restartable_env,
)
from sfc_contract.loop_auth import provision_keyrings
from sfc_contract.names import unknown_names
from sfc_contract.scenario import DEFAULT_SCENARIO, load_scenario
from sfc_contract.yamlio import load_parameter_file

#: the roles whose parameter file is a launch argument <role>_params
FILE_ROLES = ("plant", "estimator", "mpc", "recorder")
#: the roles of the closed loop this file starts, in the graph's start order (no open loop here)
ROLES = tuple(r for r in START_ORDER if r != "open_loop")
#: the launch configuration that holds a role's values file (set by ClosedLoopValues)
VALUES = "sfc_values_{}"
#: the launch configurations of the user's controller node (set by ClosedLoopValues from the graph):
#: its package, executable, node name and the parameter file it gets before its values file
CONTROLLER = "sfc_controller_{}"
#: the sub-directory of the launch's log directory with the run's files, and its keys
RUN_SUBDIR, KEYS_SUBDIR = "sfc", "keys"


def _config(name):
    return os.path.join(get_package_share_directory("sfc_bringup"), "config", name)


#: (name, default, description) of every launch argument
ARGUMENTS = (
    ("scenario", DEFAULT_SCENARIO,
     "scenario name (sfc_bringup/scenarios/<name>.yaml) or a YAML path; the file `sfc run` reads"),
    ("model_kind", "cqr", "surrogate of the MPC: nn | cqr | bll"),
    ("seed", "", "plant seed ('' = the scenario's)"),
    ("max_steps", "", "control steps ('' = the scenario's)"),
    ("record", "true", "true | false: record every topic with sfc_bags' recorder_node"),
    ("output_dir", "", "bag directory of the recorder ('' = bags/runs/run_<UTC time>)"),
    ("live", "false", "true | false: also start the Foxglove bridge (sfc_foxglove bridge_node)"),
    ("live_port", "8765", "port of the Foxglove bridge (ws://127.0.0.1:<port>)"),
    ("controller", "",
     "'' = the MPC of model_kind; 'pid' (the example sfc_pid_controller) or PACKAGE/EXECUTABLE = that "
     "controller node in the MPC's place (docs/controllers.md)"),
    ("controller_params", "", "parameter file of the controller node ('' = none; only with controller)"),
    ("authority_key_file", "auto",
     "command authority key of the plant and the controller (docs/authority.md: hex, mode 0600); 'auto' = a "
     "fresh key for this launch in the run's log directory, removed when the run is over; '' is "
     "refused (the command authority is always on)"),
) + tuple((f"{role}_params", _config(NODE_TABLE[role][3]), f"{role} node parameter file")
          for role in FILE_ROLES)

RECORD = IfCondition(LaunchConfiguration("record"))
LIVE = IfCondition(LaunchConfiguration("live"))
#: the MPC runs while the argument controller is '', the user's controller otherwise: exactly one
NO_CONTROLLER = EqualsSubstitution(LaunchConfiguration("controller"), "")
#: the roles started only under a condition (the others always)
CONDITIONS = {"recorder": RECORD, "bridge": LIVE, "mpc": IfCondition(NO_CONTROLLER),
              "controller": UnlessCondition(NO_CONTROLLER)}


def _int(name: str, text: str, empty_ok: bool = False):
    """The integer of launch argument ``name`` (None for '' when ``empty_ok``: the scenario's)."""
    if empty_ok and not text:
        return None
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"launch argument {name}:={text!r}: an integer"
                         + (" or '' (the scenario's)" if empty_ok else "")) from None


def _controller(context, text: str, params: str):
    """(package, executable) of launch argument ``controller`` (None for '': the MPC), installed
    where launch_ros looks for it; ``controller_params`` a parameter file. ValueError naming the
    argument."""
    if not text:
        if params:
            raise ValueError(f"launch argument controller_params:={params!r} is the parameter file of "
                             "controller:=...; without controller the MPC runs (mpc_params)")
        return None
    try:
        package, exe, _ = controller_target(text)
    except ValueError as exc:      # "--controller 'x': the forms" (sfc run's option) -> this argument
        forms = str(exc).removeprefix(f"--controller {text.strip()!r}: ")
        raise ValueError(f"launch argument controller:={text!r}: {forms}") from None
    try:                           # where the Node will look for it
        ExecutableInPackage(executable=exe, package=package).perform(context)
    except (PackageNotFoundError, SubstitutionFailure) as exc:     # launch_ros' own words
        raise ValueError(f"launch argument controller:={text!r}: not installed ({exc.args[0]}); build its "
                         "package with colcon and source its install/setup.bash (docs/controllers.md)") from None
    if params:
        try:
            load_parameter_file(params)
        except ValueError as exc:
            raise ValueError(f"launch argument controller_params:={params!r}: {exc}") from None
    return package, exe


def _parameter_value(value):
    """A node parameter as a parameter file holds it: Python scalars; a list of one element type
    (ints among floats become floats, as ROS arrays are homogeneous)."""
    if isinstance(value, (list, tuple)) or type(value).__name__ == "ndarray":
        items = [_parameter_value(v) for v in value]
        if any(isinstance(v, float) for v in items) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            items = [float(v) for v in items]
        return items
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    if isinstance(value, Integral):
        return int(value)
    if isinstance(value, Real):
        return float(value)
    if isinstance(value, (str, os.PathLike)):
        return os.fspath(value)
    raise TypeError(f"{value!r} ({type(value).__name__}) cannot be a node parameter")


def write_values_file(path: str, values) -> str:
    """``values`` as a ROS 2 parameter file for any node (``/**: ros__parameters:``). An empty list
    is left out: ROS reads ``[]`` as not set, which leaving it out says as well."""
    body = {}
    for key, value in values.items():
        value = _parameter_value(value)
        if value != []:
            body[key] = value
    with open(path, "x") as fh:
        yaml.safe_dump({"/**": {"ros__parameters": body}}, fh, default_flow_style=None, sort_keys=False)
    return path


class ClosedLoopValues(Action):
    """Runs once, before the nodes: the scenario with the launch arguments on top, the run's keys
    and one values file per started node in the run's log directory (see the module docstring);
    sets the launch configuration ``sfc_values_<role>`` of each, which its ``Node`` hands it after its
    parameter file. Removes the keys once every started node has exited."""

    def __init__(self, nodes, **kwargs):
        super().__init__(**kwargs)
        self.__nodes = dict(nodes)             # role -> its Node action
        self.__keys = ""
        self.__running = set()

    def execute(self, context):
        def arg(name):
            return LaunchConfiguration(name).perform(context)

        # launch keeps an argument it has not declared without a word (a misspelt `max_step:=3`
        # would run the scenario's 150 steps): refused, with the nearest declared name
        declared = {name for name, _, _ in ARGUMENTS}
        unknown = [n for n in context.launch_configurations          # ros2 launch's own options
                   if n not in declared                              # (--launch-prefix)
                   and not n.startswith((VALUES.format(""), CONTROLLER.format(""), "launch-"))]
        if unknown:
            raise RuntimeError(f"{unknown_names('launch argument', unknown, declared)}; the arguments are "
                               f"{', '.join(sorted(declared))} (--show-args)")

        scenario = load_scenario(arg("scenario")).with_overrides(
            seed=_int("seed", arg("seed"), empty_ok=True),
            control_steps=_int("max_steps", arg("max_steps"), empty_ok=True))
        live_port = _int("live_port", arg("live_port"))
        controller, controller_params = arg("controller"), arg("controller_params")
        _controller(context, controller, controller_params)
        key_arg = arg("authority_key_file")
        if not key_arg:
            raise RuntimeError("authority_key_file:='' : the launch file always runs with the command authority "
                               "on; give a key file or 'auto' (docs/authority.md)")
        if key_arg != "auto":
            load_key(key_arg)          # fail here, naming the file, not in two nodes
        record, live = RECORD.evaluate(context), LIVE.evaluate(context)
        run_dir = os.path.join(launch_config.log_dir, RUN_SUBDIR)
        os.makedirs(run_dir, exist_ok=True)
        self.__keys = os.path.join(run_dir, KEYS_SUBDIR)
        os.mkdir(self.__keys, 0o700)
        try:
            os.chmod(self.__keys, 0o700)           # whatever the umask
            key_file = create_key_file(os.path.join(self.__keys, "authority.key")) if key_arg == "auto" \
                else key_arg
            spec = closed_loop_graph(
                scenario, arg("model_kind"), output_dir=arg("output_dir"), record=record, live=live,
                live_port=live_port, authority_key_file=key_file,
                params_files={role: arg(f"{role}_params") for role in FILE_ROLES},
                # producer authentication (docs/authority.md): a key ring per node, fresh per launch
                # (the user's controller in the MPC's place gets the MPC's ring)
                authority_keyrings=provision_keyrings(self.__keys),
                controller=controller, controller_params_file=controller_params)
            if set(spec.roles) - set(self.__nodes):
                raise RuntimeError(f"the graph has roles this launch file does not start: {spec.roles}")
            for node in spec.nodes:
                context.launch_configurations[VALUES.format(node.role)] = write_values_file(
                    os.path.join(run_dir, f"{node.role}.yaml"), node.parameters)
            if spec.has("controller"):
                node = spec.node("controller")
                context.launch_configurations.update({
                    CONTROLLER.format("package"): node.package, CONTROLLER.format("executable"): node.executable,
                    CONTROLLER.format("name"): node.name,
                    # with no file of its own the node is given its values file twice (launch_ros
                    # has no optional parameter file; the same values, read twice)
                    CONTROLLER.format("params_file"): node.params_file or
                    context.launch_configurations[VALUES.format("controller")]})
        except BaseException:
            shutil.rmtree(self.__keys)             # no node will start: no key is left behind
            raise
        self.__running = {id(self.__nodes[role]) for role in spec.roles}
        return [RegisterEventHandler(OnProcessExit(on_exit=self.__exited))]

    def __exited(self, event, context):
        self.__running.discard(id(event.action))
        if not self.__running and self.__keys and os.path.isdir(self.__keys):
            shutil.rmtree(self.__keys)


def generate_launch_description():
    args = [DeclareLaunchArgument(name, default_value=default, description=text)
            for name, default, text in ARGUMENTS]
    nodes = {}
    for role in ROLES:
        if role == "controller":     # the graph's user's controller (ClosedLoopValues), its node name remapped
            package, executable, name = (LaunchConfiguration(CONTROLLER.format(k))
                                         for k in ("package", "executable", "name"))
            files = [LaunchConfiguration(CONTROLLER.format("params_file"))]
        else:
            package, executable, name, _ = NODE_TABLE[role]
            files = [LaunchConfiguration(f"{role}_params")] if role in FILE_ROLES else []
        # the role's restart policy (sfc_contract.graph): launch_ros respawns a node that exits
        # while the launch runs (no count of restarts), after the delay its ghost needs to leave
        restart = RESTART_POLICIES[role]
        respawn = restart.restart and restart.launch_respawn
        nodes[role] = Node(package=package, executable=executable, name=name, output="screen",
                           parameters=[*files, LaunchConfiguration(VALUES.format(role))],
                           condition=CONDITIONS.get(role), respawn=respawn,
                           respawn_delay=restart.delay_s if respawn else None,
                           additional_env=restartable_env() if respawn else None)
    end = RegisterEventHandler(OnProcessExit(
        target_action=nodes["plant"],
        on_exit=[EmitEvent(event=Shutdown(reason=f"{NODE_TABLE['plant'][2]} finished"))]))
    return LaunchDescription([*args, ClosedLoopValues(nodes), *nodes.values(), end])
