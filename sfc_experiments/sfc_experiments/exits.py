"""The exit codes of ``sfc run`` / ``sfc sweep`` (and the other experiment commands), defined once.

README.md ("Exit codes") shows this table; ``tests/test_experiments_verdict.py`` checks that the
two agree. A verdict maps to a code by :meth:`sfc_experiments.verdict.Verdict.exit_code`; when
several items reject a run the highest-priority code wins (controller lost, then an authority
alarm, then the rest).
"""
from __future__ import annotations

from enum import IntEnum
from typing import Dict


class Exit(IntEnum):
    OK = 0
    FAILED = 1
    CONFIG = 2
    REJECTED = 3
    ALARM = 4
    CONTROLLER_LOST = 5
    INTERRUPTED = 130


#: code -> what it means (README's table is this one)
MEANING: Dict[Exit, str] = {
    Exit.OK: "the run (every run of a sweep) is accepted by its verdict",
    Exit.FAILED: "a run could not finish: a node died, the run timed out, a task failed",
    Exit.CONFIG: "what was asked for cannot give a run (a ConfigError: an option, a scenario, a model "
                 "file, an output that exists), or the output / bag cannot be written or read",
    Exit.REJECTED: "a run finished but its verdict rejects it: its bag misses steps, the plant held "
                   "steps or applied flows from another source, an MPC deadline passed, a fault asked for "
                   "did not happen in full",
    Exit.ALARM: "an authority alarm during a run (a rogue publisher, forged or replayed samples)",
    Exit.CONTROLLER_LOST: "the plant ended a run: its controller was gone longer than "
                          "controller_lost_timeout_s",
    Exit.INTERRUPTED: "interrupted (Ctrl-C, SIGTERM)",
}
#: the order in which a rejected verdict's items decide its code (first match wins)
PRIORITY = (Exit.CONTROLLER_LOST, Exit.ALARM, Exit.REJECTED)


def worst(codes) -> Exit:
    """The code of several runs (a sweep): the highest-priority one among them, else FAILED /
    CONFIG when one of them is, else OK."""
    codes = {Exit(int(c)) for c in codes}
    for code in PRIORITY + (Exit.FAILED, Exit.CONFIG):
        if code in codes:
            return code
    return Exit.OK


def table_markdown() -> str:
    """The README table of the exit codes."""
    lines = ["| code | meaning |", "|---|---|"]
    lines += [f"| {int(code)} | {text} |" for code, text in MEANING.items()]
    return "\n".join(lines)
