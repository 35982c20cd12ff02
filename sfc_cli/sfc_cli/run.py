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
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from sfc_bags.reader import BagError
from sfc_cli import completeness, two_hosts
from sfc_cli.alarms import EXIT_ALARM, AlarmSummary, alarms_in_bag
from sfc_contract import paths
from sfc_contract.authority import fresh_key_file
from sfc_contract.graph import GraphSpec, closed_loop_graph
from sfc_contract.loop_auth import provision_keyrings
from sfc_contract.outputs import OutputError
from sfc_contract.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from sfc_ros.launcher import Graph

#: the plant's exit code when its controller was gone longer than controller_lost_timeout_s
#: (sfc_plant.lockstep.EXIT_CONTROLLER_LOST)
PLANT_EXIT_CONTROLLER_LOST = 4
#: sfc run's exit code then (4 is an authority alarm's, sfc_cli.alarms.EXIT_ALARM)
EXIT_CONTROLLER_LOST = 5


class ControllerLost(RuntimeError):
    """The plant ended the run: its controller was gone (sfc run exits with 5)."""


def scenario_from_args(args) -> Scenario:
    """The scenario named by --scenario with the command line's overrides."""
    scenario = load_scenario(args.scenario)
    return scenario.with_overrides(
        seed=args.seed, control_steps=args.steps, warmup_steps=args.warmup_steps,
        lockstep_timeout_s=args.lockstep_timeout,
        d90_max_m=None if args.d90_max_um is None else args.d90_max_um * 1e-6)


def graph_spec(args, scenario: Scenario, authority_key_file: str = "", keyrings=None) -> GraphSpec:
    """The graph of this run (sfc_contract.graph, the one the launch file starts)."""
    return closed_loop_graph(scenario, args.model, model_path=args.model_path, output_dir=args.out,
                             record=args.record, live=getattr(args, "live", False),
                             live_port=getattr(args, "live_port", 8765),
                             live_address=getattr(args, "live_address", "127.0.0.1"),
                             open_loop=getattr(args, "open_loop", False),
                             authority_key_file=authority_key_file, authority_keyrings=keyrings)


def run_closed_loop(args) -> dict:
    scenario = scenario_from_args(args)
    open_loop = getattr(args, "open_loop", False)
    if open_loop:
        from sfc_mpc_node.open_loop_config import MAX_PLAN_STEPS

        if scenario.control_steps > MAX_PLAN_STEPS:
            raise ValueError(f"--open-loop plans all {scenario.control_steps} control steps at once: at most "
                             f"{MAX_PLAN_STEPS}")
    graph_spec(args, scenario)                               # a missing artifact: before any output
    log_dir = completeness.prepare_run_output(args.out, args.record)   # exists / read-only: before any node
    # command authority (docs/authority.md): a fresh key per run (mode 0600) in the run's log
    # directory, held by the plant and the one controller it accepts
    os.makedirs(log_dir, exist_ok=True)
    # producer authentication (docs/authority.md): a key ring per node (mode 0600) with its own key
    # and its producers' only, fresh per run (recorder.keyring: every producer's, to check the bag)
    rings = provision_keyrings(log_dir, roles=("plant", "estimator", "mpc", "recorder"))
    spec = graph_spec(args, scenario, fresh_key_file(os.path.join(log_dir, "authority.key")), rings)
    t0 = time.monotonic()
    hosts, faults = two_hosts.open_from_args(args)    # --two-hosts: two network namespaces
    with two_hosts.closing(hosts), Graph(args.domain_id, log_dir) as graph:
        procs = {}
        for node in spec.nodes:      # start order; the plant (last) gates step 0 itself
            if node.role == "bridge":
                from sfc_foxglove.process import start_bridge

                procs["bridge"], url = start_bridge(graph, **node.parameters)
                print(f"live view: open Foxglove -> Open connection -> Foxglove WebSocket -> {url} "
                      "(layout: sfc_foxglove/layouts/sfc_plant.json)", flush=True)
            else:   # a signal during its start-up waits for it (hold_signals)
                procs[node.role] = graph.start_spec(node, **(hosts.placement(node.role) if hosts else {}))
        end = procs[spec.end_role]
        deadline = t0 + args.timeout
        last_report = t0
        while end.alive():
            if time.monotonic() > deadline:
                raise TimeoutError(f"closed loop did not finish in {args.timeout} s; logs in {log_dir}")
            if faults:
                faults.tick(hosts, end)
            for node in graph.nodes:
                if node is not end and not node.alive():
                    if hosts and hosts.remote(node):    # the other host's: the plant must notice
                        continue
                    raise completeness.node_failure(node)     # the recorder's disk full: exit 2
            if time.monotonic() - last_report > 10 and not args.quiet:
                last_report = time.monotonic()
                print(f"  ... {last_report - t0:.0f} s wall", flush=True)
            time.sleep(0.2)
        codes = graph.stop(last=spec.stop_last)   # the recorder gets what the others send to the end
    wall = time.monotonic() - t0
    if codes.get(spec.end_role) == PLANT_EXIT_CONTROLLER_LOST and spec.end_role == "plant":
        said = [ln.split("]: ", 1)[-1] for ln in graph.node("plant").output().splitlines() if " lost: " in ln]
        raise ControllerLost(f"plant: {said[-1] if said else 'its controller was lost'}; logs in {log_dir}")
    if codes.get(spec.end_role) != 0:
        raise RuntimeError(f"{spec.end_role} exited with {codes.get(spec.end_role)}; logs in {log_dir}")
    # the bag is read through every producer's key (sfc_cli.authenticated): its forged samples (a
    # rogue's, kept as evidence) count in no KPI; the open-loop node signs nothing to verify
    return {"bag": args.out, "wall_s": wall, "exit_codes": codes, "logs": log_dir,
            "scenario": scenario, "keyring": "" if open_loop else rings["recorder"]}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO,
                        help="scenario name (sfc_bringup/scenarios/<name>.yaml) or YAML path "
                             f"(default {DEFAULT_SCENARIO})")
    parser.add_argument("--model", choices=("nn", "cqr", "bll"), default="cqr", help="surrogate in the MPC")
    parser.add_argument("--model-path", default="", help="artifact JSON (default sfc_mpc_node/models/<model>.json)")
    parser.add_argument("--steps", type=int, default=None, help="control steps (default: the scenario's)")
    parser.add_argument("--warmup-steps", type=int, default=None,
                        help="samples before the controller is on (default: the scenario's)")
    parser.add_argument("--d90-max-um", type=float, default=None,
                        help="soft upper bound on d90 [um] (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=None, help="plant seed (default: the scenario's)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("SFC_DOMAIN_ID", "91")),
                        help="private ROS_DOMAIN_ID of the run")
    parser.add_argument("--lockstep-timeout", type=float, default=None,
                        help="wall s the plant waits per step (default: the scenario's)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="wall s budget for the whole run")
    parser.add_argument("--no-record", dest="record", action="store_false", help="do not record a bag")
    parser.add_argument("--live", action="store_true",
                        help="also start the Foxglove bridge (sfc_foxglove) and print the URL to open")
    parser.add_argument("--live-port", type=int, default=8765, help="bridge port with --live (0 = any free port)")
    parser.add_argument("--live-address", default="127.0.0.1", help="bridge bind address with --live")
    parser.add_argument("--open-loop", action="store_true",
                        help="open_loop_node instead of mpc_node: the MPC problem solved once over the run, the "
                             "plan applied blindly (the paper's open loop)")
    two_hosts.add_arguments(parser)
    parser.add_argument("--quiet", action="store_true")


def no_record_summary(result: dict, scenario: Scenario) -> str:
    """What ``sfc run --no-record`` prints at the end: the steps run, no bag, no KPIs."""
    return (f"sfc run: steps 0..{scenario.max_steps} ({scenario.warmup_steps} warm-up, "
            f"{scenario.control_steps} control) in {result['wall_s']:.1f} s wall; no bag "
            f"(--no-record), so no KPIs; logs in {result['logs']}")


def bad_input(args) -> str | None:
    """The problem of a command line that cannot give a run, found before any node starts (one line
    naming it), or None: a ROS_DOMAIN_ID outside 0..232, a --model-path that is missing or not an
    artifact of --model (random bytes made the MPC die and the run wait 120 s for it), an --out that
    exists (a bag or any other file; with --no-record only a non-directory is in the way)."""
    if not 0 <= int(args.domain_id) <= 232:
        return f"--domain-id {args.domain_id}: a ROS_DOMAIN_ID is 0 to 232"
    model_path = args.model_path or str(paths.model_path(args.model))
    from sfc_mpc_node.surrogate.artifact import load_artifact

    try:
        art = load_artifact(model_path)
    except ValueError as exc:
        return f"--model-path: {exc}"
    if art.kind != args.model:
        return f"--model-path {model_path}: holds a {art.kind!r} artifact, --model is {args.model!r}"
    if os.path.lexists(args.out) and (args.record or not os.path.isdir(args.out)):
        what = "a directory" if os.path.isdir(args.out) else "a file"
        return f"--out {args.out}: exists ({what}); choose another --out"
    return None


def default_out(prefix: str) -> str:
    return str(paths.runs_dir() / f"{prefix}_{time.strftime('%Y%m%d-%H%M%S')}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sfc run", description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--out", default="",
                        help="bag directory to write (default bags/runs/<scenario>_<model>_<time>)")
    parser.add_argument("--json", action="store_true", help="print the KPIs as JSON")
    parser.add_argument("--allow-holds", action="store_true",
                        help="accept steps where the plant held its previous setpoint (lockstep misses); by "
                             "default any applied flows not from the MPC or its fallback (a hold, another "
                             "source) give a warning and exit code 3")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="compute the KPIs from a bag missing some steps' messages (marked "
                             "complete: false with the missing counts) instead of exit code 3")
    args = parser.parse_args(argv)
    try:
        scenario = scenario_from_args(args)
    except ValueError as exc:
        print(f"sfc run: {exc}", file=sys.stderr)
        return 2
    args.out = args.out or default_out(f"{scenario.name}_{args.model}{'_open_loop' if args.open_loop else ''}")
    problem = bad_input(args)
    if problem is not None:          # before any node starts: one line, exit 2
        print(f"sfc run: {problem}", file=sys.stderr)
        return 2
    try:
        result = run_closed_loop(args)
        if not args.record:      # no bag: nothing to check or analyse
            print(no_record_summary(result, scenario))
            return 0
        # an authority alarm during the run (a rogue on an input or /sfc/setpoint, forged or replayed
        # samples refused, a second /clock) ends the run with EXIT_ALARM, before any other code
        alarms = alarms_in_bag(result["bag"]) if args.record else AlarmSummary()
        # every control step's messages in the bag (sfc_cli.completeness), else exit 3
        check = completeness.check_bag(result["bag"], scenario.max_steps, result["keyring"]) \
            if args.record else None
        if check is not None and not check.complete and not args.allow_incomplete:
            for line in check.lines() + alarms.lines():
                print(f"sfc run: {line}", file=sys.stderr)
            print(f"sfc run: {result['bag']} is incomplete: no KPIs (--allow-incomplete to "
                  "compute them anyway)", file=sys.stderr)
            return EXIT_ALARM if alarms.any else 3
        from sfc_cli.kpi import format_kpis, kpis_from_bag

        kpis = kpis_from_bag(result["bag"], scenario.d90_max_m, result["keyring"])
    except ControllerLost as exc:
        print(f"sfc run: {exc}", file=sys.stderr)
        return EXIT_CONTROLLER_LOST
    except (OutputError, BagError) as exc:     # the output directory or the bag: exit 2
        print(f"sfc run: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, FileExistsError, RuntimeError, TimeoutError, ValueError) as exc:
        print(f"sfc run: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:                       # e.g. the analysis: disk full
        print(f"sfc run: {exc.filename or args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if check is not None:
        check.mark(kpis)
    kpis["wall_s"] = result["wall_s"]
    print(json.dumps(kpis, indent=2) if args.json else "\n".join(
        [format_kpis(args.model, kpis)] + (check.table_lines() if check is not None else [])))
    print(f"bag: {result['bag']}")
    from sfc_cli.kpi import applied_warnings  # what the plant applied: the controller's only

    warnings = applied_warnings(kpis, allow_holds=args.allow_holds)
    for line in warnings:
        print(f"sfc run: WARNING: {line}", file=sys.stderr)
    for line in alarms.lines():
        print(f"sfc run: {line}", file=sys.stderr)
    if alarms.any:
        return EXIT_ALARM
    return 3 if warnings else 0
