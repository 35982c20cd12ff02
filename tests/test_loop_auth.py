"""Producer authentication of the loop's messages (sfc_contract.loop_auth), without processes: canonical
bytes per type, tags, signer ids, sequences, key rings, refusal reasons; and the same on real ROS
messages (rclpy serialization round trip: the tag still verifies after the wire)."""
from __future__ import annotations

import os
import stat
from types import SimpleNamespace

import pytest

from sfc_contract import loop_auth as la
from sfc_contract.authority import KeyFileError, new_key


def _stamp(sec=5000, nanosec=7):
    return SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec))


def outlet(step=3, d90=400e-6, sec=5000):
    return SimpleNamespace(header=_stamp(sec), step=step, t_pm_k=300.0, t_tm_k=301.0, c_pm_kgkg=0.1, d10_m=1e-4,
                           d50_m=2e-4, d90_m=d90, particle_count=1234)


def state(step=3, scale=1.0):
    return SimpleNamespace(header=_stamp(), step=step, lag=2, w_cryst=0.01, valid=True, reason="",
                           y_history=[scale * v for v in (1.0, 2.0, 3.0, 4.0)], u_history=[1e-6, 2e-6],
                           output_names=["a", "b"], input_names=["q"])


def signed(signer, kind, msg):
    sid, seq, t = signer.sign(kind, msg)
    msg.signer_id, msg.signer_sequence, msg.signer_tag = sid, seq, t
    return msg


@pytest.fixture
def keys():
    return {la.PLANT_ID: new_key(), la.ESTIMATOR_ID: new_key(), la.MPC_ID: new_key()}


def verifier(keys, **trusted):
    return la.InputVerifier({k: keys[k] for k in (la.PLANT_ID, la.ESTIMATOR_ID)},
                            trusted or {la.OUTLET: la.PLANT_ID, la.NARX_STATE: la.ESTIMATOR_ID})


def test_canonical_bytes_cover_every_field_step_stamp_signer_and_sequence():
    base = la.canonical_bytes(la.OUTLET, outlet(), 3, 5, "sfc_plant", 9)
    assert base == la.canonical_bytes(la.OUTLET, outlet(), 3, 5, "sfc_plant", 9)
    for name in ("t_pm_k", "t_tm_k", "c_pm_kgkg", "d10_m", "d50_m", "d90_m"):
        m = outlet()
        setattr(m, name, getattr(m, name) * (1 + 1e-15) + 1e-300)
        assert la.canonical_bytes(la.OUTLET, m, 3, 5, "sfc_plant", 9) != base, name
    m = outlet()
    m.particle_count += 1
    assert la.canonical_bytes(la.OUTLET, m, 3, 5, "sfc_plant", 9) != base
    assert la.canonical_bytes(la.OUTLET, outlet(), 4, 5, "sfc_plant", 9) != base
    assert la.canonical_bytes(la.OUTLET, outlet(), 3, 6, "sfc_plant", 9) != base
    assert la.canonical_bytes(la.OUTLET, outlet(), 3, 5, "sfc_plan", 9) != base
    assert la.canonical_bytes(la.OUTLET, outlet(), 3, 5, "sfc_plant", 10) != base
    # another type over the same numbers is other bytes (domain separation)
    fake = SimpleNamespace(w_cryst=300.0, c_in_kgkg=301.0, t_pm_in_k=0.1, t_tm_in_k=1e-4)
    assert la.canonical_bytes(la.FEED, fake, 3, 5, "sfc_plant", 9)[:40] != base[:40]
    # arrays and string arrays: moving a value between them changes the bytes
    a, b = state(), state()
    b.output_names = ["a", "b", ""]
    assert la.canonical_bytes(la.NARX_STATE, a, 3, 5, "x", 1) != la.canonical_bytes(la.NARX_STATE, b, 3, 5, "x", 1)


def test_verifier_accepts_the_trusted_producer_and_refuses_the_rest_by_reason(keys):
    plant = la.LoopSigner(keys[la.PLANT_ID], la.PLANT_ID)
    est = la.LoopSigner(keys[la.ESTIMATOR_ID], la.ESTIMATOR_ID)
    v = verifier(keys)
    good = signed(plant, la.OUTLET, outlet())
    assert v.verify(la.OUTLET, good) is None
    # the same sample again: a duplicate (harmless, not an alarm); an older one of the signer: a replay
    older = signed(la.LoopSigner(keys[la.PLANT_ID], la.PLANT_ID, first_sequence=1), la.OUTLET, outlet(step=1))
    assert v.verify(la.OUTLET, good).category == la.DUPLICATE
    assert v.verify(la.OUTLET, older).category == la.REPLAYED
    # forged: a lower d90 under the old tag, another key, unsigned, unknown signer, the wrong producer
    forged = signed(plant, la.OUTLET, outlet(step=4))
    forged.d90_m = 100e-6
    assert v.verify(la.OUTLET, forged).category == la.BAD_TAG
    other_key = signed(la.LoopSigner(new_key(), la.PLANT_ID), la.OUTLET, outlet(step=4))
    assert v.verify(la.OUTLET, other_key).category == la.BAD_TAG
    unsigned = outlet(step=4)
    unsigned.signer_id, unsigned.signer_sequence, unsigned.signer_tag = "", 0, bytes(32)
    assert v.verify(la.OUTLET, unsigned).category == la.UNSIGNED
    mpc = signed(la.LoopSigner(keys[la.MPC_ID], la.MPC_ID), la.OUTLET, outlet(step=4))
    assert v.verify(la.OUTLET, mpc).category == la.UNKNOWN_SIGNER
    by_est = signed(est, la.OUTLET, outlet(step=4))
    assert v.verify(la.OUTLET, by_est).category == la.UNTRUSTED_SIGNER
    big = outlet(step=4)
    big.signer_id, big.signer_sequence, big.signer_tag = "x" * 100, 1, bytes(32)
    assert v.verify(la.OUTLET, big).category == la.OVERSIZED
    # the next genuine one still passes: refusals burn no sequence number
    assert v.verify(la.OUTLET, signed(plant, la.OUTLET, outlet(step=4))) is None
    assert v.refused[(la.OUTLET, la.BAD_TAG)] == 2
    assert v.accepted[la.OUTLET] == 2
    window, last = v.take_window()
    assert la.alarm_in(window) and sum(window.values()) == 8
    assert not la.alarm_in({(la.OUTLET, la.DUPLICATE): 3})
    assert v.take_window()[0] == {}
    # sequences are tracked per (signer, type): one signer's counter shared by two types
    s = signed(est, la.NARX_STATE, state(step=4))
    assert v.verify(la.NARX_STATE, s) is None
    state_of_other_point = signed(est, la.NARX_STATE, state(step=5, scale=0.6))
    state_of_other_point.y_history = state(step=5).y_history
    assert v.verify(la.NARX_STATE, state_of_other_point).category == la.BAD_TAG


def test_keyring_files_mode_0600_and_their_refusals(tmp_path, keys):
    p = la.write_keyring(str(tmp_path / "a.keyring"), keys)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    assert la.load_keyring(p) == keys
    with pytest.raises(FileExistsError):
        la.write_keyring(p, keys)
    os.chmod(p, 0o640)
    with pytest.raises(KeyFileError, match="chmod 600"):
        la.load_keyring(p)
    with pytest.raises(KeyFileError, match="does not exist"):
        la.load_keyring(str(tmp_path / "none"))
    for text, problem in (("sfc_plant zz\n", "not hexadecimal"), ("sfc_plant 00ff\n", "at least 32"),
                          ("one\n", "expected"), ("", "holds no key"),
                          (f"a {'00' * 32}\na {'11' * 32}\n", "given twice")):
        q = tmp_path / f"bad{len(problem)}.keyring"
        q.write_text(text)
        q.chmod(0o600)
        with pytest.raises(KeyFileError, match=problem):
            la.load_keyring(str(q))


def test_provisioned_rings_hold_only_what_each_node_needs(tmp_path):
    rings = la.provision_keyrings(str(tmp_path), roles=("plant", "estimator", "mpc", "recorder"))
    got = {role: la.load_keyring(p) for role, p in rings.items()}
    assert set(got["plant"]) == {la.PLANT_ID}
    assert set(got["estimator"]) == {la.ESTIMATOR_ID, la.PLANT_ID}
    assert set(got["mpc"]) == {la.MPC_ID, la.ESTIMATOR_ID, la.PLANT_ID}
    assert set(got["recorder"]) == {la.PLANT_ID, la.ESTIMATOR_ID, la.MPC_ID}
    assert got["plant"][la.PLANT_ID] == got["estimator"][la.PLANT_ID] == got["mpc"][la.PLANT_ID]
    assert len({got["plant"][la.PLANT_ID], got["estimator"][la.ESTIMATOR_ID], got["mpc"][la.MPC_ID]}) == 3
    for p in rings.values():
        assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    # the estimator cannot sign as the MPC: its ring has no such key
    with pytest.raises(KeyFileError, match="no key of its own node"):
        la.LoopSigner.from_keyring(got["estimator"], la.MPC_ID, rings["estimator"])
    # provisioning again replaces the rings with new keys
    again = la.provision_keyrings(str(tmp_path))
    assert la.load_keyring(again["plant"])[la.PLANT_ID] != got["plant"][la.PLANT_ID]


def test_publisher_watch_names_foreign_nodes_and_unresolved_ones_by_gid_only_when_they_persist():
    now = [0.0]
    w = la.PublisherWatch("/sfc/plant/outlet", "sfc_plant", grace_s=10.0, clock=lambda: now[0])
    own = la.Endpoint("/sfc_plant", "aa" * 16)
    assert w.update([own]) == ()
    # a participant still being discovered: not an alarm at once (the false ERROR of issue 18),
    # nor while its name may still come (a loaded host, a lossy link: seconds)
    ghost = la.Endpoint("_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_", "0f0e")
    assert w.update([own, ghost]) == ()
    now[0] = 9.0
    assert w.update([own, ghost]) == ()
    assert w.update([own, la.Endpoint("/sfc_plant", "aa" * 12 + "01" * 4)]) == ()   # 2 writers, 1 process
    # gone and back: its grace starts again; still unresolved after the grace: named by its gid,
    # never by the placeholder
    w.update([own, ghost])
    now[0] = 19.5
    problems = w.update([own, ghost])
    assert problems and "unknown publisher at gid 0f0e" in problems[0]
    assert "_NODE_NAME_UNKNOWN_" not in " ".join(problems)
    problems = w.update([own, la.Endpoint("/sfc_rogue", "bb")])
    assert "/sfc_rogue" in problems[0]
    problems = w.update([own, la.Endpoint("/sfc_plant", "cc" * 16)])
    assert "2 processes publish as 'sfc_plant'" in problems[0] and "cc" * 12 in problems[0]


@pytest.mark.ros
def test_tags_survive_the_wire_for_every_signed_message_type(ros_available, keys):
    """A real message signed, serialized, deserialized by rclpy and verified: the canonical bytes are
    those of what the consumer receives (arrays, NaN, strings)."""
    import math

    from rclpy.serialization import deserialize_message, serialize_message

    from sfc_interfaces.msg import FeedCondition, FlowSetpoint, MpcDiagnostics, NarxState, OutletMeasurement

    plant = la.LoopSigner(keys[la.PLANT_ID], la.PLANT_ID)
    est = la.LoopSigner(keys[la.ESTIMATOR_ID], la.ESTIMATOR_ID)
    mpc = la.LoopSigner(keys[la.MPC_ID], la.MPC_ID)
    v = la.InputVerifier(dict(keys), {la.OUTLET: la.PLANT_ID, la.FEED: la.PLANT_ID, la.APPLIED: la.PLANT_ID,
                                      la.NARX_STATE: la.ESTIMATOR_ID, la.MPC_DIAGNOSTICS: la.MPC_ID})
    om = OutletMeasurement(step=7, d90_m=math.nan, particle_count=4)
    om.header.stamp.sec, om.header.stamp.nanosec = 350, 12
    fm = FeedCondition(step=7, w_cryst=0.01)
    am = FlowSetpoint(step=6, q_pm_m3s=1e-7, source="mpc", held=True, controller_id="sfc_mpc_node", sequence=99)
    sm = NarxState(step=7, lag=2, output_names=["a", "b"], input_names=["q"], y_history=[1.0, 2.0, 3.0, 4.0],
                   u_history=[1e-7, 2e-7], w_cryst=0.01, valid=False, reason="warm-up")
    dm = MpcDiagnostics(step=7, model_kind="nn", status="Solve_Succeeded", predicted_d90_m=[1e-4, 2e-4],
                        fallback_reason="")
    for kind, msg, signer in ((la.OUTLET, om, plant), (la.FEED, fm, plant), (la.APPLIED, am, plant),
                              (la.NARX_STATE, sm, est), (la.MPC_DIAGNOSTICS, dm, mpc)):
        sid, seq, t = signer.sign(kind, msg)
        msg.signer_id, msg.signer_sequence, msg.signer_tag = sid, seq, list(t)
        back = deserialize_message(serialize_message(msg), type(msg))
        assert v.check(kind, back, back.signer_id, back.signer_sequence, back.signer_tag.tobytes()) is None, kind
        back.step += 1
        assert v.check(kind, back, back.signer_id, back.signer_sequence,
                       back.signer_tag.tobytes()).category == la.BAD_TAG


def _loop_types():
    from sfc_interfaces.msg import (
        FeedCondition,
        FlowSetpoint,
        ModeRequest,
        MpcDiagnostics,
        NarxState,
        OutletMeasurement,
    )

    return {la.OUTLET: OutletMeasurement, la.FEED: FeedCondition, la.APPLIED: FlowSetpoint,
            la.NARX_STATE: NarxState, la.MPC_DIAGNOSTICS: MpcDiagnostics, la.MODE_REQUEST: ModeRequest}


@pytest.mark.ros
def test_the_raw_reader_gives_the_verdict_of_rclpys_message(ros_available, keys):
    """sfc_ros.loop_wire reads what the tag covers from the CDR bytes: for every loop message type the
    same canonical bytes as the deserialized message and the same verdict (a changed byte fails)."""
    import math

    from rclpy.serialization import deserialize_message, serialize_message

    from sfc_ros import loop_wire

    types = _loop_types()
    assert set(types) == set(la.FIELDS)
    signers = {k: la.LoopSigner(keys[la.PLANT_ID], la.PLANT_ID) for k in types}
    msgs = {
        la.OUTLET: types[la.OUTLET](step=7, t_pm_k=300.5, d90_m=math.nan, particle_count=4),
        la.FEED: types[la.FEED](step=7, w_cryst=0.01, c_in_kgkg=0.2, t_pm_in_k=323.0, t_tm_in_k=324.0),
        la.APPLIED: types[la.APPLIED](step=6, q_pm_m3s=1e-7, q_air_m3s=2e-7, q_tm_m3s=3e-7, source="fallback",
                                      held=True, controller_id="sfc_mpc_node", sequence=99, auth_tag=list(range(32))),
        la.NARX_STATE: types[la.NARX_STATE](step=7, lag=3, output_names=["a", "bé", ""], input_names=["q"],
                                            y_history=[1.0, -2.5, 3e-9], u_history=[1e-7], w_cryst=0.01,
                                            valid=False, reason="warm-up: 1 of 4"),
        la.MPC_DIAGNOSTICS: types[la.MPC_DIAGNOSTICS](step=7, model_kind="cqr", success=True, status="Solve_Succeeded",
                                                      solve_time_s=0.25, iterations=17, n_scenarios=3, horizon=2,
                                                      predicted_d90_m=[4e-4] * 6, d90_max_m=6e-4, q_tm_m3s=1e-5),
        la.MODE_REQUEST: types[la.MODE_REQUEST](step=0, mode="manual"),
    }
    for kind, msg in msgs.items():
        msg.header.stamp.sec, msg.header.stamp.nanosec = 350, 12
        msg.header.frame_id = "sfc_outlet"
        signers[kind].sign_msg(kind, msg)
        msg.signer_tag = list(msg.signer_tag)
        raw = serialize_message(msg)
        back = deserialize_message(raw, type(msg))
        c = loop_wire.canonical(kind, raw, type(msg))
        assert c is not None, kind
        assert c.canonical == la.canonical_bytes(kind, back, back.step, la.msg_stamp_ns(back), back.signer_id,
                                                 back.signer_sequence), kind
        v = la.InputVerifier(dict(keys), {kind: la.PLANT_ID})
        assert v.check(kind, None, c.signer_id, c.sequence, c.tag, canonical=c.canonical) is None
        assert v.check(kind, back, back.signer_id, back.signer_sequence, back.signer_tag.tobytes()) is None
        bad = bytearray(raw)
        bad[5] ^= 0x01                            # the stamp (its seconds)
        g = loop_wire.canonical(kind, bytes(bad), type(msg))
        assert g is None or v.check(kind, None, g.signer_id, g.sequence, g.tag, canonical=g.canonical) is not None


@pytest.mark.ros
def test_canonical_bytes_read_from_the_wire_equal_those_of_the_decoded_message(ros_available, keys):
    """sfc_ros.loop_wire.canonical (what a consumer hashes for a raw sample: strings kept as bytes,
    doubles swapped as a block) gives exactly loop_auth.canonical_bytes of the deserialized message
    and its signer fields, for random messages of every loop message type, every field random from
    the definitions (strings of any length incl. non-ASCII, NaN, empty arrays; a field added to a
    message is drawn too), and where its sequence and tag are; anything not plain CDR or truncated
    gives None (deserialized instead)."""
    import random
    import struct

    from rclpy.serialization import deserialize_message, serialize_message
    from test_ros_cdr import random_message

    from sfc_interfaces.msg import NarxState, OutletMeasurement
    from sfc_ros import loop_wire

    rnd = random.Random(18)
    signer = la.LoopSigner(keys[la.PLANT_ID], la.PLANT_ID)
    n_checked = 0
    for _ in range(120):
        for kind, cls in _loop_types().items():
            msg = random_message(cls, rnd)
            if kind == la.APPLIED:
                msg.sequence = rnd.randint(0, 2**63 - 1)               # int64 in the canonical bytes
            signer.sign_msg(kind, msg)
            msg.signer_tag = list(msg.signer_tag)
            raw = serialize_message(msg)
            back = deserialize_message(raw, cls)
            c = loop_wire.canonical(kind, raw, cls)
            assert c is not None, kind
            assert c.canonical == la.canonical_bytes(kind, back, back.step, la.msg_stamp_ns(back), back.signer_id,
                                                     back.signer_sequence), kind
            assert (c.signer_id, c.sequence, c.tag, c.step, c.stamp_ns) == (
                back.signer_id, back.signer_sequence, back.signer_tag.tobytes(), back.step, la.msg_stamp_ns(back))
            at = c.sequence_at                     # where a rogue_publisher writes its forged sequence / tag
            assert struct.unpack_from(c.byte_order + "Q", raw, at)[0] == back.signer_sequence
            assert raw[at + 8:at + 40] == back.signer_tag.tobytes()
            v = la.InputVerifier(dict(keys), {kind: la.PLANT_ID})
            assert v.check(kind, None, c.signer_id, c.sequence, c.tag, canonical=c.canonical) is None
            n_checked += 1
    assert n_checked == 120 * len(la.FIELDS)
    # a signed integer outside int64 (an applied setpoint's command sequence): None, and rclpy's message
    # is refused as BAD_TAG by the ordinary path
    m = _loop_types()[la.APPLIED](sequence=2**64 - 1, signer_id=la.PLANT_ID, signer_sequence=5, signer_tag=[7] * 32)
    assert loop_wire.canonical(la.APPLIED, serialize_message(m), type(m)) is None
    v = la.InputVerifier(dict(keys), {la.APPLIED: la.PLANT_ID})
    assert v.check(la.APPLIED, m, m.signer_id, m.signer_sequence, bytes(m.signer_tag)).category == la.BAD_TAG
    # states that carry the names of the one before (the reader reuses what it read of them), at every
    # alignment of the header before them, and names that differ from the last ones in one byte only
    names = (["t_pm_k", "d90_m"], ["q_pm_m3s"])
    for i in range(24):
        outs, ins = names if i % 5 else (["t_pm_k", "d90_n"], ["q_pm_m3s"])
        msg = NarxState(step=i, lag=2, output_names=outs, input_names=ins, y_history=[0.5] * (i % 5),
                        u_history=[1e-7, 2e-7], w_cryst=0.01, valid=True)
        msg.header.frame_id = "f" * (i % 9)
        signer.sign_msg(la.NARX_STATE, msg)
        msg.signer_tag = list(msg.signer_tag)
        raw = serialize_message(msg)
        back = deserialize_message(raw, NarxState)
        c = loop_wire.canonical(la.NARX_STATE, raw, NarxState)
        assert c.canonical == la.canonical_bytes(la.NARX_STATE, back, back.step, la.msg_stamp_ns(back),
                                                 back.signer_id, back.signer_sequence), i
        assert loop_wire.canonical(la.NARX_STATE, raw[:40], NarxState) is None          # truncated in the names
    om = OutletMeasurement(step=1)
    assert loop_wire.canonical(la.OUTLET, b"\x00\x07\x00\x00" + bytes(60), OutletMeasurement) is None  # not CDR
    assert loop_wire.canonical(la.OUTLET, serialize_message(om)[:30], OutletMeasurement) is None  # truncated
    # the layout is the message type's: an outlet signed by the plant read as a NARX state never verifies
    signer.sign_msg(la.OUTLET, om)
    c = loop_wire.canonical(la.NARX_STATE, serialize_message(om), NarxState)
    v = la.InputVerifier(dict(keys), {la.NARX_STATE: la.PLANT_ID})
    assert c is None or v.check(la.NARX_STATE, None, c.signer_id, c.sequence, c.tag, canonical=c.canonical) is not None
