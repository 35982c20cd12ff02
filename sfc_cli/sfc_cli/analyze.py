"""`sfc analyze`: sfc_bags' tables, figures and summary of a bag, plus the control KPIs of the
experiment layer (sfc_experiments.kpi) when the bag holds MPC diagnostics (written as kpis.json),
the run's verdict as far as a bag alone tells it (sfc_experiments.verdict: authority alarms, held
or foreign steps, passed deadlines; the completeness check needs the run's step count, which
``sfc run`` knows) and the case-study figure (sfc_experiments.figures: figures/case_study.png)."""
from __future__ import annotations

import argparse

from sfc_bags.cli import analyze_main


def kpi_lines(bag, out_dir, figures: bool = True, keyring_file: str = "", requested_solver=None) -> list:
    from sfc_experiments import judge, kpi
    from sfc_experiments.alarms import alarms_in_bag

    kpis = kpi.bag_kpis(bag, keyring_file, requested_solver)
    kpi.write_kpis(kpis, out_dir)
    lines = kpi.summary_lines(kpis)
    if kpis:
        lines.append(f"verdict (from the bag alone): {judge(kpis, alarms=alarms_in_bag(bag)).label()}")
    if figures:
        from sfc_experiments.figures import bag_figures

        # out_dir may be the staging directory of the analysis: name the figure inside it
        lines += [f"control figure: {p.relative_to(out_dir)}"
                  for p in bag_figures(bag, out_dir, keyring_file)]
    return lines


def _keyring(path: str) -> str:
    from sfc_contract.loop_auth import KeyFileError, load_keyring

    try:
        load_keyring(path)
    except KeyFileError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--keyring", type=_keyring, default=None, metavar="FILE",
                        help="a key ring with the producers' keys (a run's recorder.keyring): the KPIs and "
                             "the control figure from the samples that verify only (the tables keep "
                             "every recorded one; docs/authority.md)")
    parser.add_argument("--mpc-solver", default=None, metavar="NAME",
                        help="the solver the run asked the MPC for (sfc run --mpc-solver; the node's "
                             "default if not given there): counts its solver fallbacks")


def main(argv=None) -> int:
    return analyze_main(argv, add_arguments=add_arguments, kpi_lines=lambda bag, out_dir, args: kpi_lines(
        bag, out_dir, not args.no_figures, args.keyring or "", args.mpc_solver))
