"""sfc_contract.authority without ROS: tags, tampering, replays, wrong keys, key files; and the
plant's raw reader of FlowSetpoint bytes (sfc_ros.setpoint_wire) against rclpy's deserialization."""
from __future__ import annotations

import hashlib
import hmac
import math
import os
import stat
import struct

import numpy as np
import pytest

from sfc_contract import authority as au

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
STAMP_NS = 1_950 * 10**9 + 123
FIELDS = dict(step=7, stamp_ns=STAMP_NS, q_pm_m3s=3.3e-7, q_air_m3s=3.4e-7, q_tm_m3s=1.0e-5, source="mpc")


def signed(signer=None, **changes):
    """(fields, Signed) of a setpoint signed by ``signer`` (default: sfc_mpc_node with KEY)."""
    signer = signer or au.Signer(KEY, "sfc_mpc_node", first_sequence=100)
    f = dict(FIELDS, **changes)
    return f, signer.sign(**f)


def check(verifier, f, s, **over):
    args = dict(f, sequence=s.sequence, controller_id=s.controller_id, auth_tag=s.auth_tag)
    args.update(over)
    return verifier.check(**args)


# ------------------------------------------------------------------------------------------ tags
def test_tag_is_hmac_sha256_over_the_canonical_bytes():
    f, s = signed()
    assert s.controller_id == "sfc_mpc_node" and s.sequence == 100 and len(s.auth_tag) == au.TAG_BYTES
    raw = au.canonical_bytes(sequence=100, controller_id="sfc_mpc_node", **f)
    assert s.auth_tag == hmac.new(KEY, raw, hashlib.sha256).digest()
    # the canonical form: context, big-endian fixed fields, length-prefixed strings
    assert raw.startswith(au.CONTEXT)
    body = raw[len(au.CONTEXT):]
    assert struct.unpack(">IqdddQ", body[:44]) == (7, STAMP_NS, 3.3e-7, 3.4e-7, 1.0e-5, 100)
    assert body[44:] == b"\x00\x03mpc\x00\x0csfc_mpc_node"
    # each setpoint takes the next sequence number; a default signer starts at the wall clock [ns]
    signer = au.Signer(KEY, "c", first_sequence=5)
    assert [signer.sign(**FIELDS).sequence for _ in range(3)] == [5, 6, 7]
    assert au.Signer(KEY, "c").sign(**FIELDS).sequence > 1_600_000_000 * 10**9


def test_a_valid_tag_verifies_and_every_changed_field_does_not():
    v = au.Verifier({"sfc_mpc_node": KEY})
    f, s = signed()
    assert check(v, f, s) is None
    changes = dict(step=8, stamp_ns=STAMP_NS + 1, q_pm_m3s=3.3e-7 * (1 + 1e-15), q_air_m3s=3.5e-7,
                   q_tm_m3s=1.1e-5, source="fallback", sequence=101)
    for name, value in changes.items():
        cat, text = check(v, f, s, **{name: value})
        assert cat == au.BAD_TAG and "does not verify" in text, name
    # a flipped bit of the tag, a truncated tag
    tag = bytearray(s.auth_tag)
    tag[5] ^= 1
    assert check(v, f, s, auth_tag=bytes(tag))[0] == au.BAD_TAG
    assert check(v, f, s, auth_tag=s.auth_tag[:31])[0] == au.OVERSIZED
    # a field outside its wire type (a negative step) is a bad tag, not an exception
    assert check(v, f, s, step=-1)[0] == au.BAD_TAG


def test_wrong_key_unknown_controller_unsigned_and_not_allowed():
    v = au.Verifier({"sfc_mpc_node": KEY, "sfc_operator": OTHER_KEY})
    f, s = signed(au.Signer(OTHER_KEY, "sfc_mpc_node", first_sequence=1))      # the wrong key
    assert check(v, f, s)[0] == au.BAD_TAG
    f, s = signed(au.Signer(KEY, "rogue", first_sequence=1))                   # no key for this id
    cat, text = check(v, f, s)
    assert cat == au.UNKNOWN_CONTROLLER and "'rogue' has no key" in text
    assert check(v, f, s, controller_id="", auth_tag=b"")[0] == au.UNSIGNED
    assert check(v, f, s, controller_id="sfc_mpc_node", auth_tag=b"")[0] == au.UNSIGNED
    # the operator signs correctly, but only the controller commands now
    f, s = signed(au.Signer(OTHER_KEY, "sfc_operator", first_sequence=1), source="manual")
    assert check(v, f, s) is None
    cat, text = check(v, f, s, allowed=("sfc_mpc_node",))
    assert cat == au.WRONG_MODE and "does not command now" in text


def test_replays_are_refused_once_a_sequence_was_accepted():
    v = au.Verifier({"sfc_mpc_node": KEY})
    signer = au.Signer(KEY, "sfc_mpc_node", first_sequence=10)
    f1, s1 = signed(signer)
    f2, s2 = signed(signer, step=8)
    assert check(v, f1, s1) is None
    v.accept(s1.controller_id, s1.sequence)
    cat, text = check(v, f1, s1)                       # the same setpoint again
    assert cat == au.REPLAYED and "sequence 10 not above the last accepted 10" in text
    assert check(v, f2, s2) is None                    # the next one is new
    v.accept(s2.controller_id, s2.sequence)
    f0, s0 = signed(au.Signer(KEY, "sfc_mpc_node", first_sequence=5))   # an older, authentic one
    assert check(v, f0, s0)[0] == au.REPLAYED
    v.accept("sfc_mpc_node", 3)                        # accept never goes back
    assert v.last_sequence == {"sfc_mpc_node": 11}


def test_bounds_are_checked_on_lengths_only():
    huge = "x" * 100_000
    cat, text = au.check_bounds(huge, "", b"")
    assert cat == au.OVERSIZED and text == "source of 100000 characters (at most 32)" and huge not in text
    assert au.check_bounds("mpc", "c" * 65, b"")[0] == au.OVERSIZED
    assert au.check_bounds(b"mpc", "", b"")[0] == au.OVERSIZED        # not a str
    assert au.check_bounds("x" * 32, "c" * 64, b"\0" * 32) is None
    v = au.Verifier({"sfc_mpc_node": KEY})
    f, s = signed()
    assert check(v, f, s, source=huge)[0] == au.OVERSIZED
    with pytest.raises(ValueError, match="1 to 64 characters"):
        au.Signer(KEY, "c" * 65)
    with pytest.raises(ValueError, match="at least 32"):
        au.Signer(KEY[:31], "c")
    with pytest.raises(ValueError, match="at least 32"):
        au.Verifier({"c": KEY[:16]})


# ------------------------------------------------------------------------------------- key files
def test_key_file_round_trip_mode_0600(tmp_path):
    path = au.create_key_file(str(tmp_path / "authority.key"))
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    key = au.load_key(path)
    assert len(key) == au.NEW_KEY_BYTES and key == bytes.fromhex(open(path).read().strip())
    assert au.load_key(au.create_key_file(str(tmp_path / "b.key"))) != key     # fresh each time
    with pytest.raises(FileExistsError):
        au.create_key_file(path)                                                # never overwritten
    # hex with whitespace and line breaks, longer keys are fine
    p = tmp_path / "spaced.key"
    p.write_text("  " + "ab" * 20 + "\n" + "cd" * 20 + "\n")
    os.chmod(p, 0o400)
    assert au.load_key(str(p)) == bytes.fromhex("ab" * 20 + "cd" * 20)


@pytest.mark.parametrize("content,mode,fragment", [
    ("ab" * 32, 0o644, "mode 0644 lets others than its owner read or write it; chmod 600"),
    ("ab" * 32, 0o640, "mode 0640"),
    ("ab" * 32, 0o602, "mode 0602"),
    ("ab" * 31, 0o600, "key of 31 bytes, at least 32 needed"),
    ("zz" * 32, 0o600, "not hexadecimal text"),
    ("abc" * 31, 0o600, "not hexadecimal text"),
    ("", 0o600, "key of 0 bytes"),
    ("ab" * 4000, 0o600, "too large for a key file"),
])
def test_bad_key_files_are_refused_naming_the_file(tmp_path, content, mode, fragment):
    p = tmp_path / "bad.key"
    p.write_text(content)
    os.chmod(p, mode)
    with pytest.raises(au.KeyFileError) as ei:
        au.load_key(str(p))
    assert str(p) in str(ei.value) and fragment in str(ei.value), str(ei.value)


def test_missing_directory_and_empty_path_are_refused(tmp_path):
    with pytest.raises(au.KeyFileError, match="does not exist"):
        au.load_key(str(tmp_path / "nope.key"))
    with pytest.raises(au.KeyFileError, match="not a regular file"):
        au.load_key(str(tmp_path))
    with pytest.raises(au.KeyFileError, match="no path"):
        au.load_key("")
    assert issubclass(au.KeyFileError, ValueError)     # nodes report it as a configuration error


# ----------------------------------------------------------------------- the plant's raw reader
def _message(rng, source="mpc", controller_id="sfc_mpc_node"):
    from sfc_interfaces.msg import FlowSetpoint

    m = FlowSetpoint()
    m.header.stamp.sec = int(rng.integers(-2**31, 2**31))
    m.header.stamp.nanosec = int(rng.integers(0, 10**9))
    m.header.frame_id = "f" * int(rng.integers(0, 12))
    m.step = int(rng.integers(0, 2**32))
    m.q_pm_m3s, m.q_air_m3s, m.q_tm_m3s = (float(v) for v in rng.normal(0, 1e-5, 3))
    m.source, m.controller_id = source, controller_id
    m.held = bool(rng.integers(0, 2))
    m.sequence = int(rng.integers(0, 2**64, dtype=np.uint64))
    m.auth_tag = rng.integers(0, 256, 32, dtype=np.uint8)
    return m


def test_wire_reader_equals_rclpy_deserialization(ros_available):
    from rclpy.serialization import deserialize_message, serialize_message

    from sfc_interfaces.msg import FlowSetpoint
    from sfc_ros import setpoint_wire as wire

    rng = np.random.default_rng(3)
    for i in range(500):
        n_src, n_id = int(rng.integers(0, 33)), int(rng.integers(0, 65))
        m = _message(rng, "é" * (n_src // 2) if i % 5 == 0 else "s" * n_src, "c" * n_id)
        raw = serialize_message(m)
        assert wire.parse_setpoint(raw, FlowSetpoint) == wire.from_message(deserialize_message(raw, FlowSetpoint)), i
    nan = _message(rng)
    nan.q_pm_m3s = math.nan
    assert math.isnan(wire.parse_setpoint(serialize_message(nan), FlowSetpoint).q_pm_m3s)
    # over a bound: refused from the length alone, the string never decoded
    for field, n in (("source", 33), ("source", 100_000), ("controller_id", 65)):
        m = _message(rng, **{field: "x" * n})
        got = wire.parse_setpoint(serialize_message(m), FlowSetpoint)
        assert got == wire.Oversized(field, n + 1, m.step), (field, n)
        assert f"{field} of {n + 1} bytes on the wire" in wire.oversized_reason(got)
    # truncated bytes, another encapsulation
    m = _message(rng)
    raw = serialize_message(m)
    tag_end = raw.index(bytes(m.auth_tag.tobytes())) + 32      # the plant's signer fields follow it
    for cut in (3, 10, 30, tag_end - 1):
        assert isinstance(wire.parse_setpoint(raw[:cut], FlowSetpoint), (wire.Oversized, str)), cut
    assert wire.parse_setpoint(b"\x00\x07\x00\x00" + raw[4:], FlowSetpoint) is wire.NOT_PLAIN_CDR
