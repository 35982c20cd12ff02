"""What a consumer checks of a serialized loop message, read from its CDR bytes (sfc_ros.cdr).

A consumer verifies a sample before it uses it (sfc_contract.loop_auth); under a flood of forged
samples most of them are refused, and building rclpy's message object for each (22-140 µs here, a
NarxState with its string and double arrays the most) cost more than the check. So
:class:`sfc_ros.input_auth.NodeAuth` subscribes raw and hashes the canonical bytes :func:`canonical`
builds from the sample's fields as :mod:`sfc_ros.cdr` reads them (the message definition's layout:
strings stay bytes, double arrays are byte-swapped as one block); only a sample that verifies is
deserialized. Which fields the canonical bytes take, in which order, is ``loop_auth.FIELDS`` alone:
a field added to a message and to FIELDS needs nothing here. tests/test_loop_auth.py checks the
bytes against ``loop_auth.canonical_bytes`` of rclpy's deserialization for every loop message.
"""
from __future__ import annotations

import operator
import struct
from typing import Callable, Dict, NamedTuple, Optional

from sfc_contract import loop_auth as la
from sfc_contract.authority import TAG_BYTES as _TAG

from . import cdr


class Signed(NamedTuple):
    """What a consumer checks of a serialized loop message (:func:`canonical`)."""
    canonical: bytes
    signer_id: str
    sequence: int
    tag: bytes
    step: int
    stamp_ns: int
    sequence_at: int          # offset of signer_sequence in the sample (signer_tag follows it)
    byte_order: str           # '<' or '>' (of the sample's CDR)


def _getter(indices) -> Callable[[list], tuple]:
    """values -> the tuple of values at ``indices`` (operator.itemgetter, also for 0 or 1 index)."""
    if not indices:
        return lambda v: ()
    if len(indices) == 1:
        i = indices[0]
        return lambda v: (v[i],)
    return operator.itemgetter(*indices)


class _Plan:
    """Where in a :class:`sfc_ros.cdr.Layout`'s values the fields of ``loop_auth.FIELDS[kind]`` are."""

    def __init__(self, kind: str, msg_type):
        self.kind = kind
        self.layout = lay = cdr.layout(msg_type)
        doubles, arrays, ints, strings, string_arrays = la.FIELDS[kind]

        def at(name: str, *kinds: str) -> int:
            i = lay.index.get(name)
            if i is None or lay.fields[i].kind not in kinds:
                raise TypeError(f"{msg_type.__name__}.{name}: not a field of kind {' / '.join(kinds)} "
                                f"(loop_auth.FIELDS[{kind!r}])")
            return i

        self.sec, self.nanosec = at("header.stamp.sec", "number"), at("header.stamp.nanosec", "number")
        self.step, self.signer_id = at("step", "number"), at("signer_id", "string")
        self.sequence, self.tag = at("signer_sequence", "number"), at("signer_tag", "bytes")
        tag = lay.fields[self.tag]
        if lay.names[-2:] != ("signer_sequence", "signer_tag") or lay.fields[self.sequence].code != "Q" \
                or tag.count * tag.size != _TAG:
            raise TypeError(f"{msg_type.__name__}: does not end with uint64 signer_sequence, "
                            f"uint8[{_TAG}] signer_tag")
        self.doubles = _getter([at(n, "number") for n in doubles])
        self.ints = _getter([at(n, "number") for n in ints])
        self.arrays = [(at(n, "numbers", "bytes"), lay.fields[lay.index[n]].code) for n in arrays]
        for i, code in self.arrays:
            if code != "d":
                raise TypeError(f"{msg_type.__name__}.{lay.names[i]}: canonical arrays are of float64")
        self.strings = _getter([at(n, "string") for n in strings])
        self.string_arrays = _getter([at(n, "strings") for n in string_arrays])


_PLANS: Dict[type, Dict[str, _Plan]] = {}
_NONE: Dict[str, _Plan] = {}


def plan(kind: str, msg_type) -> _Plan:
    """The plan of ``kind`` (a loop_auth message type) on ``msg_type`` (its sfc_interfaces class), built once."""
    p = _PLANS.get(msg_type, _NONE).get(kind)
    if p is None:
        p = _PLANS.setdefault(msg_type, {})[kind] = _Plan(kind, msg_type)
    return p


def canonical(kind: str, raw: bytes, msg_type) -> Optional[Signed]:
    """The canonical bytes (sfc_contract.loop_auth.canonical_bytes) and signer fields of a serialized
    ``msg_type`` message of ``kind``, read from its CDR bytes without decoding it. The cheapest check
    of a forged sample (a refusal costs this read and one HMAC). None when it is not plain CDR or
    does not fit the layout (deserialize it instead), when its signer id is not UTF-8 or a signed
    integer is outside int64."""
    p = _PLANS.get(msg_type, _NONE).get(kind) or plan(kind, msg_type)
    try:
        got = p.layout.read(raw)
        if got is None:
            return None
        e, v, end = got
        stamp = v[p.sec] * 1_000_000_000 + v[p.nanosec]
        step, sid, seq = v[p.step], v[p.signer_id], v[p.sequence]
        arrays = [(len(v[i]) >> 3, cdr.big_endian(v[i], code, e)) for i, code in p.arrays]
        can = la.canonical_join(kind, step, stamp, seq, sid, p.doubles(v), p.ints(v), arrays, p.strings(v),
                                p.string_arrays(v))
        return Signed(can, sid.decode("utf-8"), seq, v[p.tag], step, stamp, end - _TAG - 8, e)
    except (cdr.Unreadable, struct.error, UnicodeDecodeError, OverflowError):
        return None
