"""A FlowSetpoint read straight from its serialized (CDR) bytes, without building the message.

The plant subscribes to /sfc/setpoint raw and reads each sample with :func:`parse_setpoint`: the
layout of sfc_interfaces/msg/FlowSetpoint as :mod:`sfc_ros.cdr` reads it from the message
definition, with tighter bounds on its strings: a length over its bound (a 100 kB ``source``) is
refused from the length alone, the string never decoded or copied, so a flood of other publishers'
samples costs microseconds each. It reads up to the command's ``auth_tag``: the plant's own signer
fields after it are empty on a command and not read. A sample that does not fit (truncated, a string
over its bound) is an :class:`Oversized` naming the field (``length`` -1: the sample ends inside it);
one in another encoding (XCDR2 or anything unexpected) gives :data:`NOT_PLAIN_CDR`, and the caller
deserializes it the ordinary way. tests/test_authority.py checks the parser against rclpy's
deserialization.
"""
from __future__ import annotations

import operator
from typing import NamedTuple, Union

from sfc_contract.authority import MAX_ID_CHARS, MAX_SOURCE_CHARS

from . import cdr

#: returned for bytes that are not plain CDR (deserialize those with rclpy)
NOT_PLAIN_CDR = "not plain CDR"
#: longest frame_id read [bytes] (the contract's frame ids are a few characters)
MAX_FRAME_ID_BYTES = 256
#: the strings' bounds on the wire [bytes with the NUL]: UTF-8 has at most 4 bytes a character
LIMITS = {"header.frame_id": MAX_FRAME_ID_BYTES + 1, "source": 4 * MAX_SOURCE_CHARS + 1,
          "controller_id": 4 * MAX_ID_CHARS + 1}


class WireSetpoint(NamedTuple):
    sec: int
    nanosec: int
    frame_id: str
    step: int
    q_pm_m3s: float
    q_air_m3s: float
    q_tm_m3s: float
    source: str
    held: bool
    controller_id: str
    sequence: int
    auth_tag: bytes


class Oversized(NamedTuple):
    """A sample with a string over its bound (or that runs past the end): refuse it as it is."""

    field: str
    length: int        # bytes the sample claims for it (-1: the sample ends inside it)
    step: int


_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "header.frame_id", "step", "q_pm_m3s", "q_air_m3s",
           "q_tm_m3s", "source", "held", "controller_id", "sequence", "auth_tag")


_PLANS: dict = {}


def _plan(msg_type):
    lay = cdr.layout(msg_type, LIMITS, until="auth_tag")          # the plant's own signer fields follow
    _PLANS[msg_type] = p = (lay, operator.itemgetter(*(lay.index[n] for n in _FIELDS)), lay.index["step"])
    return p


def parse_setpoint(raw: bytes, msg_type) -> Union[WireSetpoint, Oversized, str]:
    """The fields of a serialized FlowSetpoint (``msg_type``: the sfc_interfaces class), an
    :class:`Oversized`, or :data:`NOT_PLAIN_CDR`."""
    lay, fields, i_step = _PLANS.get(msg_type) or _plan(msg_type)
    try:
        got = lay.read(raw)
    except cdr.Unreadable as exc:
        step = exc.values[i_step] if len(exc.values) > i_step else -1
        return Oversized(exc.field, exc.length, step)
    if got is None:
        return NOT_PLAIN_CDR
    v = got[1]
    sec, nanosec, frame_id, step, q_pm, q_air, q_tm, source, held, cid, sequence, tag = fields(v)
    src = source.decode("utf-8", "replace")
    if len(src) > MAX_SOURCE_CHARS:
        return Oversized("source", len(source) + 1, step)
    controller_id = cid.decode("utf-8", "replace")
    if len(controller_id) > MAX_ID_CHARS:
        return Oversized("controller_id", len(cid) + 1, step)
    return WireSetpoint(sec, nanosec, frame_id.decode("utf-8", "replace"), step, q_pm, q_air, q_tm, src,
                        bool(held), controller_id, sequence, tag)


def from_message(msg) -> WireSetpoint:
    """The same fields from a deserialized FlowSetpoint message."""
    st = msg.header.stamp
    return WireSetpoint(st.sec, st.nanosec, msg.header.frame_id, int(msg.step), msg.q_pm_m3s, msg.q_air_m3s,
                        msg.q_tm_m3s, msg.source, bool(msg.held), msg.controller_id, int(msg.sequence),
                        bytes(msg.auth_tag.tobytes()))


def oversized_reason(o: Oversized) -> str:
    if o.length < 0:
        return f"{o.field}: the sample ends inside it (truncated or malformed)"
    return f"{o.field} of {o.length} bytes on the wire (bounds: source {MAX_SOURCE_CHARS}, controller_id " \
           f"{MAX_ID_CHARS} characters)"
