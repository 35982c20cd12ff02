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

import array
import struct
from typing import Callable, Dict, NamedTuple, Optional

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


# ------------------------------------------------------------------ canonical bytes from the wire
def _wstring(raw: bytes, off: int, e: str, n_raw: int):
    """(UTF-8 bytes without the NUL, next offset) of the CDR string at ``off`` (aligned to 4 here)."""
    off = _BASE + ((off - _BASE + 3) & -4)
    if off + 4 > n_raw:
        raise _Bad()
    (n,) = struct.unpack_from(e + "I", raw, off)
    off += 4
    if n > _MAX_STRING or off + n > n_raw:
        raise _Bad()
    return (raw[off:off + n - 1] if n else b""), off + n


def _wstrings(raw: bytes, off: int, e: str, n_raw: int):
    """(list of UTF-8 bytes, next offset) of the CDR string sequence at ``off`` (one loop, no call
    per string: a NARX state carries a dozen names)."""
    off = (off + 3) & -4                     # 4-alignment relative to _BASE (4) is absolute
    if off + 4 > n_raw:
        raise _Bad()
    unpack = struct.unpack_from
    fmt = e + "I"
    (k,) = unpack(fmt, raw, off)
    off += 4
    if k > _MAX_ITEMS:
        raise _Bad()
    out = []
    for _ in range(k):
        off = (off + 3) & -4
        (n,) = unpack(fmt, raw, off)
        off += 4
        if n > _MAX_STRING or off + n > n_raw:
            raise _Bad()
        out.append(raw[off:off + n - 1] if n else b"")
        off += n
    return out, off


def _wdoubles_be(raw: bytes, off: int, e: str, n_raw: int):
    """(count, big-endian IEEE bytes, next offset) of the CDR double sequence at ``off``."""
    off = _BASE + ((off - _BASE + 3) & -4)
    if off + 4 > n_raw:
        raise _Bad()
    (k,) = struct.unpack_from(e + "I", raw, off)
    off += 4
    if k > _MAX_ITEMS:
        raise _Bad()
    if k:
        off = _BASE + ((off - _BASE + 7) & -8)
    end = off + 8 * k
    if end > n_raw:
        raise _Bad()
    b = raw[off:end]
    if e == "<":
        a = array.array("d")
        a.frombytes(b)
        a.byteswap()
        b = a.tobytes()
    return k, b, end


def _wheader(raw: bytes, e: str, n_raw: int):
    """(stamp_ns, step, next offset) of the std_msgs/Header + uint32 step every loop message starts with."""
    if n_raw < 16:
        raise _Bad()
    sec, nanosec = struct.unpack_from(e + "iI", raw, _BASE)
    _frame, off = _wstring(raw, _BASE + 8, e, n_raw)
    off = _BASE + ((off - _BASE + 3) & -4)
    if off + 4 > n_raw:
        raise _Bad()
    (step,) = struct.unpack_from(e + "I", raw, off)
    return sec * 1_000_000_000 + nanosec, step, off + 4


def _wfixed(raw: bytes, off: int, e: str, n_raw: int, k: int):
    """``k`` doubles at ``off`` (aligned to 8) and the next offset."""
    off = _BASE + ((off - _BASE + 7) & -8)
    if off + 8 * k > n_raw:
        raise _Bad()
    return struct.unpack_from(f"{e}{k}d", raw, off), off + 8 * k


def _wsigner(raw: bytes, off: int, e: str, n_raw: int):
    sid, off = _wstring(raw, off, e, n_raw)
    off = _BASE + ((off - _BASE + 7) & -8)
    if off + 8 + _TAG > n_raw:
        raise _Bad()
    (seq,) = struct.unpack_from(e + "Q", raw, off)
    return sid, seq, raw[off + 8:off + 8 + _TAG], off


def _u8(raw: bytes, off: int, n_raw: int):
    if off >= n_raw:
        raise _Bad()
    return raw[off], off + 1


def _c_outlet(raw, e, n_raw):
    stamp, step, off = _wheader(raw, e, n_raw)
    d, off = _wfixed(raw, off, e, n_raw, 6)
    off = _BASE + ((off - _BASE + 3) & -4)
    if off + 4 > n_raw:
        raise _Bad()
    (count,) = struct.unpack_from(e + "I", raw, off)
    sid, seq, tag, at = _wsigner(raw, off + 4, e, n_raw)
    return at, la.OUTLET, stamp, step, sid, seq, tag, d, (count,), (), (), ()


def _c_feed(raw, e, n_raw):
    stamp, step, off = _wheader(raw, e, n_raw)
    d, off = _wfixed(raw, off, e, n_raw, 4)
    sid, seq, tag, at = _wsigner(raw, off, e, n_raw)
    return at, la.FEED, stamp, step, sid, seq, tag, d, (), (), (), ()


def _c_applied(raw, e, n_raw):
    stamp, step, off = _wheader(raw, e, n_raw)
    d, off = _wfixed(raw, off, e, n_raw, 3)
    source, off = _wstring(raw, off, e, n_raw)
    held, off = _u8(raw, off, n_raw)
    cid, off = _wstring(raw, off, e, n_raw)
    off = _BASE + ((off - _BASE + 7) & -8)
    if off + 8 + _TAG > n_raw:
        raise _Bad()
    (sequence,) = struct.unpack_from(e + "Q", raw, off)
    sid, seq, tag, at = _wsigner(raw, off + 8 + _TAG, e, n_raw)
    return at, la.APPLIED, stamp, step, sid, seq, tag, d, (1 if held else 0, sequence), (), (source, cid), ()


#: the wire bytes of the last NARX state's two name arrays (from their 4-aligned start) and what they
#: hold: every state of a run carries the same names, so a state whose bytes there are the same (one
#: comparison) skips the per-string reads (a third of a refused state's parsing)
_NAMES_SEEN: list = [b"", (), (), ""]


def _c_state(raw, e, n_raw):
    stamp, step, off = _wheader(raw, e, n_raw)
    lag, off = _u8(raw, off, n_raw)
    start = (off + 3) & -4
    span, outs, ins, order = _NAMES_SEEN
    if span and order == e and raw.startswith(span, start):
        off = start + len(span)
    else:
        outs, off = _wstrings(raw, off, e, n_raw)
        ins, off = _wstrings(raw, off, e, n_raw)
        _NAMES_SEEN[:] = [raw[start:off], outs, ins, e]
    ky, y, off = _wdoubles_be(raw, off, e, n_raw)
    ku, u, off = _wdoubles_be(raw, off, e, n_raw)
    (w,), off = _wfixed(raw, off, e, n_raw, 1)
    valid, off = _u8(raw, off, n_raw)
    reason, off = _wstring(raw, off, e, n_raw)
    sid, seq, tag, at = _wsigner(raw, off, e, n_raw)
    return (at, la.NARX_STATE, stamp, step, sid, seq, tag, (w,), (lag, 1 if valid else 0), ((ky, y), (ku, u)),
            (reason,), (outs, ins))


_CANONICAL = {la.OUTLET: _c_outlet, la.FEED: _c_feed, la.APPLIED: _c_applied, la.NARX_STATE: _c_state}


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


def canonical(kind: str, raw: bytes) -> Optional[Signed]:
    """The canonical bytes (sfc_contract.loop_auth.canonical_bytes) and signer fields of a serialized
    message of ``kind``, read from its CDR bytes without decoding it: strings stay bytes, doubles are
    byte-swapped as a block. The cheapest check of a forged sample (a refusal costs these reads and
    one HMAC). None when it is not plain CDR or does not fit the layout (deserialize it instead),
    or when its signer id is not UTF-8."""
    e = _ENCAPSULATIONS.get(bytes(raw[:2]))
    c = _CANONICAL.get(kind)
    if e is None or c is None:
        return None
    try:
        raw = bytes(raw)
        at, k, stamp, step, sid, seq, tag, d, ints, arrays, strings, string_arrays = c(raw, e, len(raw))
        can = la.canonical_join(k, step, stamp, seq, sid, d, ints, arrays, strings, string_arrays)
        return Signed(can, sid.decode("utf-8"), seq, tag, step, stamp, at, e)
    except (_Bad, struct.error, UnicodeDecodeError, IndexError, OverflowError):
        return None
