"""The command line's refusals: one line, exit 2 (sfc_experiments.exits.Exit.CONFIG).

* :func:`install` makes every ``argparse`` parser of the ``sfc`` process report a bad option in one
  line ``sfc run: argument --steps: ... (sfc run --help)`` instead of its usage block, and names the
  nearest option of an unknown one (``--stpes`` -> ``--steps``);
* the ``type=`` functions for numbers are in :mod:`sfc_contract.argtypes` (every package's
  command line uses them).
"""
from __future__ import annotations

import argparse

from sfc_contract.names import did_you_mean


def _one_line_error(self: argparse.ArgumentParser, message: str):
    if message.startswith("unrecognized arguments:"):
        options = list(self._option_string_actions)
        hints = [f"{tok}{did_you_mean(tok, options)}" for tok in message.split(":", 1)[1].split()
                 if tok.startswith("-")]
        if hints and any("did you mean" in h for h in hints):
            message = "unrecognized arguments: " + ", ".join(hints)
    self.exit(2, f"{self.prog}: {message} ({self.prog} --help)\n")


def install() -> None:
    """One-line argparse errors for this process (the ``sfc`` entry point calls it once)."""
    argparse.ArgumentParser.error = _one_line_error
