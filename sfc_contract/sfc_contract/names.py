"""Names a user wrote that are not names of the thing: "did you mean" (no ROS import).

Used wherever an unknown name is refused: node parameters (``sfc_ros.params``), parameter-file
node keys, the scenario's ``mpc`` mapping, the config-mapping check (``sfc_contract.config``).
"""
from __future__ import annotations

import difflib
import re
from typing import Iterable, Optional


def nearest(name: str, known: Iterable[str]) -> Optional[str]:
    """The known name closest to ``name`` (difflib ratio >= 0.6), or None."""
    match = difflib.get_close_matches(str(name), sorted({str(k) for k in known}), n=1, cutoff=0.6)
    return match[0] if match else None


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the nearest known name, else ``''``."""
    best = nearest(name, known)
    return f" (did you mean {best!r}?)" if best else ""


def unknown_names(kind: str, unknown: Iterable[str], known: Iterable[str]) -> str:
    """One line naming every unknown name, each with its nearest known one: ``unknown parameter
    'lockstep_timout_s' (did you mean 'lockstep_timeout_s'?)``."""
    known = list(known)
    unknown = sorted({str(u) for u in unknown})
    parts = [f"{u!r}{did_you_mean(u, known)}" for u in unknown]
    plural = "s" if len(parts) > 1 else ""
    return f"unknown {kind}{plural} " + ", ".join(parts)


def node_key_matches(key: str, node_fqn: str) -> bool:
    """Whether a parameter file's node key applies to the node ``node_fqn`` (``/ns/name``), with
    rcl's wildcards: ``**`` any number of namespace tokens, ``*`` within one token; a key without
    a leading slash is relative to the root."""
    key = str(key).strip()
    fq = node_fqn if node_fqn.startswith("/") else "/" + node_fqn
    rx = ""
    for token in key.lstrip("/").split("/"):
        rx += "(?:/[^/]+)*" if token == "**" else "/" + re.escape(token).replace(r"\*", "[^/]*")
    return re.fullmatch(rx, fq) is not None
