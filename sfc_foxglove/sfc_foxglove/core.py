"""The bridge's logic that needs neither ROS nor the Foxglove SDK (unit-testable on its own).

* :class:`TopicSelector` / :class:`TopicBook` -- which topics of the graph are bridged, which were
  refused and why (a topic is looked at once per type set, so a refusal is logged once);
* :func:`channel_schema` -- the ``ros2msg`` schema of a type: the same concatenated definition the
  recorder writes into the bags (:func:`sfc_bags.msgdefs.full_definition`), so that Foxglove decodes
  the live stream exactly like a recorded bag;
* :func:`graph_snapshot` -- the connection graph (topic -> publishing / subscribing nodes, service ->
  providing nodes) in a canonical, comparable form;
* :func:`native_parameter` / :class:`ParameterStore` -- ROS parameter values as plain Python values
  with the Foxglove type hint, kept per node and read from any thread;
* :func:`clock_ns` -- the time of a serialized ``rosgraph_msgs/msg/Clock`` (the recorder's,
  :func:`sfc_bags.simtime.clock_ns`, so the bridge stamps as the bags do).
"""
from __future__ import annotations

import base64
import re
import threading
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Optional, Sequence

from sfc_bags import msgdefs
from sfc_bags.simtime import clock_ns as clock_ns

CLOCK_TOPIC = "/clock"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"


class UnresolvableType(LookupError):
    """A topic type whose message definition cannot be assembled (not installed / not a message)."""


# ---------------------------------------------------------------------------------------------
# topics
# ---------------------------------------------------------------------------------------------
class TopicSelector:
    """Which topic names are bridged: ``/clock`` always (sim time), else those matching ``regex``
    (Python ``re.search``; '' = every topic), hidden ones (a name element starting with ``_``)
    only with ``include_hidden``."""

    def __init__(self, regex: str = "", include_hidden: bool = False):
        try:
            self.regex = re.compile(regex) if regex else None
        except re.error as exc:
            raise ValueError(f"parameter topic_regex={regex!r} is not a valid regular expression "
                             f"({exc})") from None
        self.include_hidden = bool(include_hidden)

    def wanted(self, name: str) -> bool:
        if name == CLOCK_TOPIC:
            return True
        if not self.include_hidden and any(p.startswith("_") for p in name.split("/") if p):
            return False
        return self.regex is None or self.regex.search(name) is not None


@dataclass
class TopicBook:
    """The bridge's record of topics: bridged (name -> type) and refused (name -> (types, reason))."""

    selector: TopicSelector = field(default_factory=TopicSelector)
    bridged: dict = field(default_factory=dict)
    refused: dict = field(default_factory=dict)

    def candidates(self, discovered: Iterable[tuple[str, Sequence[str]]]) -> list[tuple[str, str]]:
        """New topics to bridge as (name, type), in name order. Topics already bridged, not
        selected, or refused with the same type set are left out; a topic with several types is
        refused here (its reason is in ``refused``; :meth:`take_new_refusals` hands it out once)."""
        out = []
        for name, types in sorted(discovered, key=lambda nt: nt[0]):
            types = tuple(sorted(types))
            if name in self.bridged or not self.selector.wanted(name):
                continue
            if name in self.refused and self.refused[name][0] == types:
                continue
            if len(types) != 1:
                self.refuse(name, types, f"it has {len(types)} types {list(types)}")
                continue
            out.append((name, types[0]))
        return out

    def add(self, name: str, type_name: str) -> None:
        self.bridged[name] = type_name
        self.refused.pop(name, None)

    def refuse(self, name: str, types: Sequence[str], reason: str) -> None:
        self.refused[name] = (tuple(sorted(types)), reason, False)

    def take_new_refusals(self) -> list[tuple[str, str]]:
        """(topic, reason) of refusals not reported yet (each is reported once)."""
        out = []
        for name, (types, reason, reported) in sorted(self.refused.items()):
            if not reported:
                out.append((name, reason))
                self.refused[name] = (types, reason, True)
        return out


@dataclass(frozen=True)
class ChannelSchema:
    name: str            # 'pkg/msg/Type' (what rosbag2 and the recorder store)
    encoding: str        # 'ros2msg'
    text: str            # the full concatenated definition

    @property
    def data(self) -> bytes:
        return self.text.encode("utf-8")


def channel_schema(type_name: str, prefixes: Sequence[str] = ()) -> ChannelSchema:
    """The Foxglove channel schema of a ROS 2 message type; UnresolvableType naming the type when
    its definition (or a nested one) is not installed or the name is not a message type."""
    try:
        name = msgdefs.normalize_type(type_name)
        text = msgdefs.full_definition(name, tuple(prefixes))
    except (msgdefs.DefinitionNotFound, ValueError, RecursionError, OSError) as exc:
        raise UnresolvableType(f"type {type_name} cannot be resolved: {exc}") from None
    return ChannelSchema(name, SCHEMA_ENCODING, text)


# ---------------------------------------------------------------------------------------------
# connection graph
# ---------------------------------------------------------------------------------------------
def node_fqn(name: str, namespace: str) -> str:
    """'/ns/name' of a node ('/name' in the root namespace)."""
    ns = (namespace or "/").rstrip("/")
    return f"{ns}/{name}"


@dataclass(frozen=True)
class GraphSnapshot:
    """Canonical connection graph: every mapping is name -> sorted tuple of node names, without
    empty entries, so two snapshots compare equal exactly when the graph is the same."""

    published: Mapping[str, tuple] = field(default_factory=dict)
    subscribed: Mapping[str, tuple] = field(default_factory=dict)
    services: Mapping[str, tuple] = field(default_factory=dict)


def _canon(mapping: Mapping[str, Iterable[str]]) -> dict:
    out = {}
    for key in sorted(mapping):
        ids = tuple(sorted(set(mapping[key])))
        if ids:
            out[key] = ids
    return out


def graph_snapshot(publishers: Mapping[str, Iterable[str]], subscribers: Mapping[str, Iterable[str]],
                   services: Mapping[str, Iterable[str]]) -> GraphSnapshot:
    return GraphSnapshot(_canon(publishers), _canon(subscribers), _canon(services))


# ---------------------------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------------------------
# rcl_interfaces/msg/ParameterType codes
P_NOT_SET, P_BOOL, P_INTEGER, P_DOUBLE, P_STRING = 0, 1, 2, 3, 4
P_BYTE_ARRAY, P_BOOL_ARRAY, P_INTEGER_ARRAY, P_DOUBLE_ARRAY, P_STRING_ARRAY = 5, 6, 7, 8, 9

#: Foxglove parameter type hints (ws-protocol): only where the JSON value alone is ambiguous
HINT_FLOAT64, HINT_FLOAT64_ARRAY, HINT_BYTE_ARRAY = "float64", "float64_array", "byte_array"


@dataclass(frozen=True)
class ParameterEntry:
    name: str                  # '<node fqn>.<parameter>' (what foxglove_bridge shows)
    value: object              # bool | int | float | str | bytes | list | None
    hint: Optional[str] = None

    def wire_value(self):
        """The JSON value the protocol carries (byte arrays base64-encoded)."""
        if self.hint == HINT_BYTE_ARRAY:
            return base64.b64encode(bytes(self.value)).decode("ascii")
        return self.value


def parameter_name(node: str, name: str) -> str:
    return f"{node}.{name}"


def native_parameter(value) -> tuple[object, Optional[str]]:
    """(plain value, hint) of an ``rcl_interfaces/msg/ParameterValue``-like object (read through
    its attributes ``type``, ``bool_value``, ..., so any object with them works)."""
    t = int(value.type)
    if t == P_BOOL:
        return bool(value.bool_value), None
    if t == P_INTEGER:
        return int(value.integer_value), None
    if t == P_DOUBLE:
        return float(value.double_value), HINT_FLOAT64
    if t == P_STRING:
        return str(value.string_value), None
    if t == P_BYTE_ARRAY:
        raw = value.byte_array_value
        return b"".join(b if isinstance(b, bytes) else bytes([int(b)]) for b in raw), HINT_BYTE_ARRAY
    if t == P_BOOL_ARRAY:
        return [bool(v) for v in value.bool_array_value], None
    if t == P_INTEGER_ARRAY:
        return [int(v) for v in value.integer_array_value], None
    if t == P_DOUBLE_ARRAY:
        return [float(v) for v in value.double_array_value], HINT_FLOAT64_ARRAY
    if t == P_STRING_ARRAY:
        return [str(v) for v in value.string_array_value], None
    return None, None


class ParameterStore:
    """Snapshot of every node's parameters, updated by the ROS thread and read by the server's
    threads (one lock; readers get copies)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._nodes: dict[str, dict[str, ParameterEntry]] = {}

    def set_node(self, node: str, values: Mapping[str, object]) -> list[ParameterEntry]:
        """Replace one node's parameters with ``values`` (name -> ParameterValue-like)."""
        entries = {n: self._entry(node, n, v) for n, v in values.items()}
        with self._lock:
            self._nodes[node] = entries
        return [entries[n] for n in sorted(entries)]

    def update(self, node: str, changed: Mapping[str, object], deleted: Iterable[str] = ()) -> list:
        """Apply a parameter event to a known node; returns the changed entries (unknown node: [])."""
        with self._lock:
            params = self._nodes.get(node)
            if params is None:
                return []
            out = []
            for n, v in changed.items():
                params[n] = e = self._entry(node, n, v)
                out.append(e)
            for n in deleted:
                params.pop(n, None)
            return out

    def drop_node(self, node: str) -> None:
        with self._lock:
            self._nodes.pop(node, None)

    def nodes(self) -> list[str]:
        with self._lock:
            return sorted(self._nodes)

    def get(self, names: Sequence[str] = ()) -> list[ParameterEntry]:
        """The entries named (full names), or every entry for an empty list; unknown names are
        left out."""
        with self._lock:
            everything = {e.name: e for params in self._nodes.values() for e in params.values()}
        if not names:
            return [everything[n] for n in sorted(everything)]
        return [everything[n] for n in names if n in everything]

    @staticmethod
    def _entry(node: str, name: str, value) -> ParameterEntry:
        v, hint = native_parameter(value)
        return ParameterEntry(parameter_name(node, name), v, hint)


# ---------------------------------------------------------------------------------------------
# time
# ---------------------------------------------------------------------------------------------
def ws_url(address: str, port: int) -> str:
    """ws:// URL of a listening address (IPv6 literals in brackets)."""
    host = f"[{address}]" if ":" in address and not address.startswith("[") else address
    return f"ws://{host}:{int(port)}"


#: the line the bridge prints on stdout once it listens (launchers wait for it and read the URL)
READY_PREFIX = "sfc_foxglove: serving "
_READY = re.compile(r"^sfc_foxglove: serving (wss?://\S+)$", re.MULTILINE)


def ready_url(output: str) -> Optional[str]:
    """The URL of the bridge's ready line in a process's output, None before it."""
    m = _READY.search(output)
    return m.group(1) if m else None
