"""The typed request and result of one experiment (:func:`sfc_experiments.run_experiment`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Optional, Protocol, Tuple, Union

from sfc_contract.scenario import DEFAULT_SCENARIO, Scenario

from .verdict import Verdict

#: how a closed loop runs: the ROS node graph (processes on a private domain) or the nodes'
#: ROS-free logic in this process (sfc_experiments.inprocess; no bag)
RUNNERS = ("graph", "inprocess")


#: what a fault does (Fault.action)
FAULT_ACTIONS = ("link_down", "kill_side", "kill_node")
#: the faults this host applies itself (the others need the request's network)
LOCAL_FAULT_ACTIONS = ("kill_node",)


@dataclass(frozen=True)
class Fault:
    """A fault the request's network applies during the run (``sfc run --two-hosts --link-down``,
    ``--kill-side``): when the plant publishes its sample of step ``at_step`` (steps count from 0,
    warm-up included), or -- the older form -- ``at_s`` wall seconds after the plant's step 0.
    ``link_down``: the link between the hosts down for ``duration_s`` wall seconds, then up again;
    ``kill_side``: every process of ``side`` ("a": plant, recorder; "b": estimator, controller)
    SIGKILLed; ``kill_node``: the node of ``role`` SIGKILLed (``sfc run --kill mpc:10``, on this
    host: sfc_experiments.faults), which its role's restart policy may bring back. ``option``: how
    it was asked for (``--link-down 5:20``), for the messages.

    A fault that cannot happen is an error, never silence: one scheduled at or after the run's
    last step is a ConfigError before any node starts (sfc_experiments.api.check_request); one the
    run ended before it had happened in full is an item of the verdict (``unfinished_faults``)."""

    action: str
    option: str
    at_step: Optional[int] = None
    at_s: Optional[float] = None
    duration_s: float = 0.0
    side: str = ""
    role: str = ""                          # kill_node: the graph's role (sfc_contract.graph.NODE_TABLE)

    def __post_init__(self):
        if self.action not in FAULT_ACTIONS:
            raise ValueError(f"Fault.action {self.action!r}: one of {FAULT_ACTIONS}")
        if (self.at_step is None) == (self.at_s is None):
            raise ValueError(f"{self.option}: a fault is at a plant step or at wall seconds, one of the two")


class Network(Protocol):
    """Where the graph's nodes run when not all on this host (``sfc run --two-hosts``:
    sfc_cli.two_hosts.TwoHostNetwork), opened by ``RunRequest.network(request)``: the API starts
    each node with ``placement(role)``, ignores the death of a node for which ``remote(node)`` is
    true, calls ``tick(end_node)`` while the run goes on (the network applies the request's
    ``faults`` as they fall due), asks ``unfinished()`` once the run is over -- one line per fault
    of the request that did not happen in full -- and calls ``close()`` at the end."""

    def placement(self, role: str) -> Dict[str, Any]: ...

    def remote(self, node) -> bool: ...

    def tick(self, end_node) -> None: ...

    def unfinished(self) -> Tuple[str, ...]: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class RunRequest:
    """One closed-loop experiment. ``None`` fields take the scenario's value (or the node's default)."""

    scenario: Union[str, Scenario] = DEFAULT_SCENARIO   # name, YAML path or a Scenario
    model: str = "cqr"                      # surrogate kind (sfc_mpc_node.surrogate.artifact.KINDS)
    model_path: str = ""                    # artifact JSON ('' = the shipped one of ``model``)
    out: str = ""                           # the bag directory to write ('' = bags/runs/<scenario>_<model>_<time>)
    seed: Optional[int] = None              # plant seed
    control_steps: Optional[int] = None
    warmup_steps: Optional[int] = None
    lockstep_timeout_s: Optional[float] = None   # wall s the plant waits per step
    d90_max_m: Optional[float] = None
    mpc_solver: Optional[str] = None        # the MPC node's ``solver`` parameter (None = its default)
    runner: str = "graph"                   # RUNNERS
    record: bool = True                     # graph: write a bag (and analyse it)
    analyze: bool = True                    # graph: tables, figures and kpis.json in <bag>/analysis
    open_loop: bool = False                 # open_loop_node instead of mpc_node
    controller: str = ""                    # a user's controller instead of mpc_node: "pid" or PACKAGE/EXECUTABLE
                                            # (sfc_contract.graph.controller_target; '' = the MPC of ``model``)
    controller_params_file: str = ""        # its parameter file ('' = its defaults and the run's values)
    live: bool = False                      # also the Foxglove bridge
    live_port: int = 8765
    live_address: str = "127.0.0.1"
    domain_id: int = 91                     # the graph's private ROS_DOMAIN_ID
    timeout_s: float = 1800.0               # wall s budget of the whole run
    quiet: bool = False                     # no progress lines
    allow_holds: bool = False               # the verdict accepts held steps (lockstep misses)
    allow_incomplete: bool = False          # KPIs from a bag missing steps (marked), not a rejection
    network: Optional[Callable[["RunRequest"], Network]] = None   # opens its network (two hosts); None: this host
    faults: Tuple[Fault, ...] = ()          # what the network does during the run (needs ``network``)
    artifact: Any = None                    # inprocess: an already loaded SurrogateArtifact

    def __post_init__(self):
        if self.runner not in RUNNERS:
            raise ValueError(f"RunRequest.runner {self.runner!r}: one of {RUNNERS}")


@dataclass(frozen=True)
class Restart:
    """A node of the run that died and was started again by its role's restart policy."""

    role: str
    incarnation: int                        # the new process: 1 = the first restart
    exit_code: int                          # how the previous one ended (negative: killed by that signal)
    died_wall_s: float                      # when its death was seen, wall s since the run started
    restarted_wall_s: float                 # when the new process was started

    def line(self) -> str:
        import signal

        how = f"exit {self.exit_code}"
        if self.exit_code < 0:
            try:
                how = f"killed by {signal.Signals(-self.exit_code).name}"
            except ValueError:
                how = f"killed by signal {-self.exit_code}"
        return (f"{self.role} died ({how}) {self.died_wall_s:.1f} s into the run, restarted at "
                f"{self.restarted_wall_s:.1f} s (restart {self.incarnation})")


@dataclass
class RunResult:
    """What one experiment gave. ``kpis`` is {} when the verdict left none to compute (the
    controller lost, an incomplete bag without ``allow_incomplete``, no bag)."""

    request: RunRequest
    scenario: Scenario                      # the experiment as run (overrides, the MPC's deadline and solver)
    verdict: Verdict
    kpis: Dict[str, Any] = field(default_factory=dict)
    bag: str = ""                           # '' without a bag
    logs: str = ""                          # the nodes' log directory ('' in process)
    wall_s: float = 0.0
    exit_codes: Dict[str, int] = field(default_factory=dict)   # role -> node exit code
    keyring: str = ""                       # the recorder's key ring (the bag's producers), '' for none
    completeness: Any = None                # sfc_experiments.completeness.Completeness of the bag
    alarms: Any = None                      # sfc_experiments.alarms.AlarmSummary of the bag
    series: Any = None                      # inprocess: the sfc_experiments.inprocess.InProcessRun
    requested_solver: str = ""              # the MPC's solver parameter as the node got it
    restarts: Tuple[Restart, ...] = ()      # the nodes restarted during the run, in order
