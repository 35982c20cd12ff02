"""`sfc analyze`: sfc_bags' tables, figures and summary of a bag, plus the control KPIs of the
experiment layer (sfc_cli.kpi) when the bag holds MPC diagnostics (written as kpis.json) and the
case-study figure (sfc_cli.figures: figures/case_study.png)."""
from __future__ import annotations

import argparse

from sfc_bags.cli import analyze_main


def kpi_lines(bag, out_dir, figures: bool = True, keyring_file: str = "") -> list:
    from sfc_cli import kpi

    kpis = kpi.bag_kpis(bag, keyring_file)
    kpi.write_kpis(kpis, out_dir)
    lines = kpi.summary_lines(kpis)
    if figures:
        from sfc_cli.figures import bag_figures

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


def main(argv=None) -> int:
    return analyze_main(argv, add_arguments=add_arguments, kpi_lines=lambda bag, out_dir, args: kpi_lines(
        bag, out_dir, not args.no_figures, args.keyring or ""))
