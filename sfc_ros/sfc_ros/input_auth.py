"""Producer authentication in a node (the ROS side of sfc_contract.loop_auth, docs/authority.md).

A node builds one :class:`NodeAuth` from its ``authority_keyring_file`` parameter: it signs what the
node produces (:meth:`NodeAuth.sign`) and verifies what it consumes (:meth:`NodeAuth.refuse`: True
when the sample must not be used; the refusal is counted, nothing is logged per sample). Once per
``report_period_s`` it checks the publishers of the topics it consumes (and of ``watch`` topics,
e.g. /clock) against the node that should be their only one, and publishes one /diagnostics status
``<node>: input authentication``: ERROR (the alarm) when something was refused for an alarm reason
or a foreign publisher is on the graph, naming it (a node name, or "unknown publisher at gid ..."
while the graph has not resolved its name), else OK. Without a key ring (``''``, development) it
signs and verifies nothing and says so in its report (WARN).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.serialization import deserialize_message

from sfc_contract import loop_auth as la
from sfc_ros import loop_wire, topics
from sfc_ros.internals import take_queued

#: samples one take from a reader hands on before the next input is polled
DRAIN_MAX = 500
#: under a flood of forged samples (NodeAuth.subscribe): how long one wake-up keeps polling the node's
#: inputs at most [s], how often [s], and after how long without a refusal it stops [s]. Each return to
#: the rclpy executor costs ~0.3-0.5 ms of the node's CPU (its wait set is built anew), so the longer
#: the budget the less a flood costs: a consumer's CPU under 5000 msg/s of forged samples from another
#: host, interleaved (docs/authority.md, fourth round): 0.30 core at 5 ms / 0.5 ms, 0.25 at 20 ms /
#: 1 ms, 0.22 at 50 ms / 1 ms. Within a budget only this NodeAuth's inputs are served (the node's
#: timers and other subscriptions wait up to the budget): a node whose main work is elsewhere (the
#: plant: setpoints, the step timer) passes a shorter one
FLOOD_BUDGET_S = 0.05
FLOOD_POLL_S = 0.001
FLOOD_QUIET_S = 0.005
#: bounds of a report's message / a value
MAX_MESSAGE_CHARS = 480
MAX_DETAIL_CHARS = 240


def _bounded(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def endpoints(node, topic: str):
    """The publishers of ``topic`` as :class:`sfc_contract.loop_auth.Endpoint` (name and gid)."""
    out = []
    for i in node.get_publishers_info_by_topic(topic):
        out.append(la.Endpoint(i.node_namespace.rstrip("/") + "/" + i.node_name, la.gid_hex(i.endpoint_gid)))
    return out


@dataclass
class _Input:
    """One subscription made through :meth:`NodeAuth.subscribe` (``kind`` None: handed on unverified)."""
    msg_type: Any
    callback: Callable
    kind: Optional[str]
    batch: bool
    sub: Any = None


class NodeAuth:
    """See the module docstring. ``trusted``: message kind -> (topic, trusted signer id) of what the
    node consumes; ``watch``: further topic -> the node that should be its only publisher;
    ``extra_keys``: verification keys given otherwise (the plant's operator key)."""

    def __init__(self, node, keyring_file: str, own_id: Optional[str],
                 trusted: Mapping[str, tuple] = (), watch: Mapping[str, str] = (),
                 report_period_s: float = 1.0, sign: bool = True,
                 extra_keys: Optional[Mapping[str, bytes]] = None, flood_budget_s: float = FLOOD_BUDGET_S):
        self.node = node
        self.flood_budget_s = float(flood_budget_s)
        self.name = node.get_name()
        self.keyring_file = keyring_file
        trusted = dict(trusted or {})
        watch = dict(watch or {})
        self.signer: Optional[la.LoopSigner] = None
        self.verifier: Optional[la.InputVerifier] = None
        log = node.get_logger()
        ring = la.load_keyring(keyring_file) if keyring_file else {}
        if keyring_file and sign and own_id:
            self.signer = la.LoopSigner.from_keyring(ring, own_id, keyring_file)
        ring.update(extra_keys or {})
        if trusted and ring:
            missing = sorted({sid for _, sid in trusted.values()} - set(ring))
            if missing:
                raise la.KeyFileError(f"key ring {keyring_file}: no key of {', '.join(map(repr, missing))}, "
                                      "whose messages this node verifies")
            self.verifier = la.InputVerifier(ring, {k: sid for k, (_, sid) in trusted.items()})
        if keyring_file:
            log.info(f"input authentication on: key ring {keyring_file}"
                     + (f", signing as {own_id!r}" if self.signer else "")
                     + (", verifying " + ", ".join(f"{k} of {sid!r}" for k, (_, sid) in trusted.items())
                        if self.verifier else ""))
        else:
            log.warn("authority_keyring_file is '': this node's messages go out unsigned"
                     + ("" if self.verifier else " and its inputs are used unverified")
                     + " (development; docs/authority.md)")
        self.watches: Dict[str, la.PublisherWatch] = {}
        for kind, (topic, sid) in trusted.items():
            self.watches[topic] = la.PublisherWatch(topic, sid)
        for topic, producer in watch.items():
            self.watches[topic] = la.PublisherWatch(topic, producer)
        self.alarms = 0
        self._inputs: list = []
        self.pub_diag = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.diagnostics_qos())
        self.steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(report_period_s, self.report, clock=self.steady_clock)
        self.stamp_s = 0.0          # the node sets the sim time its reports carry

    # ------------------------------------------------------------------------------ use
    def subscribe(self, msg_type, topic: str, callback, qos, kind: Optional[str] = None,
                  batch: bool = False):
        """A subscription that verifies before the node sees a sample (``kind``: its message type in
        sfc_contract.loop_auth) and whose callback, after its sample, takes what else the reader
        holds (up to :data:`DRAIN_MAX`). With a key ring the samples are taken raw and checked from
        their CDR bytes (sfc_ros.loop_wire: no message object for a refused sample); only a verified
        one is deserialized and handed to ``callback`` (each in order, or with ``batch`` the
        verified ones of one take as a list). Without a key ring (or ``kind``) every sample is
        handed on.

        Under a flood (this wake-up refused something) the callback does not return to the executor
        at once: for up to ``flood_budget_s`` (default :data:`FLOOD_BUDGET_S`) it polls every input
        this NodeAuth subscribed (:meth:`poll_inputs`) every :data:`FLOOD_POLL_S`, while refusals keep
        coming, so that forged samples arriving one by one cost one executor wake-up (a few hundred
        microseconds in rclpy, more than a refusal) per budget instead of one per sample, and a
        producer's sample on any of the node's inputs is handed on as soon as it is polled. Without
        refusals it returns at once."""
        inp = _Input(msg_type, callback, kind if self.verifier is not None else None, batch)

        def on_sample(first):
            refused = self._refused()
            self._take(inp, first)
            if self._refused() != refused:
                self.poll_inputs()

        inp.sub = self.node.create_subscription(msg_type, topic, on_sample, qos, raw=inp.kind is not None)
        self._inputs.append(inp)
        return inp.sub

    def _refused(self) -> int:
        return self.verifier.n_refused if self.verifier is not None else 0

    def _take(self, inp: "_Input", first=None) -> int:
        """``first`` (if given), then what ``inp``'s reader holds (up to DRAIN_MAX), verified and handed
        on; the number of samples taken."""
        out: list = []
        emit = out.append if inp.batch else inp.callback
        n = 0
        if first is not None:
            n += 1
            m = self._checked(inp.kind, inp.msg_type, first) if inp.kind else first
            if m is not None:
                emit(m)
        try:
            for got in take_queued(inp.sub, raw=inp.kind is not None, limit=DRAIN_MAX):
                n += 1
                m = self._checked(inp.kind, inp.msg_type, got[0]) if inp.kind else got[0]
                if m is not None:
                    emit(m)
        except InvalidHandle:          # shutting down
            pass
        if inp.batch and out:
            inp.callback(out)
        return n

    def poll_inputs(self, budget_s: Optional[float] = None) -> None:
        """Take from every input for up to ``budget_s`` (default: this NodeAuth's ``flood_budget_s``),
        its readers polled every :data:`FLOOD_POLL_S`; ends early once :data:`FLOOD_QUIET_S` passed
        without a refusal (the flood is over)."""
        now = time.monotonic()
        deadline = now + (self.flood_budget_s if budget_s is None else budget_s)
        quiet_until = now + FLOOD_QUIET_S
        while True:
            before = self._refused()
            for inp in self._inputs:
                self._take(inp)
            now = time.monotonic()
            if self._refused() != before:
                quiet_until = now + FLOOD_QUIET_S
            if now + FLOOD_POLL_S > min(deadline, quiet_until):
                return
            time.sleep(FLOOD_POLL_S)

    def _checked(self, kind: str, msg_type, raw: bytes):
        """The message of a raw sample that verifies, else None (the refusal counted). The tag is
        checked over canonical bytes read from the CDR bytes (sfc_ros.loop_wire.canonical: no
        message object, no string decoded); only a verified sample is deserialized."""
        c = loop_wire.canonical(kind, raw, msg_type)
        if c is None:                       # not plain CDR: the ordinary way
            msg = deserialize_message(raw, msg_type)
            return None if self.refuse(kind, msg) else msg
        v = self.verifier
        if v.check(kind, None, c.signer_id, c.sequence, c.tag, step=c.step, stamp_ns=c.stamp_ns,
                   canonical=c.canonical) is not None:
            return None
        v.accept(kind, c.signer_id, c.sequence, c.tag)
        return deserialize_message(raw, msg_type)

    def sign(self, kind: str, msg):
        """Sign ``msg`` (final otherwise) as this node; no-op without a key ring. Returns msg."""
        if self.signer is not None:
            sid, seq, t = self.signer.sign(kind, msg)
            msg.signer_id, msg.signer_sequence, msg.signer_tag = sid, seq, list(t)
        return msg

    def refuse(self, kind: str, msg) -> bool:
        """True when ``msg`` must not be used (counted per reason); False when it verified (its sequence
        is then taken) or when this node verifies nothing."""
        v = self.verifier
        if v is None:
            return False
        tag = msg.signer_tag
        tag = tag.tobytes() if hasattr(tag, "tobytes") else bytes(bytearray(tag))
        r = v.check(kind, msg, msg.signer_id, msg.signer_sequence, tag)
        if r is None:
            v.accept(kind, msg.signer_id, msg.signer_sequence, tag)
            return False
        return True

    # ------------------------------------------------------------------------------ report
    def report(self) -> None:
        try:
            problems = []
            for topic, w in self.watches.items():
                problems += w.update(endpoints(self.node, topic))
        except Exception:        # shutting down: the graph is gone
            return
        window, last = self.verifier.take_window() if self.verifier is not None else ({}, {})
        alarm = bool(problems) or la.alarm_in(window)
        n = sum(window.values())
        ranked = sorted(window.items(), key=lambda kv: (-kv[1], kv[0]))
        if n:
            problems.append(f"refused {n} ({', '.join(f'{k} {c} {m}' for (k, c), m in ranked[:6])})")
        if alarm:
            self.alarms += 1
            level, head = DiagnosticStatus.ERROR, "ALARM"
        elif self.verifier is None and self.signer is None:
            level, head = DiagnosticStatus.WARN, "input authentication OFF (development)"
        elif n:
            level, head = DiagnosticStatus.WARN, "input authentication"
        else:
            level, head = DiagnosticStatus.OK, "input authentication ok"
        message = _bounded(head + (": " + "; ".join(problems) if problems else ""), MAX_MESSAGE_CHARS)
        values = {"input_authentication": "on" if (self.verifier or self.signer) else "off (development)",
                  "foreign_publishers": ", ".join(sorted({f for w in self.watches.values() for f in w.foreign})),
                  "refused_in_window": str(n),
                  "refused_by_reason": self.verifier.refusals_text() if self.verifier else "",
                  "accepted": " ".join(f"{k}={m}" for k, m in sorted(self.verifier.accepted.items()))
                  if self.verifier else "",
                  "alarms": str(self.alarms)}
        for (k, c), r in sorted(last.items()):
            values[f"last.{k}.{c}"] = _bounded(r.text, MAX_DETAIL_CHARS)
        if problems and alarm:
            self.node.get_logger().warn(message, throttle_duration_sec=1.0)
        st = DiagnosticStatus(name=f"{self.name}: input authentication", hardware_id=self.name,
                              level=level, message=message)
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        da = DiagnosticArray()
        da.header.stamp = self.node.get_clock().now().to_msg() if self.stamp_s is None else _time(self.stamp_s)
        da.status = [st]
        try:
            self.pub_diag.publish(da)
        except Exception:
            pass


def _time(t_s: float):
    from sfc_ros.time import to_time_msg

    return to_time_msg(t_s)
