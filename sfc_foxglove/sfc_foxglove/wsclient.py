"""A small client of the Foxglove WebSocket protocol (ws-protocol spec), on ``websockets``.

What Foxglove does when it opens a "Foxglove WebSocket" connection, reduced to what the tests, the
benchmarks and a smoke check need: it offers both subprotocols (``foxglove.sdk.v1``, which
foxglove-sdk 0.30 speaks, and ``foxglove.websocket.v1``), reads the JSON ``serverInfo`` /
``advertise`` / ``unadvertise`` / ``status`` / ``parameterValues`` / ``connectionGraphUpdate``
messages, subscribes to topics by name (also to channels advertised later), and reads the binary
``messageData`` (opcode 1: uint32 subscription id, uint64 log time, payload) and ``time``
(opcode 2: uint64) frames.

    python -m sfc_foxglove.wsclient ws://127.0.0.1:8765 --topics /sfc/plant/outlet --seconds 5
"""
from __future__ import annotations

import argparse
import base64
import json
import re
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Optional

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02
_MSG_HEADER = struct.Struct("<BIQ")     # opcode, subscription id, log time [ns]
_TIME = struct.Struct("<BQ")
_UNKNOWN_CHANNEL = re.compile(r"unknown channel(?: id)?:\s*(\d+)", re.IGNORECASE)
_MAX_RESUBSCRIBE = 5


@dataclass
class Received:
    topic: str
    channel_id: int
    log_time_ns: int
    payload: bytes


class FoxgloveClient:
    """One connection. ``poll()`` handles one incoming frame; ``run_until()`` loops on it.

    ``keep_messages=False`` only counts the messages (benchmarks); else they are in ``messages``.
    """

    def __init__(self, url: str, *, open_timeout: float = 10.0, keep_messages: bool = True,
                 max_queue: int = 64):
        self.url = url
        self.ws = connect(url, subprotocols=list(SUBPROTOCOLS), open_timeout=open_timeout,
                          max_size=None, max_queue=max_queue, legacy=True)
        self.subprotocol = self.ws.subprotocol
        self.keep_messages = keep_messages
        self.server_info: Optional[dict] = None
        self.channels: dict[int, dict] = {}          # channel id -> advertised channel
        self.subscriptions: dict[int, int] = {}      # subscription id -> channel id
        self.wanted: set[str] = set()                # topics to subscribe to when advertised
        self.wanted_all = False                      # subscribe to every channel
        self.messages: list[Received] = []
        self.counts: dict[str, int] = {}
        self.time_ns: Optional[int] = None
        self.statuses: list[dict] = []
        self.parameter_replies: dict[str, list] = {}
        self.parameter_updates: list[dict] = []
        self.graph: dict = {"publishedTopics": {}, "subscribedTopics": {}, "advertisedServices": {}}
        self.graph_updates = 0
        self.closed = False
        self._next_sub = 1
        self._resubscribed: dict[int, int] = {}      # channel id -> subscriptions re-sent

    # ------------------------------------------------------------------------------- receiving
    def poll(self, timeout: Optional[float] = 1.0) -> bool:
        """Handle one frame; False when none came within ``timeout`` (or the connection closed)."""
        if self.closed:
            return False
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return False
        except ConnectionClosed:
            self.closed = True
            return False
        if isinstance(frame, bytes):
            self._binary(frame)
        else:
            self._json(json.loads(frame))
        return True

    def run_until(self, done: Callable[["FoxgloveClient"], bool], timeout_s: float) -> bool:
        """Poll until ``done(self)`` or the timeout; returns whether done."""
        deadline = time.monotonic() + timeout_s
        while not done(self):
            left = deadline - time.monotonic()
            if left <= 0 or self.closed:
                return done(self)
            self.poll(timeout=min(left, 0.5))
        return True

    def _binary(self, frame: bytes) -> None:
        op = frame[0]
        if op == OP_MESSAGE_DATA:
            _op, sub_id, log_time = _MSG_HEADER.unpack_from(frame)
            cid = self.subscriptions.get(sub_id)
            ch = self.channels.get(cid, {})
            topic = ch.get("topic", "?")
            self.counts[topic] = self.counts.get(topic, 0) + 1
            if self.keep_messages:
                self.messages.append(Received(topic, cid, log_time, frame[_MSG_HEADER.size:]))
        elif op == OP_TIME:
            self.time_ns = _TIME.unpack_from(frame)[1]

    def _json(self, msg: dict) -> None:
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            fresh = []
            for ch in msg.get("channels", []):
                self.channels[int(ch["id"])] = ch
                if self.wanted_all or ch["topic"] in self.wanted:
                    fresh.append(int(ch["id"]))
            self._subscribe_channels(fresh)
        elif op == "unadvertise":
            for cid in msg.get("channelIds", []):
                self.channels.pop(int(cid), None)
                for sid in [s for s, c in self.subscriptions.items() if c == cid]:
                    del self.subscriptions[sid]
        elif op == "status":
            self.statuses.append(msg)
            self._retry_refused_subscription(str(msg.get("message", "")))
        elif op == "parameterValues":
            if msg.get("id") is not None:
                self.parameter_replies[msg["id"]] = msg.get("parameters", [])
            else:
                self.parameter_updates.append(msg)
        elif op == "connectionGraphUpdate":
            self.graph_updates += 1
            for key, ids in (("publishedTopics", "publisherIds"), ("subscribedTopics", "subscriberIds"),
                             ("advertisedServices", "providerIds")):
                for entry in msg.get(key, []):
                    self.graph[key][entry["name"]] = sorted(entry.get(ids, []))
            for name in msg.get("removedTopics", []):
                self.graph["publishedTopics"].pop(name, None)
                self.graph["subscribedTopics"].pop(name, None)
            for name in msg.get("removedServices", []):
                self.graph["advertisedServices"].pop(name, None)

    # --------------------------------------------------------------------------------- sending
    def _send(self, msg: dict) -> None:
        self.ws.send(json.dumps(msg))

    def _subscribe_channels(self, channel_ids: Iterable[int]) -> None:
        subs = []
        for cid in channel_ids:
            if cid in self.subscriptions.values():
                continue
            sid, self._next_sub = self._next_sub, self._next_sub + 1
            self.subscriptions[sid] = cid
            subs.append({"id": sid, "channelId": cid})
        if subs:
            self._send({"op": "subscribe", "subscriptions": subs})

    def _retry_refused_subscription(self, text: str) -> None:
        """The server refused a subscription to a channel it had just advertised ("Unknown channel
        ID: N": foxglove-sdk can send a channel's advertise before the channel is in the map its
        subscribe handler reads, so a client that subscribes at once may lose the race). The channel
        is still advertised here, so subscribe again, a few times at most."""
        m = _UNKNOWN_CHANNEL.search(text)
        if m is None:
            return
        cid = int(m.group(1))
        if cid not in self.channels or self._resubscribed.get(cid, 0) >= _MAX_RESUBSCRIBE:
            return
        self._resubscribed[cid] = self._resubscribed.get(cid, 0) + 1
        for sid in [s for s, c in self.subscriptions.items() if c == cid]:
            del self.subscriptions[sid]
        self._subscribe_channels([cid])

    def subscribe(self, topics: Iterable[str]) -> None:
        """Subscribe to these topics now and whenever they are (re-)advertised."""
        self.wanted |= set(topics)
        self._subscribe_channels(cid for cid, ch in self.channels.items() if ch["topic"] in self.wanted)

    def subscribe_all(self) -> None:
        """Subscribe to every channel, now and whenever one is advertised."""
        self.wanted_all = True
        self._subscribe_channels(list(self.channels))

    def channel_for(self, topic: str) -> Optional[dict]:
        for ch in self.channels.values():
            if ch["topic"] == topic:
                return ch
        return None

    def get_parameters(self, names: Iterable[str] = (), timeout_s: float = 5.0) -> Optional[list]:
        """The server's parameters (all for no names); None when it did not answer."""
        rid = f"get-{time.monotonic_ns()}"
        self._send({"op": "getParameters", "parameterNames": list(names), "id": rid})
        self.run_until(lambda c: rid in c.parameter_replies, timeout_s)
        return self.parameter_replies.get(rid)

    def set_parameters(self, params: dict, timeout_s: float = 5.0) -> Optional[list]:
        rid = f"set-{time.monotonic_ns()}"
        self._send({"op": "setParameters", "id": rid,
                    "parameters": [{"name": k, "value": v} for k, v in params.items()]})
        self.run_until(lambda c: rid in c.parameter_replies, timeout_s)
        return self.parameter_replies.get(rid)

    def subscribe_connection_graph(self) -> None:
        self._send({"op": "subscribeConnectionGraph"})

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.ws.close()

    def __enter__(self) -> "FoxgloveClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def stalled_connection(host: str, port: int, *, rcvbuf: int = 4096, subscribe_all: bool = True,
                       timeout_s: float = 10.0) -> socket.socket:
    """A client that completes the WebSocket handshake, subscribes to every advertised channel and
    then never reads again: a plain socket with a tiny receive buffer (the caller closes it).
    The advertise message is read with the handshake, so the subscription names real channels."""
    sock = socket.create_connection((host, port), timeout=timeout_s)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    key = base64.b64encode(b"sfc-foxglove-tst").decode()     # any 16 bytes, base64
    sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                  f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n").encode())
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError("server closed the connection during the handshake")
        buf += chunk
    head, _, rest = buf.partition(b"\r\n\r\n")
    if b" 101 " not in head.split(b"\r\n", 1)[0]:
        raise ConnectionError(f"handshake refused: {head.splitlines()[0]!r}")
    if subscribe_all:
        channels = _read_advertised(sock, rest, timeout_s)
        body = json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i + 1, "channelId": cid} for i, cid in enumerate(channels)]}).encode()
        sock.sendall(_masked_text_frame(body))
    return sock


def _read_advertised(sock: socket.socket, buf: bytes, timeout_s: float) -> list[int]:
    """Read unmasked server text frames until an advertise; its channel ids."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frame = _take_frame(buf)
        if frame is None:
            chunk = sock.recv(65536)
            if not chunk:
                raise ConnectionError("server closed the connection")
            buf += chunk
            continue
        opcode, payload, buf = frame
        if opcode == 1:
            msg = json.loads(payload)
            if msg.get("op") == "advertise":
                return [int(c["id"]) for c in msg.get("channels", [])]
    raise TimeoutError("no advertise message from the server")


def _take_frame(buf: bytes):
    if len(buf) < 2:
        return None
    opcode, n = buf[0] & 0x0F, buf[1] & 0x7F
    pos = 2
    if n == 126:
        if len(buf) < 4:
            return None
        n, pos = struct.unpack_from(">H", buf, 2)[0], 4
    elif n == 127:
        if len(buf) < 10:
            return None
        n, pos = struct.unpack_from(">Q", buf, 2)[0], 10
    if len(buf) < pos + n:
        return None
    return opcode, buf[pos:pos + n], buf[pos + n:]


def _masked_text_frame(payload: bytes) -> bytes:
    mask = b"\x11\x22\x33\x44"
    n = len(payload)
    head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sfc_foxglove.wsclient", description=__doc__.splitlines()[0])
    ap.add_argument("url", help="e.g. ws://127.0.0.1:8765")
    ap.add_argument("--topics", nargs="*", default=None, help="topics to subscribe to (default: all)")
    ap.add_argument("--seconds", type=float, default=5.0, help="how long to read")
    ap.add_argument("--idle-s", type=float, default=0.0,
                    help="stop earlier once messages came and then none for this long (0 = never)")
    ap.add_argument("--json", action="store_true",
                    help="print one JSON line: counts per topic, first / last arrival [s after connect]")
    a = ap.parse_args(argv)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))     # SIGTERM / Ctrl-C: report and exit
    try:
        client = FoxgloveClient(a.url, keep_messages=False, max_queue=1024)
    except (OSError, TimeoutError) as exc:
        print(f"wsclient: cannot connect to {a.url}: {exc}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    first = last = None
    total = 0
    with client:
        client.run_until(lambda c: c.server_info is not None and c.channels, 5.0)
        if a.topics is None:
            client.subscribe_all()
        else:
            client.subscribe(a.topics)
        end = t0 + a.seconds
        try:
            while not client.closed and not stop and (now := time.monotonic()) < end:
                if a.idle_s > 0 and last is not None and now - (t0 + last) > a.idle_s:
                    break
                client.poll(timeout=min(0.1, max(end - now, 0.0)))
                n = sum(client.counts.values())
                if n != total:
                    total, last = n, time.monotonic() - t0
                    first = last if first is None else first
        except KeyboardInterrupt:
            pass
        dt = time.monotonic() - t0
    if a.json:
        print(json.dumps({"url": a.url, "subprotocol": client.subprotocol, "channels": len(client.channels),
                          "counts": client.counts, "first_s": first, "last_s": last}), flush=True)
        return 0
    print(f"{client.url} ({client.subprotocol}): {len(client.channels)} channels")
    for topic in sorted(client.counts):
        print(f"  {topic}: {client.counts[topic]} messages ({client.counts[topic] / dt:.1f}/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
