"""`sfc run`: one closed-loop experiment through ROS topics, recorded to MCAP and analysed.

The graph: sfc_plant (lockstep, owns /clock) -> sfc_estimator -> sfc_mpc_node -> /sfc/setpoint ->
plant, plus sfc_recorder writing every topic into a rosbag2 MCAP bag. The experiment is a scenario
of sfc_bringup/scenarios (default case_study_1, the paper's case study 1), read through
sfc_contract.scenario exactly as the launch file reads it; each node gets its parameter file of
sfc_bringup/config and the scenario's values on top. After the run the bag is analysed: KPIs as in
the paper's Table 2, tables and figures in `<bag>/analysis/`. With --open-loop, sfc_mpc_node's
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
from sfc_contract import paths
from sfc_contract.authority import fresh_key_file
from sfc_contract.outputs import OutputError
from sfc_contract.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from sfc_ros.launcher import Graph, wait_for_subscribers

#: node -> (package, executable, parameter file of sfc_bringup/config)
NODES = {
    "recorder": ("sfc_bags", "recorder_node", "recorder.yaml"),
    "estimator": ("sfc_estimator", "estimator_node", "estimator.yaml"),
    "mpc": ("sfc_mpc_node", "mpc_node", "mpc.yaml"),
    "open_loop": ("sfc_mpc_node", "open_loop_node", "open_loop.yaml"),   # --open-loop: in the MPC's place
    "plant": ("sfc_plant", "plant_node", "plant.yaml"),
}
#: the node name (= controller_id) of each controller the plant may accept
CONTROLLER_NODES = {"mpc": "sfc_mpc_node", "open_loop": "sfc_open_loop"}
#: --open-loop: the plant waits this long for the answer to a step (the one planning solve comes first;
#: open_loop.yaml's plan_deadline_s is 120 s)
OPEN_LOOP_LOCKSTEP_TIMEOUT_S = 180.0


def scenario_from_args(args) -> Scenario:
    """The scenario named by --scenario with the command line's overrides."""
    scenario = load_scenario(args.scenario)
    return scenario.with_overrides(
        seed=args.seed, control_steps=args.steps, warmup_steps=args.warmup_steps,
        lockstep_timeout_s=args.lockstep_timeout,
        d90_max_m=None if args.d90_max_um is None else args.d90_max_um * 1e-6)


def node_parameters(scenario: Scenario, model: str, model_path: str, out: str,
                    record: bool = True, open_loop: bool = False) -> dict:
    """The single-value parameters of every node for a scenario (given after its parameter file);
    ``open_loop``: the open-loop node plans over the scenario's control steps."""
    model_path = model_path or str(paths.model_path(model))
    if not os.path.isfile(model_path):
        raise FileNotFoundError(f"surrogate artifact {model_path} not found "
                                f"(sfc train {model} ... or pass --model-path)")
    plant = dict(scenario.plant_parameters(),
                 startup_min_outlet_subscribers=2 if record else 1,
                 startup_min_setpoint_publishers=1,
                 startup_timeout_s=120.0, startup_settle_s=1.0, exit_linger_s=1.0)
    return {
        "plant": plant,
        "estimator": {"use_sim_time": True},
        "mpc": dict(scenario.mpc_parameters(), use_sim_time=True, model_path=model_path,
                    model_kind=model),
        "recorder": {"output_dir": out},
        "open_loop": dict(scenario.mpc_parameters(), use_sim_time=True, model_path=model_path,
                          model_kind=model, plan_steps=scenario.control_steps),
    }


def run_closed_loop(args) -> dict:
    scenario = scenario_from_args(args)
    open_loop = getattr(args, "open_loop", False)
    params = node_parameters(scenario, args.model, args.model_path, args.out, args.record, open_loop)
    if open_loop:
        from sfc_mpc_node.open_loop_config import MAX_PLAN_STEPS

        if scenario.control_steps > MAX_PLAN_STEPS:
            raise ValueError(f"--open-loop plans all {scenario.control_steps} control steps at once: at most "
                             f"{MAX_PLAN_STEPS}")
        params["plant"]["lockstep_timeout_s"] = max(scenario.lockstep_timeout_s, OPEN_LOOP_LOCKSTEP_TIMEOUT_S)
    if getattr(args, "live", False):   # the bridge subscribes to the outlet too: wait for all three
        params["plant"]["startup_min_outlet_subscribers"] += 1
    log_dir = completeness.prepare_run_output(args.out, args.record)   # exists / read-only: before any node
    # command authority (docs/authority.md): a fresh key per run (mode 0600) in the run's log
    # directory, held by the plant and the one controller it accepts
    controller = "open_loop" if open_loop else "mpc"
    os.makedirs(log_dir, exist_ok=True)
    params[controller]["authority_key_file"] = params["plant"]["authority_key_file"] = \
        fresh_key_file(os.path.join(log_dir, "authority.key"))
    params["plant"]["authority_controller"] = CONTROLLER_NODES[controller]
    t0 = time.monotonic()
    hosts, faults = two_hosts.open_from_args(args)    # --two-hosts: two network namespaces

    def start(graph, name):
        pkg, exe, cfg = NODES[name]
        return graph.start(name, pkg, exe, params[name],
                           params_files=[str(paths.bringup_file("config", cfg))],
                           hold_signals=True,    # a signal during its start-up waits for it
                           **(hosts.placement(name) if hosts else {}))

    with two_hosts.closing(hosts), Graph(args.domain_id, log_dir) as graph:
        if getattr(args, "live", False):
            from sfc_foxglove.process import start_bridge

            _bridge, url = start_bridge(graph, port=args.live_port, address=args.live_address)
            print(f"live view: open Foxglove -> Open connection -> Foxglove WebSocket -> {url} "
                  "(layout: sfc_foxglove/layouts/sfc_plant.json)", flush=True)
        if args.record:
            start(graph, "recorder")
        start(graph, "estimator")
        start(graph, "open_loop" if open_loop else "mpc")
        if args.record:
            # the MPC publishes its diagnostics topic once its NLP is built; the recorder must be on
            # it before step 0 (the plant itself waits for the outlet subscribers)
            (hosts.wait_for_subscribers if hosts else wait_for_subscribers)(
                args.domain_id, {"/sfc/mpc/diagnostics": 1}, timeout_s=120.0)
        plant = start(graph, "plant")
        t_plant = time.monotonic()
        deadline = t0 + args.timeout
        last_report = t0
        while plant.alive():
            if time.monotonic() > deadline:
                raise TimeoutError(f"closed loop did not finish in {args.timeout} s; logs in {log_dir}")
            if faults:
                faults.tick(hosts, time.monotonic() - t_plant)
            for node in graph.nodes:
                if node is not plant and not node.alive():
                    raise completeness.node_failure(node)     # the recorder's disk full: exit 2
            if time.monotonic() - last_report > 10 and not args.quiet:
                last_report = time.monotonic()
                print(f"  ... {last_report - t0:.0f} s wall", flush=True)
            time.sleep(0.2)
        codes = graph.stop(last=("recorder",))   # the recorder gets what the others send to the end
    wall = time.monotonic() - t0
    if codes.get("plant") != 0:
        raise RuntimeError(f"plant exited with {codes.get('plant')}; logs in {log_dir}")
    return {"bag": args.out, "wall_s": wall, "exit_codes": codes, "logs": log_dir,
            "scenario": scenario}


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
    try:
        result = run_closed_loop(args)
        if not args.record:      # no bag: nothing to check or analyse
            print(no_record_summary(result, scenario))
            return 0
        # every control step's messages in the bag (sfc_cli.completeness), else exit 3
        check = completeness.check_bag(result["bag"], scenario.max_steps) if args.record else None
        if check is not None and not check.complete and not args.allow_incomplete:
            for line in check.lines():
                print(f"sfc run: {line}", file=sys.stderr)
            print(f"sfc run: {result['bag']} is incomplete: no KPIs (--allow-incomplete to "
                  "compute them anyway)", file=sys.stderr)
            return 3
        from sfc_cli.kpi import format_kpis, kpis_from_bag

        kpis = kpis_from_bag(result["bag"], scenario.d90_max_m)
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
    return 3 if warnings else 0
