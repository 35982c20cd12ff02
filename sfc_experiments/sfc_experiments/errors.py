"""The one exception for what a user wrote wrong (a command line, a scenario, a request).

Raised by the experiment layer and the CLI before anything runs; the CLI prints its message as
one line and exits with :data:`sfc_experiments.exits.Exit.CONFIG`. Every other exception is a
fault of the run or of the code and propagates with its traceback.
"""
from __future__ import annotations


class ConfigError(Exception):
    """A value the user gave cannot give a run; the message names the option or file and why."""
