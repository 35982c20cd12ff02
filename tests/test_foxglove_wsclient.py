"""The Foxglove WebSocket client (sfc_foxglove.wsclient) against a scripted server over a real
WebSocket: a subscription the server refuses for a channel it has just advertised ("Unknown channel
ID: N", foxglove-sdk's answer when the subscribe wins the race against its own channel map) is sent
again, a bounded number of times; a refusal for a channel never advertised is not."""
from __future__ import annotations

import json
import struct
import threading

from websockets.sync.server import serve

from sfc_foxglove.wsclient import FoxgloveClient

CHANNEL = {"id": 6, "topic": "/sfc/setpoint", "encoding": "cdr", "schemaName": "sfc_interfaces/msg/FlowSetpoint",
           "schema": "", "schemaEncoding": "ros2msg"}


class ScriptedServer:
    """Advertises CHANNEL, refuses the first ``refusals`` subscribes to it, then sends one message
    on the accepted subscription; records every subscribe it gets."""

    def __init__(self, refusals: int, extra_status: str = ""):
        self.refusals = refusals
        self.extra_status = extra_status
        self.subscribes: list = []
        self._server = serve(self._handle, "127.0.0.1", 0, subprotocols=["foxglove.websocket.v1"])
        self.url = f"ws://127.0.0.1:{self._server.socket.getsockname()[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def _handle(self, ws):
        ws.send(json.dumps({"op": "serverInfo", "name": "scripted", "capabilities": []}))
        ws.send(json.dumps({"op": "advertise", "channels": [CHANNEL]}))
        if self.extra_status:
            ws.send(json.dumps({"op": "status", "level": 2, "message": self.extra_status}))
        for frame in ws:
            msg = json.loads(frame)
            if msg.get("op") != "subscribe":
                continue
            for sub in msg["subscriptions"]:
                self.subscribes.append(sub)
                if len(self.subscribes) <= self.refusals:
                    ws.send(json.dumps({"op": "status", "level": 2,
                                        "message": f"Unknown channel ID: {sub['channelId']}"}))
                else:
                    ws.send(struct.pack("<BIQ", 0x01, sub["id"], 123) + b"\x00\x01\x00\x00")

    def close(self):
        self._server.shutdown()
        self._thread.join(timeout=5)


def test_a_refused_subscription_to_an_advertised_channel_is_sent_again():
    server = ScriptedServer(refusals=2)
    try:
        with FoxgloveClient(server.url) as client:
            client.subscribe(["/sfc/setpoint"])
            assert client.run_until(lambda c: c.counts.get("/sfc/setpoint", 0) >= 1, 20.0)
            assert [m.log_time_ns for m in client.messages] == [123]
        assert [s["channelId"] for s in server.subscribes] == [6, 6, 6]
        assert len({s["id"] for s in server.subscribes}) == 3          # a fresh subscription id each time
    finally:
        server.close()


def test_resubscribing_is_bounded_and_ignores_channels_never_advertised():
    server = ScriptedServer(refusals=100, extra_status="Unknown channel ID: 9")
    try:
        with FoxgloveClient(server.url) as client:
            client.subscribe(["/sfc/setpoint"])
            client.run_until(lambda c: len(c.statuses) >= 7, 20.0)      # 1 + the first try and 5 more
            client.run_until(lambda c: False, 0.5)
            assert client.counts.get("/sfc/setpoint", 0) == 0
        assert [s["channelId"] for s in server.subscribes] == [6] * 6   # channel 9 was never asked for
    finally:
        server.close()
