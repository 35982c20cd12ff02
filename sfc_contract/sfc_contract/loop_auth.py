"""Authentication of the loop's messages by their producers, no ROS (docs/authority.md).

The command authority (:mod:`sfc_contract.authority`) protects the last hop, the setpoint. This
module protects the messages the loop decides on before it: the plant's outlet measurement, feed
condition and applied setpoint, the estimator's NARX state and the MPC's diagnostics. Each producer
signs what it publishes with its own key; each consumer verifies before it uses a sample:

* **canonical bytes per message type** (:func:`canonical_bytes`): a domain-separation context naming
  the type, then step, stamp [ns], the signer's sequence number and id, and the type's fields in a
  fixed order (:data:`FIELDS`): doubles as big-endian IEEE (NaN bits as sent), integers as int64,
  strings length-prefixed UTF-8. A tag over them (HMAC-SHA256, :func:`tag`) therefore covers step
  and stamp: a sample cannot be relabelled for another step.
* **signer ids and strictly increasing sequences**: a :class:`LoopSigner` per producer node (its node
  name as signer id, the first sequence number the wall clock in ns, so a restarted node continues
  above its old numbers); the consumer keeps the last accepted sequence per (signer, type) and
  refuses one that is not above it (``replayed_sequence``), except an exact repeat of the last
  accepted sample (``duplicate``: a reliable writer resending, a latched sample delivered again;
  harmless, not an alarm).
* **key rings** (:func:`load_keyring`, :func:`write_keyring`): a file per node, mode 0600, one
  ``<signer id> <hex key>`` per line, holding only that node's own key (to sign) and its producers'
  keys (to verify); :func:`provision_keyrings` writes a run's rings from fresh random keys.
* **verification with reasons counted** (:class:`InputVerifier`): per consumer, which signer it
  trusts for which message type; :meth:`InputVerifier.check` gives None or (category, text) and
  counts refusals per (type, category), :meth:`InputVerifier.report` the period's counts.

The keys are symmetric (HMAC): a consumer holding its producer's key could forge that producer's
messages to the producer's other consumers (the MPC holds the plant's key to verify the feed). What
that leaves open is in docs/authority.md's threat table.
"""
from __future__ import annotations

import array
import hmac
import os
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from sfc_contract.authority import (
    MAX_ID_CHARS,
    MAX_KEY_FILE_BYTES,
    MIN_KEY_BYTES,
    TAG_BYTES,
    KeyFileError,
    new_key,
    read_owner_only,
    signer_start,
)
from sfc_contract.narx import OUTPUT_NAMES

#: message types signed by their producers, with the producing node's default signer id
OUTLET = "OutletMeasurement"
FEED = "FeedCondition"
APPLIED = "AppliedSetpoint"       # FlowSetpoint on /sfc/plant/applied_setpoint (the plant's report)
NARX_STATE = "NarxState"
MPC_DIAGNOSTICS = "MpcDiagnostics"
MODE_REQUEST = "ModeRequest"      # the operator's command_mode request (sfc operator mode)
KINDS = (OUTLET, FEED, APPLIED, NARX_STATE, MPC_DIAGNOSTICS, MODE_REQUEST)

#: default signer ids (the producing nodes' names)
PLANT_ID = "sfc_plant"
ESTIMATOR_ID = "sfc_estimator"
MPC_ID = "sfc_mpc_node"

#: the fields each type's tag covers besides step and stamp: (doubles, double arrays, integers, strings,
#: string arrays), attribute names of the ROS message
FIELDS: Dict[str, Tuple[Tuple[str, ...], Tuple[str, ...], Tuple[str, ...], Tuple[str, ...], Tuple[str, ...]]] = {
    OUTLET: (tuple(OUTPUT_NAMES), (), ("particle_count",), (), ()),     # the fields are named as the outputs
    FEED: (("w_cryst", "c_in_kgkg", "t_pm_in_k", "t_tm_in_k"), (), (), (), ()),
    APPLIED: (("q_pm_m3s", "q_air_m3s", "q_tm_m3s"), (), ("held", "sequence"), ("source", "controller_id"), ()),
    NARX_STATE: (("w_cryst",), ("y_history", "u_history"), ("lag", "valid"), ("reason",),
                 ("output_names", "input_names")),
    MPC_DIAGNOSTICS: (("solve_time_s", "cost", "stage_cost", "d90_max_m", "backoff_m", "q_pm_m3s", "q_air_m3s",
                       "q_tm_m3s"), ("predicted_d90_m",),
                      ("success", "fallback", "iterations", "n_scenarios", "horizon"),
                      ("model_kind", "status", "solver_used", "fallback_reason"), ()),
    MODE_REQUEST: ((), (), (), ("mode",), ()),
}
#: how the MPC's diagnostics begin the fallback reason of a step answered without an authenticated state
#: (only forged / replayed ones came; sfc run counts these steps and exits 3)
NO_AUTHENTICATED_STATE = "no authenticated NarxState"
#: the oldest / most future-dated mode request the plant applies [s of wall clock]
MODE_REQUEST_MAX_AGE_S = 30.0
STALE_REQUEST = "stale_request"        # a mode request stamped too far from the plant's wall clock

_HEAD = struct.Struct(">IqQ")          # step, stamp [ns], sequence
_CONTEXTS = {kind: b"sfc/" + kind.encode("ascii") + b"/v1\x00" for kind in FIELDS}
_U32 = struct.Struct(">I")

# refusal categories
UNSIGNED = "unsigned"                  # no signer id or no tag
UNKNOWN_SIGNER = "unknown_signer"      # a signer this consumer has no key for
UNTRUSTED_SIGNER = "untrusted_signer"  # a valid signer that does not produce this type for this consumer
BAD_TAG = "bad_tag"                    # wrong key, or a signed field changed
REPLAYED = "replayed_sequence"         # a sequence not above the last accepted of its signer and type
DUPLICATE = "duplicate"                # an exact repeat of the last accepted sample (not an alarm)
OVERSIZED = "oversized_field"          # signer id over its bound, a tag of the wrong length
ALARM_CATEGORIES = (UNSIGNED, UNKNOWN_SIGNER, UNTRUSTED_SIGNER, BAD_TAG, REPLAYED, OVERSIZED, STALE_REQUEST)
CATEGORIES = ALARM_CATEGORIES + (DUPLICATE,)


def _field_value(msg, name):
    return msg[name] if isinstance(msg, Mapping) else getattr(msg, name)


_BIG = sys.byteorder == "big"


def _doubles(values) -> bytes:
    """Length-prefixed big-endian IEEE doubles (array.array byte swapping: microseconds, no numpy)."""
    a = values if isinstance(values, array.array) and values.typecode == "d" else array.array("d", values)
    if not _BIG:
        a = array.array("d", a)
        a.byteswap()
    return _U32.pack(len(a)) + a.tobytes()


def _string(s: str) -> bytes:
    b = str(s).encode("utf-8")
    return _U32.pack(len(b)) + b


#: per type: the struct of its fixed doubles and integers (one pack call)
_FIXED = {kind: struct.Struct(f">I{len(f[0])}d{len(f[2])}q") for kind, f in FIELDS.items()}


def canonical_bytes(kind: str, msg, step: int, stamp_ns: int, signer_id: str, sequence: int) -> bytes:
    """The bytes a tag covers for a message of ``kind`` (its fields read from ``msg``, a ROS message
    or a mapping): context, step (uint32), stamp (int64 ns), sequence (uint64), signer id, then the
    fields of :data:`FIELDS` in order (the count of doubles, the doubles and integers, then arrays,
    strings, string arrays). ValueError / struct.error / TypeError for values outside their types."""
    doubles, arrays, ints, strings, string_arrays = FIELDS[kind]
    get = (msg.__getitem__ if isinstance(msg, Mapping) else msg.__getattribute__)
    parts = [_CONTEXTS[kind], _HEAD.pack(int(step), int(stamp_ns), int(sequence)), _string(signer_id),
             _FIXED[kind].pack(len(doubles), *(float(get(n)) for n in doubles), *(int(get(n)) for n in ints))]
    parts += [_doubles(get(n)) for n in arrays]
    parts += [_string(get(n)) for n in strings]
    for n in string_arrays:
        items = list(get(n))
        parts.append(_U32.pack(len(items)))
        parts += [_string(s) for s in items]
    return b"".join(parts)


def canonical_join(kind: str, step: int, stamp_ns: int, sequence: int, signer_id: bytes, doubles, ints,
                   arrays_be: Sequence[Tuple[int, bytes]], strings: Sequence[bytes],
                   string_arrays: Sequence[Sequence[bytes]]) -> bytes:
    """:func:`canonical_bytes` from parts already in wire form (a reader of serialized samples,
    sfc_ros.loop_wire.canonical): ``signer_id`` and ``strings`` as UTF-8 bytes, ``doubles`` / ``ints``
    the type's fixed fields in :data:`FIELDS` order, ``arrays_be`` (count, big-endian IEEE bytes) per
    double array. The same bytes as :func:`canonical_bytes` of the decoded message."""
    u32 = _U32.pack
    parts = [_CONTEXTS[kind], _HEAD.pack(step, stamp_ns, sequence), u32(len(signer_id)), signer_id,
             _FIXED[kind].pack(len(doubles), *doubles, *ints)]
    for k, b in arrays_be:
        parts += (u32(k), b)
    for b in strings:
        parts += (u32(len(b)), b)
    for items in string_arrays:
        parts.append(u32(len(items)))
        for b in items:
            parts += (u32(len(b)), b)
    return b"".join(parts)


def tag(key: bytes, kind: str, msg, step: int, stamp_ns: int, signer_id: str, sequence: int) -> bytes:
    """HMAC-SHA256 of :func:`canonical_bytes` under ``key``."""
    return hmac.digest(key, canonical_bytes(kind, msg, step, stamp_ns, signer_id, sequence), "sha256")


def msg_step(kind: str, msg) -> int:
    """The step a message carries (FeedCondition has one since it is signed)."""
    return int(_field_value(msg, "step"))


def msg_stamp_ns(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


# ------------------------------------------------------------------------------------ key rings
def parse_keyring(text: str, path: str = "<key ring>") -> Dict[str, bytes]:
    """``<signer id> <hex key>`` per line ('#' comments, blank lines ignored) -> {signer id: key}."""
    ring: Dict[str, bytes] = {}
    for no, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise KeyFileError(f"key ring {path} line {no}: expected '<signer id> <hex key>'")
        sid, hexkey = parts
        if len(sid) > MAX_ID_CHARS:
            raise KeyFileError(f"key ring {path} line {no}: signer id of {len(sid)} characters (at most "
                               f"{MAX_ID_CHARS})")
        try:
            key = bytes.fromhex(hexkey)
        except ValueError:
            raise KeyFileError(f"key ring {path} line {no}: the key of {sid!r} is not hexadecimal") from None
        if len(key) < MIN_KEY_BYTES:
            raise KeyFileError(f"key ring {path} line {no}: the key of {sid!r} has {len(key)} bytes, at least "
                               f"{MIN_KEY_BYTES} needed")
        if sid in ring:
            raise KeyFileError(f"key ring {path} line {no}: signer id {sid!r} given twice")
        ring[sid] = key
    return ring


def load_keyring(path: str) -> Dict[str, bytes]:
    """The key ring in ``path``; KeyFileError naming the file when it is missing, not a regular file,
    accessible to group or others (chmod 600), too large or malformed."""
    path = os.fspath(path)
    limit = 16 * MAX_KEY_FILE_BYTES
    raw = read_owner_only(path, "key ring", "sfc run provisions one per node: docs/authority.md", limit,
                          f"a key ring (at most {limit})")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise KeyFileError(f"key ring {path}: not ASCII text") from None
    ring = parse_keyring(text, path)
    if not ring:
        raise KeyFileError(f"key ring {path}: holds no key")
    return ring


def write_keyring(path: str, ring: Mapping[str, bytes]) -> str:
    """Write ``ring`` to a new file ``path`` with mode 0600 (FileExistsError if it exists)."""
    path = os.fspath(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)
        body = "".join(f"{sid} {key.hex()}\n" for sid, key in ring.items())
        os.write(fd, ("# sfc key ring: <signer id> <hex key> (docs/authority.md)\n" + body).encode("ascii"))
    finally:
        os.close(fd)
    return path


#: who needs which keys: node role -> (its own signer id or None, the producers it verifies)
RING_NEEDS = {
    "plant": (PLANT_ID, ()),
    "estimator": (ESTIMATOR_ID, (PLANT_ID,)),
    "mpc": (MPC_ID, (ESTIMATOR_ID, PLANT_ID)),
    "recorder": (None, (PLANT_ID, ESTIMATOR_ID, MPC_ID)),
}


def provision_keyrings(directory: str, roles: Iterable[str] = ("plant", "estimator", "mpc"),
                       ids: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """Fresh random keys for the producers and one key ring per role in ``directory``
    (``<role>.keyring``, mode 0600, replacing rings left there): each holds the role's own key and
    its producers' keys only (:data:`RING_NEEDS`). ``ids`` renames signers (default id -> id).
    Returns {role: path}."""
    ids = dict(ids or {})
    keys = {sid: new_key() for sid in (PLANT_ID, ESTIMATOR_ID, MPC_ID)}
    out = {}
    for role in roles:
        own, producers = RING_NEEDS[role]
        ring = {}
        if own is not None:
            ring[ids.get(own, own)] = keys[own]
        for p in producers:
            ring[ids.get(p, p)] = keys[p]
        path = os.path.join(directory, f"{role}.keyring")
        if os.path.lexists(path):
            os.remove(path)
        out[role] = write_keyring(path, ring)
    return out


# ------------------------------------------------------------------------------------ signing
class LoopSigner:
    """Signs one producer's messages: its id, its key, a sequence that only increases (shared by
    every type it signs; consumers track it per type)."""

    def __init__(self, key: bytes, signer_id: str, first_sequence: Optional[int] = None):
        self._key, self.sequence = signer_start(key, signer_id, first_sequence, "signer id")
        self.signer_id = signer_id

    @classmethod
    def from_keyring(cls, ring: Mapping[str, bytes], signer_id: str, path: str = "") -> "LoopSigner":
        if signer_id not in ring:
            raise KeyFileError(f"key ring {path or ''}: no key of its own node {signer_id!r} to sign with "
                               f"(holds {', '.join(sorted(ring)) or 'nothing'})")
        return cls(ring[signer_id], signer_id)

    def sign(self, kind: str, msg, step: Optional[int] = None,
             stamp_ns: Optional[int] = None) -> Tuple[str, int, bytes]:
        """(signer id, sequence, tag) for ``msg`` (step and stamp read from it unless given)."""
        self.sequence += 1
        step = msg_step(kind, msg) if step is None else step
        stamp = msg_stamp_ns(msg) if stamp_ns is None else stamp_ns
        return self.signer_id, self.sequence, tag(self._key, kind, msg, step, stamp, self.signer_id, self.sequence)

    def sign_msg(self, kind: str, msg):
        """Fill ``signer_id``, ``signer_sequence`` and ``signer_tag`` of a ROS message whose other
        fields are final. Returns the message."""
        sid, seq, t = self.sign(kind, msg)
        msg.signer_id, msg.signer_sequence, msg.signer_tag = sid, seq, list(t)
        return msg


# ------------------------------------------------------------------------------------ verifying
@dataclass
class Refusal:
    kind: str
    category: str
    text: str
    signer_id: str


@dataclass
class InputVerifier:
    """A consumer's keys (``ring``: signer id -> key), which signer it trusts for each message type
    (``trusted``), the last sequence (and tag) accepted per (signer, type), and its refusals counted
    per (type, category) since the start and in the current report window."""

    ring: Dict[str, bytes]
    trusted: Dict[str, str]
    last: Dict[Tuple[str, str], Tuple[int, bytes]] = field(default_factory=dict)
    refused: Counter = field(default_factory=Counter)
    accepted: Counter = field(default_factory=Counter)
    window: Counter = field(default_factory=Counter)
    window_last: Dict[Tuple[str, str], Refusal] = field(default_factory=dict)
    n_refused: int = 0                 # every refusal so far (the sum of ``refused``)

    def check(self, kind: str, msg, signer_id: str, sequence: int, auth_tag,
              step: Optional[int] = None, stamp_ns: Optional[int] = None,
              canonical: Optional[bytes] = None) -> Optional[Refusal]:
        """None when ``msg`` of ``kind`` is signed by the signer trusted for it, its tag verifies and its
        sequence is new; else the :class:`Refusal` (counted). Changes nothing on success: call
        :meth:`accept` once the sample is used. ``canonical``: the sample's canonical bytes when the
        caller has them already (read from its serialized form; ``msg`` is then not read)."""
        bad = self._check(kind, msg, signer_id, sequence, auth_tag, step, stamp_ns, canonical)
        if bad is None:
            return None
        cat, text = bad
        r = Refusal(kind, cat, text, signer_id if isinstance(signer_id, str) and len(signer_id) <= MAX_ID_CHARS
                    else "")
        self.refused[(kind, cat)] += 1
        self.n_refused += 1
        self.window[(kind, cat)] += 1
        self.window_last[(kind, cat)] = r
        return r

    def _check(self, kind, msg, signer_id, sequence, auth_tag, step, stamp_ns, canonical=None):
        if not isinstance(signer_id, str) or len(signer_id) > MAX_ID_CHARS:
            return OVERSIZED, f"signer_id over {MAX_ID_CHARS} characters"
        tag_bytes = bytes(auth_tag) if auth_tag is not None else b""
        if len(tag_bytes) not in (0, TAG_BYTES):
            return OVERSIZED, f"signer_tag of {len(tag_bytes)} bytes (expected {TAG_BYTES})"
        if not signer_id or not tag_bytes.strip(b"\x00"):
            return UNSIGNED, f"unsigned {kind} (no signer_id / signer_tag)"
        key = self.ring.get(signer_id)
        if key is None:
            return UNKNOWN_SIGNER, f"{kind} signed by {signer_id!r}: no key for it here"
        try:
            if canonical is not None:
                expected = hmac.digest(key, canonical, "sha256")
            else:
                step = msg_step(kind, msg) if step is None else step
                stamp = msg_stamp_ns(msg) if stamp_ns is None else stamp_ns
                expected = tag(key, kind, msg, step, stamp, signer_id, sequence)
        except (struct.error, ValueError, OverflowError, TypeError):
            return BAD_TAG, f"{kind}: a signed field is outside its wire type"
        if not hmac.compare_digest(expected, tag_bytes):
            return BAD_TAG, f"{kind} tag does not verify for signer {signer_id!r} (wrong key or altered)"
        want = self.trusted.get(kind)
        if signer_id != want:
            return UNTRUSTED_SIGNER, f"{kind} signed by {signer_id!r}; only {want!r} produces it here"
        last = self.last.get((signer_id, kind))
        if last is not None and int(sequence) <= last[0]:
            if int(sequence) == last[0] and hmac.compare_digest(last[1], tag_bytes):
                return DUPLICATE, f"{kind} of sequence {int(sequence)} again (already used)"
            return REPLAYED, (f"{kind} sequence {int(sequence)} not above the last accepted {last[0]} of "
                              f"{signer_id!r} (a replay)")
        return None

    def count(self, kind: str, category: str, text: str, signer_id: str = "") -> Refusal:
        """Count a refusal the caller decided after :meth:`check` (e.g. a stale mode request)."""
        r = Refusal(kind, category, text, signer_id)
        self.refused[(kind, category)] += 1
        self.n_refused += 1
        self.window[(kind, category)] += 1
        self.window_last[(kind, category)] = r
        return r

    def accept(self, kind: str, signer_id: str, sequence: int, auth_tag) -> None:
        key = (signer_id, kind)
        last = self.last.get(key)
        if last is None or int(sequence) > last[0]:
            self.last[key] = (int(sequence), bytes(auth_tag))
        self.accepted[kind] += 1

    def verify(self, kind: str, msg) -> Optional[Refusal]:
        """:meth:`check` on a ROS message's signer fields and, when it passes, :meth:`accept`."""
        r = self.check(kind, msg, msg.signer_id, msg.signer_sequence, msg.signer_tag)
        if r is None:
            self.accept(kind, msg.signer_id, msg.signer_sequence, msg.signer_tag)
        return r

    # ---------------------------------------------------------------------------- reporting
    def refusals_text(self) -> str:
        return " ".join(f"{k}.{c}={n}" for (k, c), n in sorted(self.refused.items()))

    def take_window(self) -> Tuple[Counter, Dict[Tuple[str, str], Refusal]]:
        """The refusals since the last call (and the last of each), and start a new window."""
        w, last = self.window, self.window_last
        self.window, self.window_last = Counter(), {}
        return w, last


def alarm_in(window: Mapping[Tuple[str, str], int]) -> bool:
    """Whether a window of refusals holds an alarm category."""
    return any(n and c in ALARM_CATEGORIES for (_, c), n in window.items())


# ------------------------------------------------------------------------------------ publishers
PLACEHOLDER_NAMES = ("_NODE_NAME_UNKNOWN_", "_NODE_NAMESPACE_UNKNOWN_")
#: how long a publisher may stay unresolved -- its endpoint discovered, its node name not yet (a
#: loaded host, a lossy link to another host: seconds) -- before it is reported as "unknown
#: publisher at gid ..."; a rogue that sends anything is refused and alarmed on at once anyway
UNRESOLVED_GRACE_S = 10.0


class UnresolvedGids:
    """Endpoint gids whose node names the graph has not resolved, by how long they have been so:
    :meth:`update` takes the gids unresolved now and returns those unresolved for at least
    ``grace_s`` (a gid that resolves or goes away is forgotten). ``clock``: seconds, monotonic."""

    def __init__(self, grace_s: float = UNRESOLVED_GRACE_S, clock=time.monotonic):
        self.grace_s = float(grace_s)
        self.clock = clock
        self._since: Dict[str, float] = {}

    def update(self, gids) -> List[str]:
        now = self.clock()
        self._since = {g: self._since.get(g, now) for g in gids}
        return sorted(g for g, t in self._since.items() if now - t >= self.grace_s)


@dataclass(frozen=True)
class Endpoint:
    """A publisher of a topic as the graph shows it: fully qualified node name and endpoint gid."""

    node: str
    gid: str = ""

    @property
    def resolved(self) -> bool:
        return not any(p in self.node for p in PLACEHOLDER_NAMES)

    def label(self) -> str:
        if self.resolved:
            return self.node
        return f"unknown publisher at gid {self.gid or '?'}"


def gid_hex(gid: Sequence[int]) -> str:
    """An endpoint gid as hex (Fast DDS: the first 12 bytes are the participant's GUID prefix, whose
    first bytes identify the host)."""
    return bytes(bytearray(int(b) & 0xFF for b in gid)).hex()


class PublisherWatch:
    """The publishers of one topic against the node that should be its only one.

    :meth:`update` takes the graph's current endpoints; a publisher whose node name the graph has
    not resolved yet (the placeholder names of a participant still being discovered) is counted as
    foreign only once it has stayed unresolved for ``grace_s`` (:class:`UnresolvedGids`), then
    named "unknown publisher at gid ..."; a resolved foreign node is named at once; two publishers
    with the producer's own name are an alarm (gids listed)."""

    def __init__(self, topic: str, producer: str, grace_s: float = UNRESOLVED_GRACE_S,
                 clock=time.monotonic):
        self.topic = topic
        self.producer = producer
        self._unresolved = UnresolvedGids(grace_s, clock)
        self.foreign: Tuple[str, ...] = ()
        self.problems: Tuple[str, ...] = ()

    def update(self, endpoints: Sequence[Endpoint]) -> Tuple[str, ...]:
        own = [e for e in endpoints if e.resolved and e.node.rsplit("/", 1)[-1] == self.producer]
        foreign = [e.label() for e in endpoints if e.resolved and e.node.rsplit("/", 1)[-1] != self.producer]
        unresolved = {e.gid for e in endpoints if not e.resolved}
        foreign += [f"unknown publisher at gid {g or '?'}" for g in self._unresolved.update(unresolved)]
        problems = []
        if foreign:
            problems.append(f"not {self.producer!r} on {self.topic}: {', '.join(sorted(foreign)[:8])}")
        participants = sorted({e.gid[:24] for e in own})     # the GUID prefix: one per process
        if len(participants) > 1:
            problems.append(f"{len(participants)} processes publish as {self.producer!r} on {self.topic} "
                            f"(participants {', '.join(participants[:4])})")
        self.foreign, self.problems = tuple(sorted(foreign)), tuple(problems)
        return self.problems
