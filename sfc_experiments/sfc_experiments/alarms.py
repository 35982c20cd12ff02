"""The authority alarms of a run, read from its bag (docs/authority.md, "Alarms count").

The plant's ``sfc_plant: command authority`` status and every node's ``<node>: input authentication``
status on /diagnostics are ERROR while an alarm holds (a foreign publisher on a topic the node
consumes, forged / replayed / unsigned samples refused). ``sfc run`` ends with ``sfc_experiments.exits.Exit.ALARM``
when any of them was ERROR during the run, after printing one line per status name with the
number of ERROR reports and the first one's message (which names the publisher).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List

#: the statuses that carry authority alarms
SUFFIXES = (": command authority", ": input authentication")
_ERROR = 2


@dataclass
class AlarmSummary:
    counts: Dict[str, int] = field(default_factory=dict)        # status name -> ERROR reports
    first: Dict[str, str] = field(default_factory=dict)         # status name -> the first one's message

    @property
    def any(self) -> bool:
        return bool(self.counts)

    def lines(self) -> List[str]:
        return [f"authority ALARM from {name}: {n} ERROR report(s); first: {self.first[name]}"
                for name, n in sorted(self.counts.items())]


def _level(value) -> int:
    if isinstance(value, (bytes, bytearray)):
        return value[0] if value else 0
    if isinstance(value, str):
        return ord(value) if value else 0
    return int(value)


def alarms_in_bag(bag) -> AlarmSummary:
    """The authority statuses with level ERROR in the bag's /diagnostics."""
    from sfc_bags.reader import open_bag

    out = AlarmSummary()
    reader = open_bag(bag)
    if "/diagnostics" not in reader.topics:
        return out
    for _, msg in reader.decoded(["/diagnostics"]):
        for st in msg.status:
            if not st.name.endswith(SUFFIXES) or _level(st.level) != _ERROR:
                continue
            out.counts[st.name] = out.counts.get(st.name, 0) + 1
            out.first.setdefault(st.name, st.message)
    return out
