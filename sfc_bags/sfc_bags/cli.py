"""`sfc record`, `sfc replay`, `sfc analyze` (each takes argv, returns an exit code).

Bad bags and bad output paths give one line ``sfc <cmd>: <file>: <problem>`` on stderr and exit
code 2. ``sfc analyze`` prints the control KPIs through the experiment layer (``sfc_experiments.kpi``,
imported only when the bag holds MPC diagnostics: sfc_bags does not depend on sfc_cli).
"""
from __future__ import annotations

import argparse
import sys

from sfc_contract import argtypes
from sfc_contract.outputs import OutputError

from .config import COMPRESSION_CHOICES, RecorderConfig
from .reader import BagError


def _err(cmd: str, msg) -> int:
    print(f"sfc {cmd}: {msg}", file=sys.stderr)
    return 2


def record_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sfc record", description=(
        "Record topics of the running ROS graph into a rosbag2 bag (MCAP storage) until Ctrl-C."))
    ap.add_argument("--out", default="", help="bag directory to create (default bags/runs/run_<UTC>)")
    ap.add_argument("--topics", nargs="*", default=[], help="explicit topics (default: all)")
    ap.add_argument("--regex", default="", help="record only topics matching this regex")
    d = RecorderConfig()
    ap.add_argument("--exclude", default=d.exclude_regex, help="never record these (regex)")
    ap.add_argument("--compression", choices=COMPRESSION_CHOICES, default=d.compression)
    ap.add_argument("--no-clock", action="store_true",
                    help="do not add /clock when --topics/--regex would not select it")
    ap.add_argument("--chunk-size", type=argtypes.int_in(1, 2**31 - 1), default=d.chunk_size_bytes,
                    help="chunk size [bytes]")
    ap.add_argument("--flush-interval", type=argtypes.positive_float, default=d.flush_interval_s,
                    help="max chunk age [s]")
    a = ap.parse_args(argv)
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter

    from sfc_ros.run import run_node

    from .recorder_node import RecorderNode
    from .writer import BagWriteError
    params = [Parameter("output_dir", value=a.out), Parameter("topics", value=a.topics or [""]),
              Parameter("topic_regex", value=a.regex), Parameter("exclude_regex", value=a.exclude),
              Parameter("compression", value=a.compression),
              Parameter("record_clock", value=not a.no_clock),
              Parameter("chunk_size_bytes", value=a.chunk_size),
              Parameter("flush_interval_s", value=float(a.flush_interval))]
    # the recorder node's main loop: Ctrl-C / SIGTERM finalise the bag, further signals during
    # the finalisation are ignored; file-system problems give one line and exit code 2
    return run_node(lambda: RecorderNode(parameter_overrides=params), "sfc record", args=[],
                    error_prefix="",
                    config_errors=(ValueError, TypeError, OSError, ParameterException),
                    run_errors=(ValueError, FileExistsError, BagWriteError),
                    on_exit=RecorderNode.close)


def replay_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sfc replay", description=(
        "Play a bag back onto its original topics (recorded QoS, /clock from the bag)."))
    ap.add_argument("bag", help="bag directory or .mcap file")
    ap.add_argument("--rate", type=argtypes.nonneg_float, default=1.0,
                    help="time factor: 1 recorded pace, 10 ten times faster, 0 as fast as possible")
    ap.add_argument("--topics", nargs="*", default=[], help="play only these topics")
    ap.add_argument("--start", type=argtypes.nonneg_float, default=0.0, help="start offset from bag start [s]")
    ap.add_argument("--end", type=argtypes.finite_float, default=-1.0, help="end offset from bag start [s]")
    ap.add_argument("--wait-subscribers", type=argtypes.nonneg_float, default=0.0,
                    help="wait up to this long for a subscriber on every topic [s]")
    ap.add_argument("--clock-from-log-time", action="store_true",
                    help="publish /clock from log times if the bag has no /clock")
    a = ap.parse_args(argv)
    if a.rate < 0:
        return _err("replay", f"--rate {a.rate} must be >= 0 (0 = as fast as possible)")
    if a.end >= 0 and a.end < a.start:
        return _err("replay", f"--end {a.end} is before --start {a.start}")
    from .reader import open_bag
    try:
        reader = open_bag(a.bag)
    except BagError as exc:
        return _err("replay", exc)
    if reader.truncated:
        print(f"sfc replay: warning: {reader.path}: {reader.problem}; playing the "
              f"{reader.message_count} recovered messages", file=sys.stderr)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from .replay_node import ReplayNode
    params = [Parameter("bag", value=a.bag), Parameter("rate", value=float(a.rate)),
              Parameter("topics", value=a.topics or [""]),
              Parameter("start_offset_s", value=float(a.start)),
              Parameter("end_offset_s", value=float(a.end)),
              Parameter("wait_for_subscribers_s", value=float(a.wait_subscribers)),
              Parameter("clock_from_log_time", value=bool(a.clock_from_log_time))]
    rclpy.init()
    node = None
    try:
        node = ReplayNode(parameter_overrides=params)
        n = node.play()
        print(f"sfc replay: published {n} messages on {len(node.pubs)} topics", file=sys.stderr)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (BagError, ValueError, LookupError) as exc:
        return _err("replay", exc)
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def output_dir_problem(path) -> str | None:
    """Why ``path`` cannot be (or become) an output directory, or None."""
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{p}: exists and is not a directory"
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"{p}: {parent} is not a directory"
            break
    return None


def analyze_main(argv=None, kpi_lines=None, add_arguments=None) -> int:
    """``kpi_lines(bag, out_dir, args) -> list[str]``: the experiment layer's control KPIs for a bag
    with MPC diagnostics (``sfc analyze`` passes sfc_cli's; this package computes none itself);
    ``add_arguments(parser)``: its own options (in ``args``)."""
    ap = argparse.ArgumentParser(prog="sfc analyze", description=(
        "Turn a bag into tidy tables (one per topic), PNG figures and a summary; with MPC "
        "diagnostics in the bag also the control KPIs."))
    ap.add_argument("bag", help="bag directory or .mcap file")
    ap.add_argument("--out", default=None, help="output directory (default <bag>/analysis)")
    ap.add_argument("--format", choices=["csv", "parquet"], default="csv")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--strict", action="store_true", help="a truncated bag is an error")
    ap.add_argument("--force", action="store_true",
                    help="replace an existing --out directory that is not an earlier analysis")
    ap.add_argument("--allow-cut", action="store_true",
                    help="control KPIs also of a run that did not complete (its metadata.yaml says it was "
                         "stopped or interrupted): over the steps it ran, marked")
    if add_arguments is not None:
        add_arguments(ap)
    a = ap.parse_args(argv)
    from .analyze import DIAG, analyze
    from .reader import open_bag
    if a.out is not None and (problem := output_dir_problem(a.out)):
        return _err("analyze", problem)
    try:
        reader = open_bag(a.bag)
        if reader.truncated:
            if a.strict:
                return _err("analyze", f"{reader.path}: {reader.problem}")
            print(f"sfc analyze: warning: {reader.path}: {reader.problem}; analysing the "
                  f"{reader.message_count} recovered messages", file=sys.stderr)
        for warning in reader.warnings:
            print(f"sfc analyze: warning: {warning}", file=sys.stderr)
        run_end = reader.run_end
        cut = bool(run_end) and run_end["end"] != "completed"
        lines = []
        if run_end:
            lines.append(f"run: {run_end['end']}{' - ' + run_end['detail'] if run_end['detail'] else ''}")
            lines.append(f"verdict of the run: {run_end['verdict']}")
            lines.extend(f"restart: {r}" for r in run_end.get("restarts", ()))
        else:
            lines.append("run: how it ended is not recorded (not a bag of sfc run, or its run was killed outright)")

        def kpis(summ, tmp_dir):        # written into the analysis before it is renamed
            if summ.has_topic(DIAG) and kpi_lines is not None:
                if cut and not a.allow_cut:
                    lines.append(f"control KPIs: none -- the run was {run_end['end']} before its end, so KPIs "
                                 "over the steps it ran would pass for the run's (--allow-cut computes them, marked)")
                    return
                if cut:
                    lines.append(f"control KPIs of a run {run_end['end']} before its end (--allow-cut):")
                lines.extend(kpi_lines(a.bag, tmp_dir, a))

        summ, tabs, figs = analyze(a.bag, a.out, fmt=a.format, make_figures=not a.no_figures,
                                   force=a.force, extra=kpis)
        lines = summ.lines() + lines
    except (BagError, ValueError) as exc:
        return _err("analyze", exc)
    except OutputError as exc:   # the output directory: not writable, in the way, disk full
        return _err("analyze", exc)
    except OSError as exc:
        where = exc.filename if exc.filename else (a.out or a.bag)
        return _err("analyze", f"{where}: {exc.strerror or exc}")
    print("\n".join(lines))
    print(f"wrote {len(tabs)} tables and {len(figs)} figures under {summ.out_dir}")
    return 0
