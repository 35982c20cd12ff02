"""A hostile /sfc/setpoint publisher for tests and benchmarks of the plant's command authority.

Publishes FlowSetpoint at ``--rate-hz`` for ``--duration-s`` (reliable, transient local: the QoS the
plant's subscription matches) and prints one JSON line with what it did. What it sends (``--kind``):

* ``valid``   flows inside the operating window (``--q-tm-ml-min`` for Q_TM, 20 / 20 mL/min for the
              others) with a faked ``--source`` (default mpc) and ``--controller-id`` (default
              sfc_mpc_node) and ``--tag`` random (default: 32 random bytes) or none;
* ``nan``     NaN flows, otherwise as ``valid``;
* ``huge``    valid flows and a ``source`` of ``--string-chars`` characters (default 100 000);
* ``mixed``   the three in turn.

Steps (``--steps``): ``follow`` (default) answers the step the plant waits for: it subscribes to
/sfc/plant/outlet and puts the newest outlet's step and stamp on every message, the worst case
for a plant that checks only step and stamp; ``counter`` uses the message counter; ``fixed`` uses
``--step``. ``--key-file`` signs every message for real (sfc_contract.authority) as
``--controller-id`` (e.g. a misconfigured node holding the key, or an operator in manual mode).

Input topics (``--topic``, default setpoint): the controller's inputs, attacked as issue 18 did
(docs/authority.md). The rogue subscribes to the genuine topic and publishes, at ``--rate-hz``:

* ``--topic outlet --kind scaled``: a copy of the newest genuine outlet sample with d10/d50/d90
  times ``--scale`` (default 0.5: a far lower d90), step + ``--step-offset`` (default 1: just before
  the real sample of the next step; 1000: a sample "from the future"), signer id and sequence
  faked (``--controller-id`` is ignored: the signer id is the genuine one's, the tag random or
  ``--key-file``'s);
* ``--topic narx_state --kind scaled``: a copy of the newest genuine NARX state with y_history times
  ``--scale`` (another operating point), same step (it races the genuine one) + ``--step-offset``;
* ``--topic outlet|narx_state --kind replay``: the genuine signed samples seen so far, re-sent
  unchanged (valid tags of earlier steps, old sequence numbers), cycling through them;
* ``--topic clock --kind random``: /clock at random times (a second /clock publisher).

``--wait-subscribers`` (default 1) waits for that many matched subscriptions (up to
``--wait-timeout-s``) before publishing. The node name is ``--node-name`` (default sfc_rogue).
Exit code 0; 3 when no subscriber came; 130 on SIGINT / SIGTERM (the report says
``"interrupted": true``). ROS arguments may follow (``--ros-args ...``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import struct
import sys
import time

from sfc_contract.units import M3S_PER_ML_MIN as ML_MIN

KINDS = ("valid", "nan", "huge", "mixed", "scaled", "replay", "random")
TOPICS = ("setpoint", "outlet", "narx_state", "clock")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rogue_publisher", description=__doc__.split("\n")[0])
    ap.add_argument("--rate-hz", type=float, default=5000.0, help="messages per second")
    ap.add_argument("--duration-s", type=float, default=10.0, help="publishing time [s]")
    ap.add_argument("--kind", choices=KINDS, default="valid")
    ap.add_argument("--topic", choices=TOPICS, default="setpoint", help="the topic attacked")
    ap.add_argument("--scale", type=float, default=0.5, help="scaled: factor on the sizes / y_history")
    ap.add_argument("--step-offset", type=int, default=0,
                    help="scaled: step of the forged sample = newest genuine step + this")
    ap.add_argument("--source", default="mpc", help="the faked source (valid / nan)")
    ap.add_argument("--controller-id", default="sfc_mpc_node", help="the controller_id put on the messages")
    ap.add_argument("--tag", choices=("random", "none"), default="random",
                    help="without --key-file: 32 random bytes or no tag")
    ap.add_argument("--key-file", default="", help="sign for real with this key file")
    ap.add_argument("--steps", choices=("follow", "counter", "fixed"), default="follow")
    ap.add_argument("--step", type=int, default=0, help="--steps fixed: the step")
    ap.add_argument("--q-tm-ml-min", type=float, default=900.0, help="Q_TM of the valid setpoints [mL/min]")
    ap.add_argument("--string-chars", type=int, default=100_000, help="huge: characters of source")
    ap.add_argument("--depth", type=int, default=1000, help="publisher history depth")
    ap.add_argument("--node-name", default="sfc_rogue")
    ap.add_argument("--wait-subscribers", type=int, default=1)
    ap.add_argument("--wait-timeout-s", type=float, default=20.0)
    return ap


class _Stop(Exception):
    pass


def _on_signal(signum, frame):
    raise _Stop()


def main(argv=None) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    full = list(sys.argv) if argv is None else ["rogue_publisher", *argv]
    a = build_parser().parse_args(remove_ros_args(full)[1:])
    report = {"node": a.node_name, "kind": a.kind, "rate_hz_target": a.rate_hz, "published": 0,
              "by_kind": {}, "interrupted": False}
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    rclpy.init(args=full, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    rc = 0
    try:
        node = rclpy.create_node(a.node_name)
        rc = (_run if a.topic == "setpoint" else _run_input)(node, a, report)
    except _Stop:
        report["interrupted"] = True
        rc = 130
    finally:
        print(json.dumps(report), flush=True)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    sys.stdout.flush()
    os._exit(rc)


#: markers put into a template setpoint to find where its sequence and auth_tag are serialized
_MARK_SEQ = 0x5EED_0F_A11CE_0F18
_MARK_TAG = bytes(range(0xA0, 0xC0))


def _run(node, a, report: dict) -> int:
    import numpy as np
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message

    from sfc_contract import authority as au
    from sfc_contract.topics import OUTLET, SETPOINT
    from sfc_interfaces.msg import FlowSetpoint, OutletMeasurement

    qos = QoSProfile(depth=a.depth, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(FlowSetpoint, SETPOINT, qos)
    newest = {"step": 0, "sec": 0, "nanosec": 0, "seen": 0}

    def on_outlet(m):
        newest.update(step=int(m.step), sec=m.header.stamp.sec, nanosec=m.header.stamp.nanosec,
                      seen=newest["seen"] + 1)

    if a.steps == "follow":
        node.create_subscription(OutletMeasurement, OUTLET, on_outlet,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    end = time.monotonic() + a.wait_timeout_s
    while pub.get_subscription_count() < a.wait_subscribers:
        if time.monotonic() > end:
            report["error"] = f"no {a.wait_subscribers} subscribers on {SETPOINT} within {a.wait_timeout_s} s"
            return 3
        ex.spin_once(timeout_sec=0.05)
    report["subscribers"] = pub.get_subscription_count()
    signer = au.Signer.from_key_file(a.key_file, a.controller_id) if a.key_file else None
    rng = np.random.default_rng(0x5EED)
    huge = "x" * max(0, a.string_chars)
    kinds = ("valid", "nan", "huge") if a.kind == "mixed" else (a.kind,)
    by_kind = report["by_kind"]
    msg = FlowSetpoint()
    msg.header.frame_id = "sfc_rogue"
    msg.controller_id = a.controller_id
    no_tag = bytes(au.TAG_BYTES)
    valid_q = (20 * ML_MIN, 20 * ML_MIN, a.q_tm_ml_min * ML_MIN)
    nan_q = (math.nan, math.nan, math.nan)
    templates: dict = {}        # (kind, step, sec, nanosec) -> (serialized setpoint, sequence offset, byte order)

    def template(kind):
        """The serialized setpoint of ``kind`` for the current step (built and serialized once per step
        and kind; per message only its sequence and auth_tag are written: a faster rogue on a loaded
        machine, the victims measured rather than the rogue's own serialization)."""
        k = (kind, msg.step, msg.header.stamp.sec, msg.header.stamp.nanosec)
        got = templates.get(k)
        if got is None:
            msg.q_pm_m3s, msg.q_air_m3s, msg.q_tm_m3s = nan_q if kind == "nan" else valid_q
            msg.source = huge if kind == "huge" else a.source
            msg.sequence, msg.auth_tag = _MARK_SEQ, np.frombuffer(_MARK_TAG, dtype=np.uint8)
            raw = serialize_message(msg)
            order = "<" if raw[1] == 1 else ">"
            at = raw.find(struct.pack(order + "Q", _MARK_SEQ) + _MARK_TAG)
            if len(templates) > 64:
                templates.clear()
            got = templates[k] = (raw, at, order + "Q")
        return got

    t0 = time.monotonic()
    next_spin = t0
    i = 0
    try:
        while True:
            now = time.monotonic()
            if now - t0 >= a.duration_s:
                break
            if now >= next_spin:          # follow the plant's newest step (and catch signals)
                ex.spin_once(timeout_sec=0.0)
                next_spin = now + 0.002
            target = t0 + i / a.rate_hz
            if target > now:
                time.sleep(min(target - now, 0.002))
                continue
            kind = kinds[i % len(kinds)]
            if a.steps == "follow":
                msg.step = newest["step"]
                msg.header.stamp.sec, msg.header.stamp.nanosec = newest["sec"], newest["nanosec"]
            elif a.steps == "counter":
                msg.step = i % 2**32
            else:
                msg.step = a.step
            if signer is not None:          # signed for real: built and serialized per message
                msg.q_pm_m3s, msg.q_air_m3s, msg.q_tm_m3s = nan_q if kind == "nan" else valid_q
                msg.source = huge if kind == "huge" else a.source
                s = signer.sign(msg.step, au.stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec),
                                msg.q_pm_m3s, msg.q_air_m3s, msg.q_tm_m3s, msg.source)
                msg.sequence = s.sequence
                msg.auth_tag = np.frombuffer(s.auth_tag, dtype=np.uint8)
                pub.publish(msg)
            else:
                raw, at, fmt = template(kind)
                buf = bytearray(raw)
                struct.pack_into(fmt, buf, at, i + 1)
                buf[at + 8:at + 8 + au.TAG_BYTES] = rng.bytes(au.TAG_BYTES) if a.tag == "random" else no_tag
                pub.publish(bytes(buf))
            i += 1
            by_kind[kind] = by_kind.get(kind, 0) + 1
    finally:
        elapsed = time.monotonic() - t0
        report.update(published=i, duration_s=round(elapsed, 3),
                      rate_hz_achieved=round(i / elapsed, 1) if elapsed > 0 else 0.0,
                      outlets_seen=newest["seen"], last_step=newest["step"])
    # let reliable deliveries finish
    pub.wait_for_all_acked(rclpy_duration(2.0))
    return 0


def _run_input(node, a, report: dict) -> int:
    """Attacks on the controller's inputs (module docstring). The forged samples go out as serialized
    bytes: one template per genuine sample (deserialized, altered, serialized once), then per message
    only its signer sequence and tag are written into a copy (sfc_ros.loop_wire.canonical), so the
    rogue sends at its rate on a loaded machine instead of spending a core building messages; it takes
    what it receives raw and skips its own samples by their sequence, deserializing only genuine ones.
    With ``--key-file`` each forged message is signed for real (built and serialized per message)."""
    import numpy as np
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock

    from sfc_contract import authority as au
    from sfc_contract import loop_auth as la
    from sfc_contract.topics import CLOCK, NARX_STATE, OUTLET
    from sfc_interfaces.msg import NarxState, OutletMeasurement
    from sfc_ros import loop_wire
    from sfc_ros.internals import take_queued

    qos = QoSProfile(depth=a.depth, reliability=ReliabilityPolicy.RELIABLE)
    if a.topic == "clock":
        pub = node.create_publisher(Clock, CLOCK, qos)
        msg_type, kind_name = None, None
    else:
        msg_type, topic, kind_name = {"outlet": (OutletMeasurement, OUTLET, la.OUTLET),
                                      "narx_state": (NarxState, NARX_STATE, la.NARX_STATE)}[a.topic]
        pub = node.create_publisher(msg_type, topic, qos)
    genuine: list = []         # serialized genuine samples, oldest first (at most 500)
    seen = {"n": 0}
    have: set = set()          # sequences of the genuine samples kept
    ours: set = set()          # sequences this rogue put on forged samples (it receives its own too)

    def keep(raw: bytes):
        c = loop_wire.canonical(kind_name, raw, msg_type)
        if c is None or c.sequence in ours or c.sequence in have:
            return
        seen["n"] += 1
        have.add(c.sequence)
        genuine.append((raw, c.sequence))
        if len(genuine) > 500:
            have.discard(genuine.pop(0)[1])

    def on_genuine(raw):
        # it receives its own samples too: take the whole queue per wake-up (raw: no message object
        # for its own), keep the genuine ones
        keep(raw)
        for got in take_queued(sub, raw=True):
            keep(got[0])

    if msg_type is not None:
        sub = node.create_subscription(msg_type, topic, on_genuine,
                                       QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                                                  reliability=ReliabilityPolicy.RELIABLE), raw=True)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    end = time.monotonic() + a.wait_timeout_s
    while pub.get_subscription_count() < a.wait_subscribers:
        if time.monotonic() > end:
            report["error"] = f"no {a.wait_subscribers} subscribers within {a.wait_timeout_s} s"
            return 3
        ex.spin_once(timeout_sec=0.05)
    report["subscribers"] = pub.get_subscription_count()
    signer = la.LoopSigner(au.load_key(a.key_file), "sfc_plant" if a.topic == "outlet" else "sfc_estimator") \
        if a.key_file else None
    rng = np.random.default_rng(0x5EED)
    by_kind = report["by_kind"]
    template = {"of": None, "msg": None, "raw": None, "at": 0, "fmt": "<Q", "seq0": 0}

    def forged_template():
        """The altered copy of the newest genuine sample (message and serialized template)."""
        if template["of"] is not genuine[-1]:
            m = deserialize_message(genuine[-1][0], msg_type)
            template["seq0"] = int(m.signer_sequence)
            m.step = int(m.step) + a.step_offset
            if a.topic == "outlet":
                m.d10_m, m.d50_m, m.d90_m = (a.scale * m.d10_m, a.scale * m.d50_m, a.scale * m.d90_m)
            else:
                m.y_history = [a.scale * v for v in m.y_history]
            raw = serialize_message(m)
            c = loop_wire.canonical(kind_name, raw, msg_type)
            template.update(of=genuine[-1], msg=m, raw=raw, at=c.sequence_at, fmt=c.byte_order + "Q")
        return template

    t0 = time.monotonic()
    t_sched = t0          # the publishing schedule's origin
    next_spin = t0
    i = 0
    try:
        while True:
            now = time.monotonic()
            if now - t0 >= a.duration_s:
                break
            if now >= next_spin:
                # the genuine samples taken straight from the reader, not through the executor (a
                # spin_once every 2 ms was a fifth of this rogue's CPU; signals are caught either way)
                if msg_type is not None:
                    for got in take_queued(sub, raw=True):
                        keep(got[0])
                next_spin = now + 0.002
            target = t_sched + i / a.rate_hz
            if target > now:
                time.sleep(min(target - now, 0.002))
                continue
            if a.topic == "clock":
                m = Clock()
                t = float(rng.uniform(0.0, 1e6))
                m.clock.sec, m.clock.nanosec = int(t), int((t % 1.0) * 1e9)
            elif not genuine:
                # nothing to copy yet: the schedule starts with the first genuine sample, so the
                # flood is ``rate_hz`` from then on, not a burst that catches up the wait
                time.sleep(0.002)
                t_sched = time.monotonic()
                continue
            elif a.kind == "replay":
                m = genuine[i % len(genuine)][0]              # unchanged: a valid tag of an earlier step
            else:
                tp = forged_template()
                if signer is not None:
                    m = tp["msg"]
                    signer.sign_msg(kind_name, m)
                    m.signer_tag = list(m.signer_tag)
                    seq = int(m.signer_sequence)
                else:
                    seq = tp["seq0"] + (1 << 40) + i          # above the genuine ones
                    buf = bytearray(tp["raw"])
                    at = tp["at"]
                    struct.pack_into(tp["fmt"], buf, at, seq)
                    buf[at + 8:at + 8 + au.TAG_BYTES] = rng.bytes(au.TAG_BYTES)
                    m = bytes(buf)
                ours.add(seq)
            pub.publish(m)
            i += 1
            by_kind[a.kind] = by_kind.get(a.kind, 0) + 1
    finally:
        elapsed = time.monotonic() - t0
        report.update(published=i, duration_s=round(elapsed, 3), topic=a.topic,
                      rate_hz_achieved=round(i / (time.monotonic() - t_sched), 1) if i else 0.0,
                      genuine_seen=seen["n"])
    pub.wait_for_all_acked(rclpy_duration(2.0))
    return 0


def rclpy_duration(seconds: float):
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(seconds * 1e9))


if __name__ == "__main__":
    sys.exit(main())
