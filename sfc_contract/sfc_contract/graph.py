"""The closed-loop node graph, specified once (no ROS import).

Which nodes run, from which package and executable, under which node name, with which parameter
file of sfc_bringup/config and which single values of the scenario on top, in which order they
start, and when the run is over. Every way of running the loop reads this one specification:

* the launch file (``ros2 launch sfc_bringup sfc_closed_loop.launch.py``) turns each
  :class:`NodeSpec` into a launch_ros ``Node`` and shuts down when ``end_role`` exits;
* ``sfc run`` starts the same executables as processes (``sfc_ros.launcher.Graph``) in
  ``nodes`` order and stops them with ``stop_last`` signalled after the others;
* the in-process runner (``sfc_experiments.inprocess``) builds the nodes' configurations from the same
  parameter files and values and drives their ROS-free logic;
* the sweep's tasks (``sfc_case_study2.tasks``) use one of the two above.

Start-up is gated by the plant itself, so it holds however the processes are started (all at
once by ``ros2 launch``, one after the other by ``sfc run``): it publishes step 0 only once its
outlet has ``startup_min_outlet_subscribers`` subscribers and among them the estimator, the
recorder and the bridge by name (``startup_outlet_subscriber_nodes``), the commanding
controller's setpoint publisher is up (the MPC creates it once its NLP is built) and
``/sfc/mpc/diagnostics`` is subscribed by the recorder and the bridge (by count and by name; they
subscribe to a topic once it appears, after the MPC created it), or
``startup_timeout_s`` passed. The run ends when the plant has published its last step and exits;
then the others are stopped, the recorder last, so it still records what they send to the end.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Tuple

from . import paths
from .scenario import Scenario

#: role -> (package, executable, ROS node name, parameter file in sfc_bringup/config or '')
NODE_TABLE: Dict[str, Tuple[str, str, str, str]] = {
    "bridge": ("sfc_foxglove", "bridge_node", "sfc_foxglove", ""),
    "recorder": ("sfc_bags", "recorder_node", "sfc_recorder", "recorder.yaml"),
    "estimator": ("sfc_estimator", "estimator_node", "sfc_estimator", "estimator.yaml"),
    "mpc": ("sfc_mpc_node", "mpc_node", "sfc_mpc_node", "mpc.yaml"),
    "open_loop": ("sfc_mpc_node", "open_loop_node", "sfc_open_loop", "open_loop.yaml"),
    "plant": ("sfc_plant", "plant_node", "sfc_plant", "plant.yaml"),
}
#: the roles that command the plant (their node name is the plant's ``authority_controller``);
#: "controller" is a user's controller in the MPC's place (``sfc run --controller``, :func:`controller_target`)
CONTROLLER_ROLES = ("mpc", "open_loop", "controller")
#: the start order (a role that is not in a graph is skipped); the plant comes last
START_ORDER = ("bridge", "recorder", "estimator", "mpc", "open_loop", "controller", "plant")
#: the controllers ``--controller NAME`` knows by name: NAME -> (package, executable, ROS node name).
#: Any other is given as PACKAGE/EXECUTABLE (docs/controllers.md)
NAMED_CONTROLLERS: Dict[str, Tuple[str, str, str]] = {
    "pid": ("sfc_pid_controller", "pid_controller", "sfc_pid"),
}
#: the characters of a package's executable name (a package name may have '-' too)
_NAME_OK = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_")


def controller_target(text: str) -> Tuple[str, str, str]:
    """(package, executable, node name) of a ``--controller`` value: a name of
    :data:`NAMED_CONTROLLERS` or ``PACKAGE/EXECUTABLE`` (its node runs under the executable's name,
    remapped, which is the controller_id the plant accepts). ValueError naming the forms."""
    text = str(text).strip()
    if text in NAMED_CONTROLLERS:
        return NAMED_CONTROLLERS[text]
    package, sep, exe = text.partition("/")
    ok = sep and package and exe and "/" not in exe and set(package) <= _NAME_OK | {"-"} and set(exe) <= _NAME_OK \
        and not exe[0].isdigit()
    if not ok:
        raise ValueError(f"--controller {text!r}: {' or '.join(map(repr, NAMED_CONTROLLERS))} or PACKAGE/EXECUTABLE "
                         "(an installed ROS 2 package's node executable, built on sfc_ros.controller.ControllerNode; "
                         "docs/controllers.md)")
    return package, exe, exe


def controller_label(text: str) -> str:
    """What a ``--controller`` value is called in tables (Table 2's column): its name, or the executable."""
    text = str(text).strip()
    return text if text in NAMED_CONTROLLERS else controller_target(text)[1]
#: with an open loop the plant waits this long for the answer to a step (the one planning solve
#: comes first; open_loop.yaml's plan_deadline_s is 120 s)
OPEN_LOOP_LOCKSTEP_TIMEOUT_S = 180.0
#: the plant's start-up gating in the closed loop (wall seconds)
#: the controller's wall-clock deadline_s per solve in these (lockstep) graphs unless the scenario's
#: mpc mapping sets one: 0 = none. The plant's clock waits for every answer, so a deadline would
#: only turn slow solves into fallbacks when the machine is loaded (a result depending on the load)
NO_DEADLINE_S = 0.0
#: the longest run, in plant steps (warm-up + control): ~1.6 years of plant time at 50 s a step,
#: a bag of about 1.4 GB; a longer one is a typo (``--steps 2000000000``) that would start and die
#: when the disk or the memory is full. The plant's max_steps and the experiment API refuse more.
MAX_RUN_STEPS = 1_000_000
STARTUP_TIMEOUT_S = 120.0
STARTUP_SETTLE_S = 1.0
EXIT_LINGER_S = 1.0


def plant_startup_gate(listeners=("recorder",), estimator: bool = True,
                       mpc_diagnostics: bool = True) -> Dict[str, Any]:
    """The plant's start-up gate parameters for a loop with the estimator (when ``estimator``), a
    controller and the ``listeners`` (roles that subscribe to every topic: "recorder", "bridge"):
    step 0 only once the outlet, the estimator's inputs, /sfc/mpc/diagnostics and (with the
    estimator) /sfc/estimator/narx_state have their readers, counted and by name -- a count alone is
    also met by a foreign subscriber (a ros2 topic echo, a rogue copying the outlet), and a listener
    subscribes to /sfc/mpc/diagnostics or the NARX state only once it has discovered the MPC or the
    estimator, which under load or across a lossy link can come seconds after it started
    (``mpc_diagnostics`` False: the controller publishes none, e.g. a test's responder). The
    timeouts stay the caller's."""
    names = [NODE_TABLE[r][2] for r in listeners]
    own = [NODE_TABLE["estimator"][2]] if estimator else []
    diag = names if mpc_diagnostics else []
    return dict(startup_min_outlet_subscribers=len(own) + len(names),
                startup_outlet_subscriber_nodes=",".join(own + names),
                startup_diagnostics_subscriber_nodes=",".join(diag),
                startup_state_subscriber_nodes=",".join(names if estimator else []),
                startup_min_setpoint_publishers=1,
                startup_min_diagnostics_subscribers=len(diag),
                # the same readers on the estimator's inputs, matched (on a lossy link to another
                # host endpoints match seconds apart; docs/deployment.md)
                startup_min_input_subscribers=len(own) + len(names))


@dataclass(frozen=True)
class RestartPolicy:
    """What happens when a node of the graph dies before the run is over (a crash, a SIGKILL, the
    OOM killer): restart it after ``delay_s`` wall seconds, at most ``max_restarts`` times within
    any ``window_s`` wall seconds (a node that keeps dying is given up: the run fails as without a
    policy). ``sfc run`` (sfc_experiments.api) supervises by it; the launch file gives
    launch_ros ``respawn`` / ``respawn_delay`` from it (launch counts no restarts) unless
    ``launch_respawn`` is False: a role that resumes from state its supervisor keeps for it (the
    plant's checkpoint, which ``sfc run`` places in the run's log directory)."""

    restart: bool = False
    delay_s: float = 5.0
    max_restarts: int = 3
    launch_respawn: bool = True
    window_s: float = 600.0

    def __post_init__(self):
        if not (self.delay_s >= 0 and self.window_s > 0 and self.max_restarts >= 0):
            raise ValueError(f"RestartPolicy {self}: delay_s >= 0, window_s > 0, max_restarts >= 0")

    def allows(self, restart_times, now: float) -> bool:
        """Whether one more restart is allowed at ``now`` after restarts at ``restart_times``."""
        recent = [t for t in restart_times if now - t < self.window_s]
        return self.restart and len(recent) < self.max_restarts


#: the Fast DDS profile (sfc_bringup/config) of the nodes with a restart policy, on one host: a
#: participant lease of 4 s, so that a killed node's publishers are gone from the others' view
#: before its restart (RestartPolicy.delay_s 5 s) appears; with two hosts the link's profile rules
RESTARTABLE_DDS_PROFILE = "fastdds_restartable.xml"


def restartable_env() -> Dict[str, str]:
    """The environment a node with a restart policy runs in (on one host)."""
    profile = str(paths.bringup_file("config", RESTARTABLE_DDS_PROFILE))
    return {"FASTRTPS_DEFAULT_PROFILES_FILE": profile, "FASTDDS_DEFAULT_PROFILES_FILE": profile}


#: the roles whose lost process comes back by itself. The controller and the estimator hold no
#: state the loop cannot give them again: while either is away the plant holds its applied
#: setpoint (lockstep misses: the restart's cost, named by the verdict). A restarted MPC is sent
#: the estimator's latest state as soon as it subscribes (the state's writer publishes it again to
#: a new reader) and answers it; a restarted estimator fills its NARX history from the plant's
#: next ``LAG`` samples (sfc_contract.narx), which the MPC answers with its fallback (sfc_bench.restarts).
#: The plant restarts under ``sfc run`` only, where it has its checkpoint (sfc_plant.checkpoint: the
#: run's log directory, a restart resumes at the step of the last checkpoint, so no plant time is
#: lost and the outlets are those of an uninterrupted run); it is restarted when killed by a signal
#: (its normal ends are exits). The recorder too under ``sfc run`` only: a restarted one continues
#: the same bag (sfc_bags.recorder_node) and gets what it missed from the writers' history (the
#: graph's writers are transient local). The bridge: a new one listens on the same address and
#: port (``live_port``; with port 0 on a new one, in its log), and the viewers reconnect.
RESTART_POLICIES: Dict[str, RestartPolicy] = {
    "mpc": RestartPolicy(restart=True),
    "open_loop": RestartPolicy(restart=False),      # its one plan is the run: no second one
    "controller": RestartPolicy(restart=True),      # a user's, in the MPC's place: as the MPC
    "estimator": RestartPolicy(restart=True),
    "plant": RestartPolicy(restart=True, launch_respawn=False),
    "recorder": RestartPolicy(restart=True, launch_respawn=False),
    "bridge": RestartPolicy(restart=True),
}


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: what to run and with which parameters (the file first, then the
    single values), and what to do when it dies (``restart``)."""

    role: str
    package: str
    executable: str
    name: str
    params_file: str                         # absolute path, '' = none
    parameters: Mapping[str, Any] = field(default_factory=dict)
    restart: RestartPolicy = field(default_factory=RestartPolicy)
    remap_name: bool = False                 # started with ``-r __node:=<name>`` (a user's controller)

    @property
    def params_files(self) -> Tuple[str, ...]:
        return (self.params_file,) if self.params_file else ()


@dataclass(frozen=True)
class GraphSpec:
    """The nodes of one run in start order and the end-of-run rule."""

    nodes: Tuple[NodeSpec, ...]
    scenario: Scenario
    model_kind: str
    end_role: str = "plant"                 # the run is over when this node exits
    stop_last: Tuple[str, ...] = ("recorder",)   # signalled after the others have exited

    def node(self, role: str) -> NodeSpec:
        for n in self.nodes:
            if n.role == role:
                return n
        raise KeyError(f"no {role!r} node in this graph (roles: {self.roles})")

    @property
    def roles(self) -> Tuple[str, ...]:
        return tuple(n.role for n in self.nodes)

    @property
    def controller(self) -> NodeSpec:
        return next(n for n in self.nodes if n.role in CONTROLLER_ROLES)

    def has(self, role: str) -> bool:
        return role in self.roles

    def with_parameters(self, role: str, **values) -> "GraphSpec":
        """A copy with more single values for one node (e.g. a benchmark's plant seed)."""
        nodes = tuple(dataclasses.replace(n, parameters=dict(n.parameters, **values)) if n.role == role else n
                      for n in self.nodes)
        return GraphSpec(nodes, self.scenario, self.model_kind, self.end_role, self.stop_last)


def config_file(role: str) -> str:
    """The shipped parameter file of a role ('' for a node without one)."""
    name = NODE_TABLE[role][3]
    return str(paths.bringup_file("config", name)) if name else ""


def node_spec(role: str, parameters: Mapping[str, Any], params_file: Optional[str] = None) -> NodeSpec:
    """A node of the table with these single values (and its shipped file unless one is given)."""
    package, exe, name, _ = NODE_TABLE[role]
    return NodeSpec(role, package, exe, name, config_file(role) if params_file is None else params_file,
                    dict(parameters), RESTART_POLICIES[role])


def closed_loop_graph(scenario: Scenario, model_kind: str, *, model_path: str = "",
                      output_dir: str = "", record: bool = True, live: bool = False,
                      live_port: int = 8765, live_address: str = "127.0.0.1",
                      open_loop: bool = False, authority_key_file: str = "",
                      params_files: Optional[Mapping[str, str]] = None,
                      authority_keyrings: Optional[Mapping[str, str]] = None,
                      controller: str = "", controller_params_file: str = "") -> GraphSpec:
    """The graph of one experiment: the plant (lockstep, owns /clock), the estimator, the MPC (or
    with ``open_loop`` the open-loop planner in its place, with ``controller`` a user's controller:
    :func:`controller_target`), the recorder writing ``output_dir`` when ``record``, the Foxglove
    bridge when ``live``. ``model_path`` '' = the shipped artifact of ``model_kind``
    (FileNotFoundError when it is missing; not needed with ``controller``). ``authority_key_file``:
    the command authority key shared by the plant and the controller ('' = the authority off:
    development). ``params_files``: role -> parameter file instead of the shipped one
    (``controller_params_file`` for a user's controller, which has none). ``authority_keyrings``:
    role -> the node's key ring (sfc_contract.loop_auth.provision_keyrings: producer authentication
    of the loop's messages) for the plant, the estimator and the MPC (the ring of role "mpc" goes
    to whichever controller runs).

    A user's controller gets the parameters of sfc_contract.controller.ControllerConfig that the
    run decides: use_sim_time, the keys, the start-up readiness counts and the scenario's
    ``d90_max_m``; the scenario's ``mpc`` mapping is the MPC's and is not passed."""
    if controller and open_loop:
        raise ValueError("a user's controller and the open loop both take the MPC's place: one of the two")
    if not controller:
        model_path = model_path or str(paths.model_path(model_kind))
        if not os.path.isfile(model_path):
            raise FileNotFoundError(f"surrogate artifact {model_path} not found "
                                    f"(sfc train {model_kind} ... or --model-path / model_path)")
    files = dict(params_files or {})
    unknown = sorted(set(files) - set(NODE_TABLE))
    if unknown:      # a misspelt role would silently run the shipped file
        raise ValueError(f"params_files: unknown roles {unknown}; known: {sorted(NODE_TABLE)}")
    role = "controller" if controller else "open_loop" if open_loop else "mpc"
    if controller:
        package, exe, node_name = controller_target(controller)
    else:
        package, exe, node_name, _ = NODE_TABLE[role]
    listeners = [r for r, on in (("recorder", record), ("bridge", live)) if on]
    plant = dict(scenario.plant_parameters(), **plant_startup_gate(listeners),
                 startup_timeout_s=STARTUP_TIMEOUT_S, startup_settle_s=STARTUP_SETTLE_S,
                 exit_linger_s=EXIT_LINGER_S,
                 authority_key_file=authority_key_file,
                 authority_controller=node_name)
    if open_loop:
        plant["lockstep_timeout_s"] = max(scenario.lockstep_timeout_s, OPEN_LOOP_LOCKSTEP_TIMEOUT_S)
    if controller:
        ctrl = dict(use_sim_time=True, authority_key_file=authority_key_file, d90_max_m=float(scenario.d90_max_m))
    else:
        ctrl = dict({"deadline_s": NO_DEADLINE_S}, **scenario.mpc_parameters(), use_sim_time=True,
                    model_path=model_path, model_kind=model_kind, sample_time_s=float(scenario.sample_time_s),
                    authority_key_file=authority_key_file)
    if open_loop:
        ctrl["plan_steps"] = scenario.control_steps
    else:
        ctrl.update(startup_min_setpoint_subscribers=1 + len(listeners),
                    startup_min_diagnostics_subscribers=len(listeners))
    values = {
        "bridge": {"port": int(live_port), "address": live_address},
        # log time = the plant's /clock (as ros2 bag record --use-sim-time): a bag plays in the
        # plant's time, like the live view (sfc_foxglove/README.md, "Which time")
        "recorder": {"output_dir": output_dir, "use_sim_time": True},
        # the estimator and the MPC subscribe what triggers them once the listeners' (and the
        # controller's, the plant's) readers of their outputs are matched (sfc_ros.readiness)
        "estimator": {"use_sim_time": True, "sample_time_s": float(scenario.sample_time_s),
                      "startup_min_state_subscribers": 1 + len(listeners)},
        role: ctrl,
        "plant": plant,
    }
    for ring_role, ring in dict(authority_keyrings or {}).items():
        ring_role = role if ring_role == "mpc" else ring_role   # the controller in the MPC's place takes its ring
        if ring_role in ("plant", "estimator", role) and ring_role in values:
            values[ring_role]["authority_keyring_file"] = ring
    wanted = {"bridge": live, "recorder": record}
    nodes = []
    for r in START_ORDER:
        if r not in values or not wanted.get(r, True):
            continue
        if r == "controller":
            nodes.append(NodeSpec("controller", package, exe, node_name, controller_params_file, values[r],
                                  RESTART_POLICIES["controller"], remap_name=True))
        else:
            nodes.append(node_spec(r, values[r], files.get(r)))
    return GraphSpec(tuple(nodes), scenario, controller_label(controller) if controller else model_kind)
