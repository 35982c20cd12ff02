"""`sfc` -- the project's one user-facing command.

Each subcommand lives in the package that owns the work; this module only dispatches, importing the
target lazily so that `sfc --help` is instant and a torch-free command never imports torch.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys

# name -> (module:function taking argv and returning an exit code, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("sfc_plant.sim.cli:main", "run the plant simulator open loop on an input schedule CSV"),
    "generate": ("sfc_training.cli:generate_main", "generate a NARX training dataset from the simulator"),
    "train": ("sfc_training.cli:train_main", "train an NN, CQR or BLL surrogate (torch)"),
    "evaluate": ("sfc_training.cli:evaluate_main", "evaluate surrogates: the paper's Table 1 side by side"),
    "run": ("sfc_cli.run:main", "run the closed loop (plant, estimator, MPC, recorder) as ROS 2 nodes"),
    "record": ("sfc_bags.cli:record_main", "record topics of a running graph into a rosbag2 MCAP bag"),
    "replay": ("sfc_bags.cli:replay_main", "play a recorded bag back onto its topics"),
    "analyze": ("sfc_cli.analyze:main", "turn a bag into tables, figures and control KPIs"),
    "repair": ("sfc_bags.repair:main", "rewrite a killed (truncated) bag into a complete one"),
    "bench": ("sfc_bench.runner:main", "run the benchmarks and print 'name: value unit' lines"),
    "operator": ("sfc_cli.operator:main", "operator commands to a running plant (sfc operator mode manual --key FILE)"),
    "sweep": ("sfc_cli.sweep:main", "run a closed-loop case study for several models and tabulate it"),
    "new-controller": ("sfc_cli.new_controller:main",
                       "write a controller package of your own from the example PID (docs/controllers.md)"),
}

#: the plain Python packages of the checkout (not ROS packages: not in sfc_contract.paths.SOURCE_DIRS)
PLAIN_PACKAGES = ("sfc_experiments", "sfc_cli", "sfc_bench", "sfc_case_study2")


def _source_root() -> str:
    """The checkout this command runs from: sfc_contract.paths.source_root(), the one place that
    knows it (bin/sfc puts sfc_contract on the path; '' for an installed copy)."""
    from sfc_contract.paths import source_root

    root = source_root()
    return str(root) if root is not None else ""


ROOT = _source_root()


def ensure_source_path() -> None:
    """Make the source packages importable when running from a checkout without sourcing."""
    from sfc_contract.paths import SOURCE_DIRS

    if not ROOT:
        return
    for sub in sorted(set(SOURCE_DIRS.values())) + list(PLAIN_PACKAGES):
        path = os.path.join(ROOT, sub)
        if os.path.isdir(path) and path not in sys.path:
            sys.path.append(path)


def resolve(target: str):
    module_name, func_name = target.split(":")
    module = importlib.import_module(module_name)
    return getattr(module, func_name)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sfc",
        description="Slug flow crystallizer under uncertainty-aware multi-stage MPC, on ROS 2 Jazzy.",
        epilog="Run 'sfc COMMAND --help' for the options of a command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        from sfc_contract.names import did_you_mean

        print(f"sfc: unknown command '{name}'{did_you_mean(name, SUBCOMMANDS)}; the commands are "
              f"{', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2                            # sfc_experiments.exits.Exit.CONFIG (not importable yet)
    ensure_source_path()
    from sfc_cli import argcheck
    from sfc_experiments.exits import Exit

    argcheck.install()                      # every parser of this process: one-line errors

    # SIGTERM stops a command like Ctrl-C (KeyboardInterrupt): its temporary outputs are removed
    if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    target, _ = SUBCOMMANDS[name]
    try:
        func = resolve(target)
    except (ImportError, AttributeError) as exc:
        print(f"sfc {name}: not available in this build ({exc})", file=sys.stderr)
        return int(Exit.CONFIG)
    try:
        code = func(rest)
    except KeyboardInterrupt:
        print(f"sfc {name}: interrupted", file=sys.stderr)
        return int(Exit.INTERRUPTED)
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
