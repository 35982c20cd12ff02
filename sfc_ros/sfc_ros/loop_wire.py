"""The signed fields of the loop's messages read straight from their serialized (CDR) bytes.

A consumer verifies a sample before it uses it (sfc_contract.loop_auth); under a flood of forged
samples most of them are refused, and building rclpy's message object for each (22-140 µs here, a
NarxState with its string and double arrays the most) cost more than the check. So
:class:`sfc_ros.input_auth.NodeAuth` subscribes raw and reads what the tag covers with
:func:`parse` (a few ``struct`` reads, plain CDR / XCDR1 as Fast DDS writes ROS 2 messages; the
layouts of sfc_interfaces/msg below); only a sample that verifies is deserialized. Anything that is
not plain CDR, or does not fit its layout, gives None and the caller deserializes it the ordinary
way. tests/test_loop_auth.py checks the reader against rclpy's serialization.
"""
from __future__ import annotations

import struct
from typing import Callable, Dict, Optional

from sfc_contract import loop_auth as la
from sfc_contract.authority import TAG_BYTES as _TAG

_BASE = 4
_MAX_STRING = 1 << 20          # bytes: a longer string is not one of the loop's
_MAX_ITEMS = 1 << 16


class _Bad(Exception):
    pass


class _Reader:
    __slots__ = ("raw", "off", "e", "n")

    def __init__(self, raw: bytes, e: str):
        self.raw, self.off, self.e, self.n = raw, _BASE, e, len(raw)

    def _align(self, k: int) -> None:
        self.off = _BASE + ((self.off - _BASE + k - 1) & -k)

    def take(self, fmt: str, size: int, align: int):
        self._align(align)
        if self.off + size > self.n:
            raise _Bad()
        v = struct.unpack_from(self.e + fmt, self.raw, self.off)
        self.off += size
        return v

    def u8(self) -> int:
        if self.off >= self.n:
            raise _Bad()
        v = self.raw[self.off]
        self.off += 1
        return v

    def u32(self) -> int:
        return self.take("I", 4, 4)[0]

    def f64s(self, k: int):
        return self.take(f"{k}d", 8 * k, 8)

    def string(self) -> str:
        n = self.u32()
        if n > _MAX_STRING or self.off + n > self.n:
            raise _Bad()
        s = self.raw[self.off:self.off + n - 1].decode("utf-8") if n else ""
        self.off += n
        return s

    def strings(self):
        k = self.u32()
        if k > _MAX_ITEMS:
            raise _Bad()
        return [self.string() for _ in range(k)]

    def f64_seq(self):
        k = self.u32()
        if k > _MAX_ITEMS:
            raise _Bad()
        return self.f64s(k) if k else ()

    def signer(self, d: dict) -> dict:
        d["signer_id"] = self.string()
        (d["signer_sequence"],) = self.take("Q", 8, 8)
        if self.off + _TAG > self.n:
            raise _Bad()
        d["signer_tag"] = self.raw[self.off:self.off + _TAG]
        self.off += _TAG
        return d


def _header(r: _Reader, d: dict) -> None:
    sec, nanosec = r.take("iI", 8, 4)
    d["stamp_ns"] = sec * 1_000_000_000 + nanosec
    r.string()                                  # frame_id (not signed)
    d["step"] = r.u32()


def _outlet(r: _Reader) -> dict:
    d: dict = {}
    _header(r, d)
    d["t_pm_k"], d["t_tm_k"], d["c_pm_kgkg"], d["d10_m"], d["d50_m"], d["d90_m"] = r.f64s(6)
    d["particle_count"] = r.u32()
    return r.signer(d)


def _feed(r: _Reader) -> dict:
    d: dict = {}
    _header(r, d)
    d["w_cryst"], d["c_in_kgkg"], d["t_pm_in_k"], d["t_tm_in_k"] = r.f64s(4)
    return r.signer(d)


def _applied(r: _Reader) -> dict:
    d: dict = {}
    _header(r, d)
    d["q_pm_m3s"], d["q_air_m3s"], d["q_tm_m3s"] = r.f64s(3)
    d["source"] = r.string()
    d["held"] = r.u8() != 0
    d["controller_id"] = r.string()
    (d["sequence"],) = r.take("Q", 8, 8)
    r.off += _TAG                        # the command's auth_tag (not in the plant's tag)
    return r.signer(d)


def _state(r: _Reader) -> dict:
    d: dict = {}
    _header(r, d)
    d["lag"] = r.u8()
    d["output_names"] = r.strings()
    d["input_names"] = r.strings()
    d["y_history"] = r.f64_seq()
    d["u_history"] = r.f64_seq()
    (d["w_cryst"],) = r.f64s(1)
    d["valid"] = r.u8() != 0
    d["reason"] = r.string()
    return r.signer(d)


PARSERS: Dict[str, Callable[[_Reader], dict]] = {la.OUTLET: _outlet, la.FEED: _feed, la.APPLIED: _applied,
                                                 la.NARX_STATE: _state}
_ENCAPSULATIONS = {b"\x00\x01": "<", b"\x00\x00": ">"}       # CDR_LE, CDR_BE


def parse(kind: str, raw: bytes) -> Optional[dict]:
    """The signed fields of a serialized message of ``kind`` (names as in loop_auth.FIELDS, plus
    step, stamp_ns, signer_id, signer_sequence, signer_tag), or None (not plain CDR, or not this
    layout: deserialize it instead)."""
    e = _ENCAPSULATIONS.get(bytes(raw[:2]))
    parser = PARSERS.get(kind)
    if e is None or parser is None:
        return None
    try:
        return parser(_Reader(bytes(raw), e))
    except (_Bad, struct.error, UnicodeDecodeError, IndexError):
        return None
