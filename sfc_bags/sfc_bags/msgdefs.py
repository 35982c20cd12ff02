"""Message definitions for bag schemas, looked up in the ament index (no ROS import).

rosbag2 stores, per topic type, the *complete* message definition in ``ros2msg`` form: the text of
the root ``.msg`` file followed by every (recursive) dependency, each preceded by a line of 80 ``=``
and a line ``MSG: <pkg>/<Type>``.  Dependencies are visited depth first in sorted order and each is
written once.  This module rebuilds that text from the installed ``share/<pkg>/msg/*.msg`` files and
reads the RIHS01 type hash from the ``share/<pkg>/msg/<Type>.json`` type description rosidl installs.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

DELIMITER = "=" * 80 + "\n"

PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})

# first token of a line = the field type (optionally with an array suffix), like rosbag2 parses it
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_NAME_RE = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:([a-zA-Z][a-zA-Z0-9_]*)/)?([a-zA-Z][a-zA-Z0-9_]*)$")


class DefinitionNotFound(LookupError):
    """A message type whose .msg file is not in any ament prefix."""


def split_type(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> ('pkg', 'msg', 'Type')."""
    m = _NAME_RE.match(type_name.strip())
    if not m:
        raise ValueError(f"message type name {type_name!r} is not of the form pkg/msg/Type")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type(type_name: str) -> str:
    """'pkg/Type' -> 'pkg/msg/Type' (the form rosbag2 stores as topic type)."""
    pkg, ns, name = split_type(type_name)
    return f"{pkg}/{ns}/{name}"


def ament_prefixes(extra: list[str] | tuple[str, ...] = ()) -> list[Path]:
    """Prefixes searched: explicit extras, AMENT_PREFIX_PATH, then the interpreter prefix
    (where the pip ROS wheels put share/)."""
    out: list[Path] = []
    for p in list(extra) + os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if p and Path(p) not in out:
            out.append(Path(p))
    return out


def _find_file(pkg: str, ns: str, name: str, ext: str, prefixes: tuple[str, ...]) -> Path:
    for prefix in ament_prefixes(prefixes):
        f = prefix / "share" / pkg / ns / f"{name}{ext}"
        if f.is_file():
            return f
    raise DefinitionNotFound(
        f"no {pkg}/{ns}/{name}{ext} in the ament index (searched share/ under "
        f"{', '.join(str(p) for p in ament_prefixes(prefixes))}); source scripts/env.sh")


def dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, as sorted 'pkg/Type' names."""
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0]
        m = _FIELD_TYPE_RE.match("\n" + line + " ")
        if not m:
            continue
        t = m.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@lru_cache(maxsize=256)
def _msg_text(type_name: str, prefixes: tuple[str, ...]) -> str:
    pkg, ns, name = split_type(type_name)
    return _find_file(pkg, ns, name, ".msg", prefixes).read_text(encoding="utf-8")


@lru_cache(maxsize=256)
def full_definition(type_name: str, prefixes: tuple[str, ...] = ()) -> str:
    """The complete ros2msg definition of ``type_name`` in rosbag2's concatenated format."""
    seen: set[str] = set()

    def rec(tn: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"message definition of {type_name} nests too deeply")
        pkg, _ns, _name = split_type(tn)
        text = _msg_text(tn, prefixes)
        out = text
        for dep in dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            out += "\n" + DELIMITER + "MSG: " + dep + "\n" + rec(dep, depth - 1)
        return out

    return rec(type_name, 50)


@lru_cache(maxsize=256)
def type_hash(type_name: str, prefixes: tuple[str, ...] = ()) -> str:
    """RIHS01 hash string of a type from its installed type-description json ('' if absent)."""
    pkg, ns, name = split_type(type_name)
    try:
        f = _find_file(pkg, ns, name, ".json", prefixes)
    except DefinitionNotFound:
        return ""
    data = json.loads(f.read_text(encoding="utf-8"))
    full = f"{pkg}/{ns}/{name}"
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return entry.get("hash_string", "")
    return ""


def split_definition(text: str, root_type: str) -> dict[str, str]:
    """Inverse of full_definition: {'pkg/msg/Type': msg text} for the root and every block."""
    blocks = text.split("\n" + DELIMITER)
    out = {normalize_type(root_type): blocks[0]}
    for b in blocks[1:]:
        header, _, body = b.partition("\n")
        if not header.startswith("MSG: "):
            raise ValueError(f"definition block of {root_type} does not start with 'MSG: ': {header!r}")
        out[normalize_type(header[5:].strip())] = body
    return out
