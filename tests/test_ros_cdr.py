"""sfc_ros.cdr, the one reader of serialized messages, against rclpy's serialization: every field of every
sfc_interfaces message (and std_msgs/Header) as rclpy deserializes it, for random messages built from
the definitions, at every alignment the header leaves and at the string lengths around each alignment;
every truncation refused naming a field; bounds checked before a string or sequence is read; a
big-endian sample (written by hand: rclpy writes little-endian only) read as its little-endian twin."""
from __future__ import annotations

import array
import math
import random
import struct

import pytest

pytestmark = pytest.mark.ros

_INT_RANGES = {"int8": (-2**7, 2**7 - 1), "uint8": (0, 2**8 - 1), "int16": (-2**15, 2**15 - 1),
               "uint16": (0, 2**16 - 1), "int32": (-2**31, 2**31 - 1), "uint32": (0, 2**32 - 1),
               "int64": (-2**63, 2**63 - 1), "uint64": (0, 2**64 - 1)}


def _types():
    from std_msgs.msg import Header

    import sfc_interfaces.msg as m

    return [m.FeedCondition, m.FlowSetpoint, m.ModeRequest, m.MpcDiagnostics, m.NarxState, m.OutletMeasurement,
            m.ParticleSizeDistribution, Header]


def _text(rnd, n=None):
    return "".join(rnd.choice("abµé_€") for _ in range(rnd.randint(0, 9) if n is None else n))


def _basic(rnd, typename):
    if typename == "boolean":
        return rnd.random() < 0.5
    if typename == "double":
        return rnd.choice((rnd.uniform(-1e3, 1e3), math.nan, -math.inf, 0.0, -0.0, 1e-300, 2.5e-7))
    if typename == "float":
        return struct.unpack("f", struct.pack("f", rnd.uniform(-1e3, 1e3)))[0]
    if typename == "octet":
        return bytes([rnd.randint(0, 255)])
    lo, hi = _INT_RANGES[typename]
    return rnd.choice((lo, hi, rnd.randint(lo, hi)))


def random_message(cls, rnd, text=None):
    """A message of ``cls`` with every field random, read from its definition (a field added to a
    message is covered without a change here). ``text``: how strings are drawn."""
    from rosidl_parser import definition as idl

    text = text or (lambda: _text(rnd))
    msg = cls()
    for name, t in zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES):
        if isinstance(t, idl.NamespacedType):
            import importlib

            value = random_message(getattr(importlib.import_module(".".join(t.namespaces)), t.name), rnd, text)
        elif isinstance(t, idl.BasicType):
            value = _basic(rnd, t.typename)
        elif isinstance(t, idl.AbstractString):
            value = text()
        elif isinstance(t, idl.Array):
            value = [_basic(rnd, t.value_type.typename) for _ in range(t.size)]
        else:
            n = rnd.choice((0, 1, 2, 3, rnd.randint(0, 30)))
            v = t.value_type
            value = [text() for _ in range(n)] if isinstance(v, idl.AbstractString) else \
                [_basic(rnd, v.typename) for _ in range(n)]
        setattr(msg, name, value)
    return msg


def _field(msg, dotted):
    for part in dotted.split("."):
        msg = getattr(msg, part)
    return msg


def assert_read_equals(lay, raw, back):
    """Every value the reader gives equals the deserialized message's (bit for bit for floats)."""
    from sfc_ros import cdr

    e, values, end = lay.read(raw)
    assert e == "<" and len(raw) - 8 <= end <= len(raw)     # rclpy's buffer may end in up to 8 spare bytes
    assert len(values) == len(lay.fields)
    for f, got in zip(lay.fields, values):
        want = _field(back, f.name)
        if f.kind == "number":
            if f.code in ("d", "f"):
                assert struct.pack("<" + f.code, got) == struct.pack("<" + f.code, want), f.name
            elif isinstance(want, bytes):       # octet
                assert bytes([got]) == want, f.name
            else:
                assert got == want and isinstance(got, bool) == isinstance(want, bool), f.name
        elif f.kind == "string":
            assert got == want.encode("utf-8"), f.name
        elif f.kind == "strings":
            assert got == tuple(s.encode("utf-8") for s in want), f.name
        else:                                   # numbers as bytes (arrays, sequences)
            want_bytes = want.tobytes() if hasattr(want, "tobytes") else \
                array.array(cdr._ARRAY_CODES[f.code], want).tobytes()
            assert cdr.numbers(got, f.code, e).tobytes() == want_bytes, f.name


def test_every_field_of_every_message_equals_rclpy(ros_available):
    from rclpy.serialization import deserialize_message, serialize_message

    from sfc_ros import cdr

    rnd = random.Random(26)
    for cls in _types():
        lay = cdr.layout(cls)
        assert lay.names == tuple(lay.names) and len(set(lay.names)) == len(lay.names)
        for i in range(150):
            msg = random_message(cls, rnd)
            raw = serialize_message(msg)
            assert_read_equals(lay, raw, deserialize_message(raw, cls))


def test_at_every_alignment_and_string_length_edge(ros_available):
    """frame_id of 0..8 bytes shifts everything after the header through every residue mod 8; every
    string of 0..9 bytes (the NUL makes 1..10) crosses the 4- and 8-alignments of what follows it."""
    from rclpy.serialization import deserialize_message, serialize_message

    from sfc_ros import cdr

    rnd = random.Random(5)
    for cls in _types():
        lay = cdr.layout(cls)
        for n in range(10):
            msg = random_message(cls, rnd, text=lambda n=n: "x" * n)
            for frame in range(9):
                (msg.header if hasattr(msg, "header") else msg).frame_id = "f" * frame
                raw = serialize_message(msg)
                assert_read_equals(lay, raw, deserialize_message(raw, cls))


def test_the_names_of_the_last_state_are_reused_only_when_their_bytes_are_the_same(ros_available):
    """A sequence of strings whose bytes are the last one's is not read again; names one byte apart, or
    of the same bytes at another alignment, are read (NARX states of one run carry the same names)."""
    from rclpy.serialization import deserialize_message, serialize_message

    from sfc_interfaces.msg import NarxState
    from sfc_ros import cdr

    lay = cdr.layout(NarxState)
    i_out, i_in = lay.index["output_names"], lay.index["input_names"]
    for i in range(40):
        outs = ["t_pm_k", "d90_m"] if i % 3 else ["t_pm_k", "d90_n"]
        ins = ["q_pm_m3s"] if i % 4 else ["q_pm_m3t", ""]
        msg = NarxState(step=i, lag=i % 7, output_names=outs, input_names=ins, y_history=[float(i)] * (i % 5))
        msg.header.frame_id = "f" * (i % 9)
        raw = serialize_message(msg)
        values = lay.read(raw)[1]
        assert values[i_out] == tuple(s.encode() for s in outs) and values[i_in] == tuple(s.encode() for s in ins)
        assert_read_equals(lay, raw, deserialize_message(raw, NarxState))


def test_every_truncation_is_refused_naming_a_field(ros_available):
    from rclpy.serialization import serialize_message

    from sfc_ros import cdr

    rnd = random.Random(9)
    for cls in _types():
        lay = cdr.layout(cls)
        for _ in range(3):
            raw = serialize_message(random_message(cls, rnd))
            assert lay.read(raw[:1]) is None and lay.read(b"") is None
            for cut in range(2, lay.read(raw)[2]):
                with pytest.raises(cdr.Unreadable) as exc:
                    lay.read(raw[:cut])
                assert exc.value.field in lay.names and exc.value.length == -1, cut
                assert len(exc.value.values) <= lay.names.index(exc.value.field), cut     # what came before


def test_bounds_are_checked_before_a_string_or_sequence_is_read(ros_available):
    from rclpy.serialization import serialize_message

    from sfc_interfaces.msg import FlowSetpoint, NarxState
    from sfc_ros import cdr

    lay = cdr.layout(FlowSetpoint, {"source": 6, "header.frame_id": 3})
    assert lay is cdr.layout(FlowSetpoint, {"header.frame_id": 3, "source": 6})       # built once
    ok = FlowSetpoint(step=12, source="abcde")
    ok.header.frame_id = "ab"
    assert lay.read(serialize_message(ok))[1][lay.index["source"]] == b"abcde"
    for field, value, claimed in (("source", "abcdef", 7), ("source", "x" * 100_000, 100_001),
                                  ("header.frame_id", "abc", 4)):
        m = FlowSetpoint(step=12)
        m.header.frame_id = "ab"
        _set(m, field, value)
        with pytest.raises(cdr.Unreadable) as exc:
            lay.read(serialize_message(m))
        assert (exc.value.field, exc.value.length) == (field, claimed)
        if field == "source":                     # what was read before it: the step
            assert exc.value.values[lay.index["step"]] == 12
    # a sequence over its bound (a claimed count, nothing after it read), the strings of one
    st = cdr.layout(NarxState, {"y_history": 3, "output_names[]": 4})
    with pytest.raises(cdr.Unreadable) as exc:
        st.read(serialize_message(NarxState(y_history=[1.0] * 4)))
    assert (exc.value.field, exc.value.length) == ("y_history", 4)
    with pytest.raises(cdr.Unreadable) as exc:
        st.read(serialize_message(NarxState(output_names=["abc", "abcd"])))
    assert (exc.value.field, exc.value.length) == ("output_names", 5)
    raw = bytearray(serialize_message(NarxState()))
    assert cdr.layout(NarxState).read(bytes(raw)) is not None
    raw[0:2] = b"\x00\x07"                                   # XCDR2: not read, deserialize it instead
    assert cdr.layout(NarxState).read(bytes(raw)) is None
    # a read up to a field: what follows is neither read nor required
    head = cdr.layout(FlowSetpoint, until="auth_tag")
    raw = serialize_message(ok)
    e, values, end = head.read(raw[:end_of(raw, "auth_tag", FlowSetpoint)])
    assert head.names[-1] == "auth_tag" and values[-1] == bytes(32)


def end_of(raw, field, cls):
    from sfc_ros import cdr

    return cdr.layout(cls, until=field).read(raw)[2]


def _set(m, dotted, value):
    *path, last = dotted.split(".")
    for p in path:
        m = getattr(m, p)
    setattr(m, last, value)


def test_what_the_reader_does_not_read_is_refused_when_the_layout_is_built(ros_available):
    from diagnostic_msgs.msg import DiagnosticArray

    from sfc_ros import cdr

    with pytest.raises(TypeError, match="status: a sequence of NamespacedType"):
        cdr.layout(DiagnosticArray)


class _BigEndianWriter:
    """Plain CDR, big-endian, written field by field by hand (the oracle of the big-endian reader:
    rclpy writes little-endian only)."""

    def __init__(self):
        self.b = bytearray(b"\x00\x00\x00\x00")          # CDR_BE

    def put(self, fmt: str, *values, align: int = 0):
        size = struct.calcsize(">" + fmt)
        a = align or size
        self.b += bytes((-(len(self.b) - 4)) % a)
        self.b += struct.pack(">" + fmt, *values)

    def string(self, s: str):
        raw = s.encode("utf-8") + b"\x00"
        self.put("I", len(raw))
        self.b += raw


def test_big_endian_samples_read_as_little_endian_ones(ros_available):
    """An outlet written big-endian by hand gives the values and the canonical bytes of the same
    outlet serialized by rclpy (little-endian), at every header alignment."""
    from rclpy.serialization import serialize_message

    from sfc_contract import loop_auth as la
    from sfc_interfaces.msg import OutletMeasurement
    from sfc_ros import cdr, loop_wire

    lay = cdr.layout(OutletMeasurement)
    for frame in range(9):
        m = OutletMeasurement(step=77, t_pm_k=300.25, t_tm_k=-1.5, c_pm_kgkg=math.nan, d10_m=1e-4, d50_m=2e-4,
                              d90_m=3e-4, particle_count=12345, signer_id="sfc_plänt", signer_sequence=2**63 + 5,
                              signer_tag=list(range(32)))
        m.header.stamp.sec, m.header.stamp.nanosec = -7, 999_999_999
        m.header.frame_id = "f" * frame
        w = _BigEndianWriter()
        w.put("iI", m.header.stamp.sec, m.header.stamp.nanosec, align=4)
        w.string(m.header.frame_id)
        w.put("I", m.step)
        w.put("6d", m.t_pm_k, m.t_tm_k, m.c_pm_kgkg, m.d10_m, m.d50_m, m.d90_m, align=8)
        w.put("I", m.particle_count)
        w.string(m.signer_id)
        w.put("Q", m.signer_sequence)
        w.put("32s", bytes(range(32)), align=1)
        be, le = bytes(w.b), serialize_message(m)
        e, got, end = lay.read(be)
        assert e == ">" and end == len(be)
        want = lay.read(le)[1]
        assert [struct.pack(">d", v) if isinstance(v, float) else v for v in got] == \
            [struct.pack(">d", v) if isinstance(v, float) else v for v in want], frame
        c_be = loop_wire.canonical(la.OUTLET, be, OutletMeasurement)
        c_le = loop_wire.canonical(la.OUTLET, le, OutletMeasurement)
        assert c_be.canonical == c_le.canonical and c_be.byte_order == ">" and c_le.byte_order == "<"
        assert struct.unpack_from(">Q", be, c_be.sequence_at)[0] == m.signer_sequence
