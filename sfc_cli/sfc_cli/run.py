"""`sfc run`: one closed-loop experiment through ROS topics, recorded to MCAP and analysed.

The graph: sfc_plant (lockstep, owns /clock) -> sfc_estimator -> sfc_mpc_node -> /sfc/setpoint ->
plant, plus sfc_recorder writing every topic into a rosbag2 MCAP bag: the nodes, their parameter
files and the scenario's values on top, the start order and the end of the run are
``sfc_contract.graph.closed_loop_graph``'s, the same specification the launch file starts. The
experiment is a scenario of sfc_bringup/scenarios (default case_study_1, the paper's case study
1). After the run the bag is analysed: KPIs as in the paper's Table 2, tables and figures in
`<bag>/analysis/`. With --open-loop, sfc_mpc_node's
open_loop_node takes mpc_node's place: the MPC problem solved once over all the control steps and
the plan applied blindly (the paper's open loop; `sfc sweep --compare-open-loop` runs both).

This module only parses the command line into a :class:`sfc_experiments.RunRequest`, calls
:func:`sfc_experiments.run_experiment` and prints the result; the exit code is the verdict's
(:mod:`sfc_experiments.exits`, README "Exit codes").
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
from typing import Optional

from sfc_bags.reader import BagError
from sfc_cli import two_hosts_run
from sfc_contract import argtypes
from sfc_contract.outputs import OutputError
from sfc_contract.scenario import DEFAULT_SCENARIO
from sfc_experiments import ConfigError, Exit, RunRequest, RunResult, model_kinds, run_experiment, scenario_of
from sfc_experiments.api import controller_name, out_of
from sfc_experiments.request import Fault

#: the errors of a run that did not finish (exit 1) and of an output or bag that cannot be used (exit 2)
RUN_FAILED = (FileNotFoundError, FileExistsError, RuntimeError, TimeoutError)
#: every error a run can end with that the CLI reports in one line (anything else: a traceback)
EXPECTED = (ConfigError, OSError, RuntimeError, TimeoutError, BagError)
OUTPUT_FAILED = (OutputError, BagError)


def faults_from_args(args) -> tuple:
    """The faults of ``--link-down`` / ``--kill-side`` (sfc_experiments.request.Fault, at plant
    steps: sfc_cli.two_hosts_run); ConfigError for a fault option without --two-hosts, one that
    does not parse, or a loss outside 0 .. 100 %."""
    kills = kill_faults(getattr(args, "kill", None) or ())
    loss = float(getattr(args, "loss", 0.0) or 0.0)
    link_down, kill_side = getattr(args, "link_down", ""), getattr(args, "kill_side", "")
    if not getattr(args, "two_hosts", False):
        if loss or link_down or kill_side:
            raise ConfigError("--loss, --link-down and --kill-side need --two-hosts")
        return kills
    if not 0.0 <= loss < 100.0:
        raise ConfigError(f"--loss {loss:g}: a share of the packets in % (0 <= P < 100)")
    try:
        return two_hosts_run.parse_faults(link_down, kill_side) + kills
    except ValueError as exc:            # names the option and the forms it takes
        raise ConfigError(str(exc)) from None


KILL_FORM = "ROLE:STEP (SIGKILL the node of ROLE when the plant publishes step STEP, counted from 0 with the warm-up)"


def kill_faults(values) -> tuple:
    """The faults of ``--kill ROLE:STEP`` (repeatable): ConfigError naming the option for one that
    does not parse (the role and the step are checked against the run: sfc_experiments.api)."""
    out = []
    for text in values:
        role, _, step = str(text).partition(":")
        if not role.strip() or not step.strip().isdigit():
            raise ConfigError(f"--kill {text}: {KILL_FORM}")
        out.append(Fault("kill_node", f"--kill {text}", at_step=int(step), role=role.strip()))
    return tuple(out)


def network_from_args(args):
    """The API's network factory for ``--two-hosts`` (None without it): each run opens its own
    namespaces and applies its request's faults afresh (a sweep's runs each get them)."""
    if not getattr(args, "two_hosts", False):
        return None
    return functools.partial(two_hosts_run.TwoHostNetwork, loss_pct=float(args.loss), profile=args.dds_profile,
                             discovery=args.discovery)


def request_from_args(args, **changes) -> RunRequest:
    """The RunRequest of a parsed ``sfc run`` / ``sfc sweep`` command line (``changes`` on top)."""
    values = dict(
        scenario=args.scenario, model=getattr(args, "model", "cqr"), model_path=getattr(args, "model_path", ""),
        out=getattr(args, "out", ""), seed=args.seed, control_steps=args.steps, warmup_steps=args.warmup_steps,
        lockstep_timeout_s=args.lockstep_timeout,
        d90_max_m=None if args.d90_max_um is None else args.d90_max_um * 1e-6,
        mpc_solver=getattr(args, "mpc_solver", None), record=getattr(args, "record", True),
        live=getattr(args, "live", False), live_port=getattr(args, "live_port", 8765),
        live_address=getattr(args, "live_address", "127.0.0.1"), open_loop=getattr(args, "open_loop", False),
        controller=getattr(args, "controller", "") or "",
        controller_params_file=getattr(args, "controller_params", "") or "",
        domain_id=int(getattr(args, "domain_id", 91)), timeout_s=float(getattr(args, "timeout", 1800.0)),
        quiet=getattr(args, "quiet", False), allow_holds=getattr(args, "allow_holds", False),
        allow_incomplete=getattr(args, "allow_incomplete", False), faults=faults_from_args(args),
        network=network_from_args(args))
    values.update(changes)
    return RunRequest(**values)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO,
                        help="scenario name (sfc_bringup/scenarios/<name>.yaml) or YAML path "
                             f"(default {DEFAULT_SCENARIO})")
    parser.add_argument("--model", choices=model_kinds(), default="cqr", help="surrogate in the MPC")
    parser.add_argument("--model-path", default="", help="artifact JSON (default sfc_mpc_node/models/<model>.json)")
    parser.add_argument("--steps", type=argtypes.int_in(1, 10**15), default=None,
                        help="control steps (default: the scenario's)")
    parser.add_argument("--warmup-steps", type=argtypes.int_in(0, 10**15), default=None,
                        help="samples before the controller is on (default: the scenario's)")
    parser.add_argument("--d90-max-um", type=argtypes.positive_float, default=None,
                        help="soft upper bound on d90 [um] (default: the scenario's)")
    parser.add_argument("--seed", type=argtypes.seed, default=None,
                        help="plant seed (default: the scenario's)")
    parser.add_argument("--mpc-solver", default=None, metavar="NAME",
                        help="the MPC node's solver parameter (default: the node's; sfc_bringup/config/mpc.yaml)")
    parser.add_argument("--domain-id", type=argtypes.domain_id, default=int(os.environ.get("SFC_DOMAIN_ID", "91")),
                        help="private ROS_DOMAIN_ID of the run")
    parser.add_argument("--lockstep-timeout", type=argtypes.positive_float, default=None,
                        help="wall s the plant waits per step (default: the scenario's)")
    parser.add_argument("--timeout", type=argtypes.positive_float, default=1800.0,
                        help="wall s budget for the whole run")
    parser.add_argument("--no-record", dest="record", action="store_false", help="do not record a bag")
    parser.add_argument("--live", action="store_true",
                        help="also start the Foxglove bridge (sfc_foxglove) and print the URL to open")
    parser.add_argument("--live-port", type=argtypes.tcp_port, default=8765,
                        help="bridge port with --live (0 = any free port)")
    parser.add_argument("--live-address", default="127.0.0.1", help="bridge bind address with --live")
    parser.add_argument("--controller", default="", metavar="NAME|PKG/EXE",
                        help="a controller in the MPC's place: 'pid' (the example, sfc_pid_controller) or "
                             "PACKAGE/EXECUTABLE of an installed controller package built on "
                             "sfc_ros.controller.ControllerNode (docs/controllers.md); keys provisioned as the MPC's")
    parser.add_argument("--controller-params", default="", metavar="FILE",
                        help="a ROS 2 parameter file for --controller's node")
    parser.add_argument("--open-loop", action="store_true",
                        help="open_loop_node instead of mpc_node: the MPC problem solved once over the run, the "
                             "plan applied blindly (the paper's open loop)")
    two_hosts_run.add_arguments(parser)
    parser.add_argument("--kill", action="append", default=None, metavar="ROLE:STEP",
                        help="fault: SIGKILL the node of ROLE (plant, estimator, mpc, recorder, ...) when the plant "
                             "publishes step STEP; every role is restarted by its policy (the plant from its "
                             "checkpoint, the recorder into the same bag), the run goes on and its verdict names "
                             "the restart (repeatable)")
    parser.add_argument("--quiet", action="store_true")


def no_record_summary(result: RunResult) -> str:
    """What ``sfc run --no-record`` prints at the end: the steps run, no bag, no KPIs."""
    sc = result.scenario
    return (f"sfc run: steps 0..{sc.max_steps} ({sc.warmup_steps} warm-up, "
            f"{sc.control_steps} control) in {result.wall_s:.1f} s wall; no bag "
            f"(--no-record), so no KPIs; logs in {result.logs}")


def report(prog: str, result: RunResult, as_json: bool = False) -> int:
    """Print what ``sfc run`` prints of a result; its exit code (the verdict's)."""
    v = result.verdict
    for line in v.unfinished_faults:       # a fault the run ended before: exit 3 whatever else it gave
        print(f"{prog}: fault not completed: {line}", file=sys.stderr)
    if v.controller_lost:
        print(f"{prog}: {v.controller_lost}", file=sys.stderr)
        return int(v.exit_code)
    if not result.request.record:
        print(no_record_summary(result))
        return int(v.exit_code)
    check = result.completeness
    if not result.kpis:                     # an incomplete bag without --allow-incomplete
        for line in check.lines() + result.alarms.lines():
            print(f"{prog}: {line}", file=sys.stderr)
        print(f"{prog}: {result.bag} is incomplete: no KPIs (--allow-incomplete to compute them anyway)",
              file=sys.stderr)
        return int(v.exit_code)
    from sfc_experiments.kpi import format_kpis

    print(json.dumps(dict(result.kpis, verdict=v.to_dict()), indent=2) if as_json else "\n".join(
        [format_kpis(controller_name(result.request), result.kpis)] + check.table_lines()))
    print(f"bag: {result.bag}")
    for line in v.notes():                  # restarts: named, accepted
        print(line)
    for code, text in v.reasons:            # what the plant applied: the controller's only, ...
        if code == Exit.REJECTED and not text.startswith("incomplete") and \
                not any(line in text for line in v.unfinished_faults):
            print(f"{prog}: WARNING: {text}", file=sys.stderr)
    for line in result.alarms.lines():
        print(f"{prog}: {line}", file=sys.stderr)
    return int(v.exit_code)


def fail(prog: str, exc: BaseException) -> int:
    """The one line and the exit code of a run that raised one of the errors the CLI expects."""
    if isinstance(exc, ConfigError):
        print(f"{prog}: {exc}", file=sys.stderr)
        return int(Exit.CONFIG)
    if isinstance(exc, OUTPUT_FAILED):
        print(f"{prog}: {exc}", file=sys.stderr)
        return int(Exit.CONFIG)
    if isinstance(exc, RUN_FAILED):
        print(f"{prog}: {exc}", file=sys.stderr)
        return int(Exit.FAILED)
    if isinstance(exc, OSError):              # e.g. the analysis: disk full
        print(f"{prog}: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return int(Exit.CONFIG)
    raise exc


def main(argv: Optional[list] = None) -> int:
    parser = argparse.ArgumentParser(prog="sfc run", description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--out", default="",
                        help="bag directory to write (default bags/runs/<scenario>_<model>_<time>)")
    parser.add_argument("--json", action="store_true", help="print the KPIs and the verdict as JSON")
    parser.add_argument("--allow-holds", action="store_true",
                        help="accept steps where the plant held its previous setpoint (lockstep misses); by "
                             "default any applied flows not from the MPC or its fallback (a hold, another "
                             "source) give a warning and exit code 3")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="compute the KPIs from a bag missing some steps' messages (marked "
                             "complete: false with the missing counts) instead of exit code 3")
    args = parser.parse_args(argv)
    try:
        request = request_from_args(args)
        request = dataclasses.replace(request, out=out_of(request, scenario_of(request)))
        result = run_experiment(request)
    except EXPECTED as exc:
        return fail("sfc run", exc)
    return report("sfc run", result, args.json)
