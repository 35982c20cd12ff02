"""``run_experiment(RunRequest) -> RunResult``: one closed-loop experiment and its verdict.

The graph runner starts the nodes of ``sfc_contract.graph.closed_loop_graph`` (the specification
the launch file starts) as processes on the request's private ROS domain, waits for the plant's
last step, stops the others (the recorder last) and then reads the bag: the authority alarms
(:mod:`.alarms`), whether every step's messages are there (:mod:`.completeness`), the KPIs
(:mod:`.kpi`, with the analysis' tables and figures in ``<bag>/analysis``) and from all of them
the :class:`~sfc_experiments.verdict.Verdict` (:func:`~sfc_experiments.verdict.judge`). The
in-process runner runs the nodes' ROS-free logic in this process (:mod:`.inprocess`, no bag).

Lockstep results must not depend on the machine's load: the plant's clock waits for every answer,
so the MPC's wall-clock ``deadline_s`` is the scenario's choice. Unless the scenario's ``mpc``
mapping sets one, the controller runs with ``deadline_s`` 0 (:data:`NO_DEADLINE_S`: no deadline;
set by the graph specification, sfc_contract.graph, so that ``ros2 launch`` runs the same); a
deadline the scenario sets and an answer passes is an item of the verdict.

A node that dies during the run is restarted when its role's policy allows it
(sfc_contract.graph.RestartPolicy: the MPC and the estimator), else the run fails; every restart
is in the result, the verdict and the bag's metadata, and the steps the plant held while the
restarted node was away are its cost (:mod:`.completeness`).

Faults (``RunRequest.faults``) are scheduled at plant steps: across the nodes' network (``sfc run
--two-hosts --link-down`` / ``--kill-side``, applied by the request's network) or on this host
(``sfc run --kill ROLE:STEP``, :mod:`.faults`). One that cannot
happen is an error, never silence: scheduled at or after the run's last step, a ConfigError before
any node starts (:func:`check_faults`); not happened in full when the run ended (the network's
``unfinished()``), an item of the verdict.

Raises :class:`~sfc_experiments.errors.ConfigError` for a request that cannot give a run (before
any node starts), sfc_contract.outputs.OutputError / sfc_bags.reader.BagError for an output or a
bag that cannot be written or read, RuntimeError / TimeoutError for a run that did not finish.
"""
from __future__ import annotations

import errno
import os
import sys
import time
from typing import Optional

from sfc_contract import paths
from sfc_contract.graph import MAX_RUN_STEPS, NO_DEADLINE_S
from sfc_contract.scenario import Scenario, load_scenario

from .errors import ConfigError
from .request import RunRequest, RunResult
from .verdict import judge

__all__ = ["NO_DEADLINE_S", "check_controller_parameters", "check_faults", "check_limits", "check_request",
           "model_kinds", "mpc_solvers", "run_experiment", "scenario_of"]
#: what the plant prints when its controller was gone (sfc_plant.lockstep: "... lost: ...")
CONTROLLER_LOST_MARK = " lost: "


def model_kinds() -> tuple:
    """The surrogate kinds (their one home: sfc_mpc_node.surrogate.artifact.KINDS)."""
    from sfc_mpc_node.surrogate.artifact import KINDS

    return tuple(KINDS)


def mpc_solvers() -> tuple:
    """The values the MPC's ``solver`` parameter takes (MpcConfig's field, their one home)."""
    from sfc_contract.config import param_specs
    from sfc_mpc_node.mpc import MpcConfig

    spec = next(s for s in param_specs(MpcConfig) if s.name == "solver")
    return tuple(spec.choices or ())


def scenario_of(request: RunRequest) -> Scenario:
    """The experiment as it runs: the request's scenario with its overrides and the requested MPC
    solver (the deadline: :data:`NO_DEADLINE_S` unless the scenario sets one, sfc_contract.graph)."""
    try:
        scenario = request.scenario if isinstance(request.scenario, Scenario) else load_scenario(request.scenario)
        scenario = scenario.with_overrides(
            seed=request.seed, control_steps=request.control_steps, warmup_steps=request.warmup_steps,
            lockstep_timeout_s=request.lockstep_timeout_s, d90_max_m=request.d90_max_m)
    except ValueError as exc:            # the scenario file or an override: what the user wrote
        raise ConfigError(str(exc)) from None
    if request.mpc_solver is None:
        return scenario
    return scenario.with_overrides(mpc=dict(scenario.mpc, solver=request.mpc_solver))


def scenario_from_args(args) -> Scenario:
    """The scenario named by a command line's ``--scenario`` with its overrides (``--seed``,
    ``--steps``, ``--warmup-steps``, ``--lockstep-timeout``, ``--d90-max-um``, ``--mpc-solver``),
    as it runs (:func:`scenario_of`); ConfigError for a scenario or an override that is wrong.
    ``sfc run`` / ``sfc sweep`` and case study 2 share these options."""
    return scenario_of(RunRequest(scenario=args.scenario, seed=args.seed, control_steps=args.steps,
                                  warmup_steps=args.warmup_steps, lockstep_timeout_s=args.lockstep_timeout,
                                  d90_max_m=None if args.d90_max_um is None else args.d90_max_um * 1e-6,
                                  mpc_solver=getattr(args, "mpc_solver", None)))


def default_out(prefix: str) -> str:
    """A new run directory under bags/runs (sfc_contract.paths.runs_dir)."""
    return str(paths.runs_dir() / f"{prefix}_{time.strftime('%Y%m%d-%H%M%S')}")


def controller_name(request: RunRequest) -> str:
    """What the run's controller is called in tables: the model kind of the MPC, or the user's
    controller's name (sfc_contract.graph.controller_label)."""
    if request.controller:
        from sfc_contract.graph import controller_label

        return controller_label(request.controller)
    return request.model


def out_of(request: RunRequest, scenario: Scenario) -> str:
    return request.out or default_out(f"{scenario.name}_{controller_name(request)}"
                                      f"{'_open_loop' if request.open_loop else ''}")


def check_controller(request: RunRequest) -> None:
    """ConfigError for a ``--controller`` that cannot run: not a name or PACKAGE/EXECUTABLE, with
    --open-loop or the in-process runner, not installed (its executable not on AMENT_PREFIX_PATH),
    a parameter file that is missing or malformed, or one its node refuses (a misspelt name, a
    value out of range, a node key that is not its name: the node is built once with it, alone
    and unseen, before anything of the run starts; :func:`check_controller_node`)."""
    from sfc_contract.graph import controller_target
    from sfc_ros.launcher import executable

    if request.open_loop:
        raise ConfigError(f"--controller {request.controller} and --open-loop both take the MPC's place: "
                          "one of the two")
    if request.runner != "graph":
        raise ConfigError(f"--controller {request.controller}: a user's controller runs in the node graph "
                          "(not --runner inprocess)")
    try:
        package, exe, _ = controller_target(request.controller)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    try:
        executable(package, exe)
    except FileNotFoundError:
        raise ConfigError(f"--controller {request.controller}: no executable {package}/{exe} on AMENT_PREFIX_PATH "
                          "(build its package with colcon and source its install/setup.bash; "
                          "docs/controllers.md)") from None
    if request.controller_params_file:
        from sfc_contract.yamlio import load_parameter_file

        try:
            load_parameter_file(request.controller_params_file)
        except ValueError as exc:
            raise ConfigError(f"--controller-params: {exc}") from None
        check_controller_node(request.controller, request.controller_params_file)


#: (package, executable, its mtime, parameter file, its mtime) -> the check's error ('' = none):
#: a sweep checks its runs up front and each run again, one build of the node is enough
_checked_controllers: dict = {}
#: the longest a controller's node may take to build itself for the check [s]; one that takes longer
#: (a node not built on sfc_ros.run, which spins instead of stopping) is not checked, it runs
CHECK_TIMEOUT_S = 30.0


def check_controller_node(controller: str, params_file: str = "") -> None:
    """ConfigError when the node of ``controller`` (its package's executable, under the node name the
    plant authorises) cannot be built with ``params_file``: its own one-line error (an unknown
    parameter with the nearest name, a value out of range, a node key that applies to no node),
    or the end of its output when it fails otherwise (an import error of the package). A node
    still running after CHECK_TIMEOUT_S passes unchecked (it does not know the check mode)."""
    from sfc_contract.graph import controller_target
    from sfc_ros.launcher import check_node_parameters, executable

    package, exe, node_name = controller_target(controller)
    path = executable(package, exe)
    key = (package, exe, _mtime(path), os.path.abspath(params_file) if params_file else "",
           _mtime(params_file) if params_file else 0)
    if key not in _checked_controllers:
        try:
            rc, err = check_node_parameters(package, exe, params_files=[params_file] if params_file else [],
                                            node_name=node_name, timeout_s=CHECK_TIMEOUT_S)
        except TimeoutError:
            rc, err = 0, ""
        lines = [ln.strip() for ln in err.splitlines() if ln.strip()]
        if rc == 0:
            problem = ""
        else:
            refused = [ln for ln in lines if "configuration error" in ln or ln.startswith(f"{node_name}: ")]
            problem = refused[0] if rc == 2 and refused else (f"its node did not start (exit {rc}): "
                                                             + (lines[-1] if lines else "no output"))
        _checked_controllers[key] = problem
    problem = _checked_controllers[key]
    if problem:
        where = f" with --controller-params {params_file}" if params_file else ""
        raise ConfigError(f"--controller {controller}{where}: {problem}")


def _mtime(path: str) -> int:
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return 0


def check_request(request: RunRequest, scenario: Optional[Scenario] = None) -> None:
    """ConfigError (one line naming the option) for a request that cannot give a run, found before
    any node starts: a model kind that does not exist, a ROS_DOMAIN_ID outside 0..232, a model
    path that is missing or holds another kind's artifact (random bytes made the MPC die and the
    run wait 120 s for it), an MPC solver the node does not know, an open loop longer than its
    planner takes, a bag directory that exists (with no bag: only a non-directory in the way), a
    fault without a network to apply it or one scheduled at or after the run's last step (it
    could not happen: :func:`check_faults`)."""
    scenario = scenario or scenario_of(request)
    if request.model not in model_kinds():
        raise ConfigError(f"--model {request.model!r}: one of {', '.join(model_kinds())}")
    if request.controller:
        check_controller(request)
    if request.runner == "graph" and not 0 <= int(request.domain_id) <= 232:
        raise ConfigError(f"--domain-id {request.domain_id}: a ROS_DOMAIN_ID is 0 to 232")
    if request.mpc_solver is not None and request.mpc_solver not in mpc_solvers():
        raise ConfigError(f"--mpc-solver {request.mpc_solver!r}: the MPC's solvers are {', '.join(mpc_solvers())}")
    if request.artifact is None and not request.controller:
        from sfc_mpc_node.surrogate.artifact import load_artifact

        model_path = request.model_path or str(paths.model_path(request.model))
        try:
            art = load_artifact(model_path)
        except ValueError as exc:        # load_artifact: missing, unreadable or not an artifact
            raise ConfigError(f"--model-path: {exc}") from None
        if art.kind != request.model:
            raise ConfigError(f"--model-path {model_path}: holds a {art.kind!r} artifact, --model is "
                              f"{request.model!r}")
    if request.open_loop:
        from sfc_mpc_node.open_loop_config import MAX_PLAN_STEPS

        if scenario.control_steps > MAX_PLAN_STEPS:
            raise ConfigError(f"--open-loop plans all {scenario.control_steps} control steps at once: at most "
                              f"{MAX_PLAN_STEPS}")
    check_faults(request, scenario)
    if not request.controller:        # the scenario's mpc mapping is the MPC's: not passed to another controller
        check_controller_parameters(request, scenario)
    check_limits(request, scenario)
    out = request.out
    if request.runner == "graph" and out and os.path.lexists(out) and (request.record or not os.path.isdir(out)):
        what = "a directory" if os.path.isdir(out) else "a file"
        raise ConfigError(f"--out {out}: exists ({what}); choose another --out")


#: what one plant step adds to a bag, measured on case study 1 (bags/examples: 200 kB / 154 steps,
#: zstd), with a margin
BAG_BYTES_PER_STEP = 1400


def check_limits(request: RunRequest, scenario: Scenario) -> None:
    """ConfigError for a wall-time budget that is no positive number, a run longer than
    :data:`MAX_RUN_STEPS` or than the bag's disk can hold (the estimate in the message), a live
    view port outside 0..65535, an address that is no IP address, or a live port already taken."""
    import ipaddress
    import math
    import shutil

    t = request.timeout_s
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
        raise ConfigError(f"--timeout {t}: the run's wall-time budget is a positive number of seconds")
    steps = int(scenario.max_steps)
    estimate_mb = steps * BAG_BYTES_PER_STEP / 1e6
    if steps > MAX_RUN_STEPS:
        raise ConfigError(f"--steps / control_steps {scenario.control_steps}: a run of {steps} plant steps "
                          f"(a bag of about {estimate_mb:,.0f} MB); at most {MAX_RUN_STEPS:,} steps")
    if request.runner == "graph" and request.record:
        target = os.path.abspath(out_of(request, scenario))
        parent = os.path.dirname(target)
        while parent and not os.path.isdir(parent):
            parent = os.path.dirname(parent)
        free_mb = shutil.disk_usage(parent or "/").free / 1e6
        if estimate_mb > free_mb:
            raise ConfigError(f"--steps / control_steps {scenario.control_steps}: the bag would need about "
                              f"{estimate_mb:,.0f} MB, {parent} has {free_mb:,.0f} MB free")
    if request.live:
        port = request.live_port
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"--live-port {port}: a TCP port is 0 (any free one) to 65535")
        try:
            ipaddress.ip_address(str(request.live_address))
        except ValueError:
            raise ConfigError(f"--live-address {request.live_address}: not an IP address "
                              "(127.0.0.1 = this machine only, 0.0.0.0 = every interface)") from None
        if port:
            _check_port_free(str(request.live_address), port)


def _check_port_free(address: str, port: int) -> None:
    import socket

    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((address, port))
        except OSError as exc:
            raise ConfigError(f"--live-port {port}: {address}:{port} cannot be listened on ({exc.strerror}); "
                              "choose another port, or 0 for any free one") from None


def check_controller_parameters(request: RunRequest, scenario: Scenario) -> None:
    """ConfigError for the scenario's ``mpc`` mapping (and its ``d90_max_m``) against the parameters
    of the controller node that gets them (MpcNodeConfig or OpenLoopNodeConfig, and MpcConfig): an
    unknown key (with the nearest name), a value of the wrong type, out of range or not finite,
    or a combination MpcConfig refuses (its own validation)."""
    from sfc_contract.config import check_mapping, from_parameters, param_specs
    from sfc_contract.names import unknown_names
    from sfc_mpc_node.mpc import MpcConfig

    if request.open_loop:
        from sfc_mpc_node.open_loop_config import OpenLoopNodeConfig as node_cls
    else:
        from sfc_mpc_node.node_config import MpcNodeConfig as node_cls
    where = f"scenario {scenario.source or scenario.name}: mpc"
    values = scenario.mpc_parameters()
    own = {cls: {s.name for s in param_specs(cls)} for cls in (node_cls, MpcConfig)}
    known = set().union(*own.values())
    unknown = [k for k in values if k not in known and k != "use_sim_time"]
    if unknown:
        raise ConfigError(f"{where}: {unknown_names('key', unknown, known)}")
    for cls, names in own.items():
        part = {k: v for k, v in values.items() if k in names}
        problems = check_mapping(cls, part)
        if problems:
            raise ConfigError(f"{where}: {problems[0]}")
    try:
        from_parameters(MpcConfig, {k: v for k, v in values.items() if k in own[MpcConfig]})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def check_faults(request: RunRequest, scenario: Scenario) -> None:
    """ConfigError for a fault of the request that cannot happen: without a network (the graph
    runner's, ``sfc run --two-hosts``) nothing applies it, and the plant publishes the samples of
    steps 0 .. ``scenario.max_steps`` and ends at the last one, so a fault at that step or after
    it never happens (or, at the last step, happens to a run that is over)."""
    if not request.faults:
        return
    from .request import LOCAL_FAULT_ACTIONS

    if request.runner != "graph":
        raise ConfigError(f"{request.faults[0].option}: a fault needs the node graph (not --runner inprocess)")
    for fault in request.faults:
        if fault.action not in LOCAL_FAULT_ACTIONS and request.network is None:
            raise ConfigError(f"{fault.option}: a fault needs the nodes' network (--two-hosts)")
        if fault.action == "kill_node":
            roles = graph_roles(request)
            if fault.role not in roles:
                raise ConfigError(f"{fault.option}: no {fault.role!r} node in this run (its nodes: {', '.join(roles)})")
            if fault.at_step is None:
                raise ConfigError(f"{fault.option}: a node is killed at a plant step")
    last = scenario.max_steps
    for fault in request.faults:
        if fault.at_step is not None and not 0 <= fault.at_step < last:
            raise ConfigError(
                f"{fault.option}: step {fault.at_step} is not a step of this run before its last, {last} "
                f"({scenario.warmup_steps} warm-up + {scenario.control_steps} control samples: steps 0 .. {last}): "
                "the fault could not happen")


def graph_roles(request: RunRequest) -> tuple:
    """The roles of the request's graph, in start order (the bridge with --live, the recorder
    unless --no-record, the open-loop node in the MPC's place)."""
    from sfc_contract.graph import START_ORDER

    wanted = {"bridge": request.live, "recorder": request.record,
              "mpc": not request.open_loop and not request.controller, "open_loop": request.open_loop,
              "controller": bool(request.controller)}
    return tuple(r for r in START_ORDER if wanted.get(r, True))


def requested_solver(spec) -> str:
    """The ``solver`` the graph's controller node gets: its value in the spec, else its parameter
    file's, else MpcConfig's default."""
    from sfc_mpc_node.mpc import MpcConfig

    from .inprocess import file_parameters

    node = spec.controller
    if node.role == "controller":         # a user's controller: its diagnostics' solver_used is its name
        return spec.model_kind
    if "solver" in node.parameters:
        return str(node.parameters["solver"])
    if node.params_file:
        values = file_parameters(node.name, node.params_file)
        if "solver" in values:
            return str(values["solver"])
    return str(MpcConfig().solver)


def graph_spec(request: RunRequest, scenario: Scenario, out: str = "", authority_key_file: str = "",
               keyrings=None):
    """The graph of this run (sfc_contract.graph.closed_loop_graph, the one the launch file starts)."""
    from sfc_contract.graph import closed_loop_graph

    return closed_loop_graph(scenario, request.model, model_path=request.model_path, output_dir=out,
                             record=request.record, live=request.live, live_port=request.live_port,
                             live_address=request.live_address, open_loop=request.open_loop,
                             authority_key_file=authority_key_file, authority_keyrings=keyrings,
                             controller=request.controller, controller_params_file=request.controller_params_file)


def run_experiment(request: RunRequest) -> RunResult:
    """Run one experiment and judge it (see the module docstring)."""
    scenario = scenario_of(request)
    check_request(request, scenario)
    if request.runner == "inprocess":
        return _run_inprocess(request, scenario)
    return _run_graph(request, scenario)


# ------------------------------------------------------------------------------ in process
def _run_inprocess(request: RunRequest, scenario: Scenario) -> RunResult:
    from .inprocess import run_inprocess
    from .kpi import control_kpis

    run = run_inprocess(scenario, request.model, request.model_path, artifact=request.artifact)
    solver = str(run.config.mpc.solver)
    kpis = control_kpis(run.tables(), solver)
    return RunResult(request=request, scenario=scenario, verdict=judge(kpis, allow_holds=request.allow_holds),
                     kpis=kpis, wall_s=run.wall_s, series=run, requested_solver=solver)


# ------------------------------------------------------------------------------ the node graph
def _run_graph(request: RunRequest, scenario: Scenario) -> RunResult:
    from . import completeness

    out = out_of(request, scenario)
    graph_spec(request, scenario, out)                     # a missing artifact: before any output
    log_dir = completeness.prepare_run_output(out, request.record)   # exists / read-only: before any node
    # from here the bag is this run's: how the run ends is written into it (sfc_bags.runend)
    try:
        result = _run_graph_nodes(request, scenario, out, log_dir)
    except KeyboardInterrupt:
        _record_run_end(request, out, "interrupted", "interrupted (Ctrl-C or SIGTERM of the run)")
        raise
    except Exception as exc:
        _record_run_end(request, out, "stopped", str(exc))
        raise
    if result.verdict.controller_lost:
        _record_run_end(request, out, "stopped", result.verdict.controller_lost, result.verdict.label(),
                        result.verdict.restarts)
    else:
        _record_run_end(request, out, "completed", f"{scenario.max_steps} plant steps in {result.wall_s:.1f} s wall",
                        result.verdict.label(), result.verdict.restarts)
    return result


def _record_run_end(request: RunRequest, out: str, end: str, detail: str, verdict: str = "",
                    restarts=()) -> None:
    """How the run ended, into its bag's metadata.yaml (when it has a bag with one)."""
    if not request.record:
        return
    from sfc_bags.runend import record_run_end

    try:
        record_run_end(out, end, detail, verdict or "none: the run did not complete", restarts)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EROFS, errno.EDQUOT):
            return                           # the recorder's own line has said it: the disk takes nothing more
        print(f"sfc run: could not record how the run ended in {out}/metadata.yaml: {exc}", file=sys.stderr)
    except ValueError as exc:                # its metadata unreadable: said, not fatal
        print(f"sfc run: could not record how the run ended in {out}/metadata.yaml: {exc}", file=sys.stderr)


def _run_graph_nodes(request: RunRequest, scenario: Scenario, out: str, log_dir: str) -> RunResult:
    """The nodes of the run, its bag checked and judged (see :func:`_run_graph`)."""
    from sfc_contract.authority import fresh_key_file
    from sfc_contract.loop_auth import provision_keyrings
    from sfc_ros.launcher import Graph

    from . import completeness

    # command authority (docs/authority.md): a fresh key per run (mode 0600) in the run's log
    # directory, held by the plant and the one controller it accepts; producer authentication: a
    # key ring per node (mode 0600) with its own key and its producers' only, fresh per run
    # (recorder.keyring: every producer's, to check the bag)
    rings = provision_keyrings(log_dir, roles=("plant", "estimator", "mpc", "recorder"))
    spec = graph_spec(request, scenario, out, fresh_key_file(os.path.join(log_dir, "authority.key")), rings)
    # the plant's checkpoint (sfc_plant.checkpoint), where its restart resumes: this run's own; and
    # its end waits for its outlet's readers (a restarted recorder taking the plant's history)
    spec = spec.with_parameters("plant", checkpoint_file=os.path.join(log_dir, PLANT_CHECKPOINT),
                                exit_wait_for_readers_s=PLANT_EXIT_WAIT_S)
    if request.network is None and any(f.action == "kill_node" for f in request.faults):
        # the step watcher of --kill (sfc_experiments.steps) is one more outlet reader the plant's
        # start-up waits for by name: a watcher that came up late would see the run's steps late
        from .steps import WATCH_NODE

        gate = spec.node("plant").parameters
        spec = spec.with_parameters(
            "plant", startup_min_outlet_subscribers=int(gate["startup_min_outlet_subscribers"]) + 1,
            startup_outlet_subscriber_nodes=",".join(
                n for n in (gate["startup_outlet_subscriber_nodes"], WATCH_NODE) if n))
    solver = requested_solver(spec)
    from .faults import LocalFaults

    t0 = time.monotonic()
    network = request.network(request) if request.network is not None else None
    unfinished: tuple = ()
    restarts: list = []
    local = None
    try:
        local = LocalFaults(request.faults, request.domain_id)
        with Graph(request.domain_id, log_dir) as graph:
            local.attach(graph)
            codes = _drive(graph, spec, network, request, t0, log_dir, restarts)
        # a fault the run ended before it happened in full
        unfinished = tuple(network.unfinished()) if network is not None else ()
        unfinished += local.unfinished()
    finally:
        if local is not None:
            local.close()
        if network is not None:
            network.close()
    wall = time.monotonic() - t0
    # the bag is read through every producer's key (sfc_experiments.authenticated): its forged
    # samples (a rogue's, kept as evidence) count in no KPI; the open-loop node signs nothing
    keyring = "" if request.open_loop else rings["recorder"]
    lines = tuple(r.line() for r in restarts)
    result = RunResult(request=request, scenario=scenario, verdict=judge(unfinished_faults=unfinished, restarts=lines),
                       bag=out if request.record else "", logs=log_dir, wall_s=wall, exit_codes=codes,
                       keyring=keyring, requested_solver=solver, restarts=tuple(restarts))
    lost = _controller_lost(graph, spec, codes)
    if lost:
        result.verdict = judge(controller_lost=f"plant: {lost}; logs in {log_dir}", unfinished_faults=unfinished,
                               restarts=lines)
        return result
    if codes.get(spec.end_role) != 0:
        raise RuntimeError(f"{spec.end_role} exited with {codes.get(spec.end_role)}; logs in {log_dir}")
    if not request.record:                  # no bag: nothing to check or analyse
        return result
    from .alarms import alarms_in_bag
    from .kpi import bag_kpis, kpis_from_bag

    # an authority alarm during the run (a rogue on an input or /sfc/setpoint, forged or replayed
    # samples refused, a second /clock) and every control step's messages in the bag
    result.alarms = alarms_in_bag(out)
    restarted: dict = {}
    for r in restarts:
        restarted[r.role] = restarted.get(r.role, 0) + 1
    result.completeness = completeness.check_bag(out, scenario.max_steps, keyring, restarts=restarted)
    if result.completeness.complete or request.allow_incomplete:
        kpis = kpis_from_bag(out, scenario.d90_max_m, keyring, solver) if request.analyze \
            else bag_kpis(out, keyring, solver)
        if not kpis:
            raise RuntimeError(f"{out}: no MPC diagnostics recorded, so no control KPIs")
        result.completeness.mark(kpis)
        kpis["wall_s"] = wall
        result.kpis = kpis
    result.verdict = judge(result.kpis, result.completeness, result.alarms, allow_holds=request.allow_holds,
                           allow_incomplete=request.allow_incomplete, unfinished_faults=unfinished, restarts=lines)
    return result


#: a node's exit code that a restart would only repeat: its own one-line refusal (a configuration
#: error, the recorder's full disk; sfc_ros.run): the run fails at once
NO_RESTART_EXIT = 2


def _drive(graph, spec, network, request: RunRequest, t0: float, log_dir: str, restarts: list) -> dict:
    """Start the nodes in order, wait for the end node, stop the others: the exit codes. A node
    that dies before the end node is restarted when its role's policy allows it (appended to
    ``restarts``, one line on stdout), else the run fails with its log's end."""
    from sfc_contract.graph import restartable_env

    from . import completeness
    from .request import Restart

    for node in spec.nodes:      # start order; the plant (last) gates step 0 itself
        if node.role == "bridge":
            from sfc_foxglove.process import start_bridge

            _, url = start_bridge(graph, **node.parameters)
            print(f"live view: open Foxglove -> Open connection -> Foxglove WebSocket -> {url} "
                  "(layout: sfc_foxglove/layouts/sfc_plant.json)", flush=True)
        elif network is not None:   # a signal during its start-up waits for it (hold_signals)
            graph.start_spec(node, **network.placement(node.role))
        else:                       # a node restarted when it dies: a short DDS lease (its ghost)
            graph.start_spec(node, env=restartable_env() if node.restart.restart else None)
    deadline = t0 + request.timeout_s
    last_report = t0
    policies = {n.role: n.restart for n in spec.nodes}
    restarted_at: dict = {}                 # name -> monotonic times of its restarts
    due: dict = {}                          # name -> (monotonic time its restart is due, when it died)
    while True:
        end = graph.node(spec.end_role)     # a restarted end node is a new process
        if not end.alive() and not (end.name in due or _killed_restartable(end, policies, restarted_at)):
            break
        if time.monotonic() > deadline:
            raise TimeoutError(f"closed loop did not finish in {request.timeout_s} s; logs in {log_dir}")
        if network is not None and end.alive():
            network.tick(end)
        for node in list(graph.nodes):
            if node.alive() or (node is end and node.name not in due
                                and not _killed_restartable(node, policies, restarted_at)):
                continue
            if network is not None and network.remote(node):    # the other host's: the plant must notice
                continue
            now = time.monotonic()
            if node.name in due:
                if now >= due[node.name][0]:
                    died = due.pop(node.name)[1]
                    new = graph.restart(node.name)
                    restarted_at.setdefault(node.name, []).append(now)
                    restarts.append(Restart(node.name, new.incarnation, node.popen.returncode, died - t0, now - t0))
                    if not request.quiet:
                        print(f"  restart: {restarts[-1].line()}", flush=True)
                continue
            policy = policies.get(node.name)
            if (policy is None or node.popen.returncode == NO_RESTART_EXIT
                    or not policy.allows(restarted_at.get(node.name, ()), now)):
                raise completeness.node_failure(node)     # the recorder's disk full: exit 2
            due[node.name] = (now + policy.delay_s, now)
        if time.monotonic() - last_report > 10 and not request.quiet:
            last_report = time.monotonic()
            print(f"  ... {last_report - t0:.0f} s wall", flush=True)
        time.sleep(0.2)
    # a death the run's end came before the restart of: restarted now, so that every restart the
    # policy called for happens and the verdict names it (the new process is stopped with the rest)
    for name, (_, died) in due.items():
        code = graph.node(name).popen.returncode
        new = graph.restart(name)
        restarts.append(Restart(name, new.incarnation, code, died - t0, time.monotonic() - t0))
        if not request.quiet:
            print(f"  restart: {restarts[-1].line()} (the run had ended)", flush=True)
    _wait_for_recorder_recovery(graph, restarts, request.quiet)
    return graph.stop(last=spec.stop_last)   # the recorder gets what the others send to the end


#: the restarted recorder's line once it has written what it missed (sfc_bags.recorder_node)
RECORDER_RECOVERED_MARK = "continued the bag:"
RECORDER_RECOVERY_WAIT_S = 30.0


def _wait_for_recorder_recovery(graph, restarts, quiet: bool) -> None:
    """A recorder restarted during the run takes what it missed from the writers' history, which
    goes with their processes: the others are stopped only once it has said it is done (at most
    RECORDER_RECOVERY_WAIT_S)."""
    n = sum(r.role == "recorder" for r in restarts)
    if not n:
        return
    try:
        rec = graph.node("recorder")
    except KeyError:
        return
    deadline = time.monotonic() + RECORDER_RECOVERY_WAIT_S
    while rec.alive() and rec.output().count(RECORDER_RECOVERED_MARK) < n and time.monotonic() < deadline:
        time.sleep(0.1)
    if rec.output().count(RECORDER_RECOVERED_MARK) < n and not quiet:
        print(f"  the restarted recorder did not finish taking the writers' history within "
              f"{RECORDER_RECOVERY_WAIT_S:g} s", flush=True)


#: the plant's checkpoint file in the run's log directory
PLANT_CHECKPOINT = "plant.checkpoint"
#: the plant's longest wait at its end for its outlet's readers (sfc_plant.config)
PLANT_EXIT_WAIT_S = 30.0


def _killed_restartable(node, policies, restarted_at) -> bool:
    """The end node (the plant) ends the run when it exits; killed by a signal (a crash, SIGKILL,
    the OOM killer) it is restarted instead when its policy allows (it resumes from its checkpoint)."""
    policy = policies.get(node.name)
    rc = node.popen.poll()
    return (rc is not None and rc < 0 and policy is not None
            and policy.allows(restarted_at.get(node.name, ()), time.monotonic()))


def _controller_lost(graph, spec, codes) -> str:
    """The plant's line when it ended the run because its controller was lost, else ''."""
    from sfc_plant.lockstep import EXIT_CONTROLLER_LOST

    if spec.end_role != "plant" or codes.get("plant") != EXIT_CONTROLLER_LOST:
        return ""
    said = [ln.split("]: ", 1)[-1] for ln in graph.node("plant").output().splitlines() if CONTROLLER_LOST_MARK in ln]
    return said[-1] if said else "its controller was lost"
