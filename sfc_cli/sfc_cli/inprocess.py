"""Moved to :mod:`sfc_experiments.inprocess` (the experiment layer). This name stays only for
``sfc_cli.bench_sweep`` and ``scripts/mpc_reference.py`` (owned elsewhere), which still import it
from here."""
from sfc_experiments.inprocess import run_inprocess  # noqa: F401
