"""Moved to :mod:`sfc_experiments.completeness` (the experiment layer). This name stays only for
the benchmark modules (``sfc_cli.bench_*``, owned elsewhere) that still import it from here."""
from sfc_experiments.completeness import check_bag  # noqa: F401
