"""Faults around the Foxglove bridge (real processes, real WebSocket clients over localhost):

* a busy port: one line on stderr naming the address and the problem, exit code 2, no traceback;
* a client that subscribes to everything and then never reads, and one that drops its connection
  mid-stream: the bridge keeps serving (a client connected before and a new one after receive the
  plant's outlet), the lockstep plant keeps stepping, and the bridge logs warnings at most;
* a topic whose type cannot be resolved: one warning naming it, the other topics still served.
"""
from __future__ import annotations

import socket
import struct
import time

import pytest

from sfc_foxglove.process import start_bridge
from sfc_foxglove.wsclient import FoxgloveClient, stalled_connection
from sfc_ros.launcher import Graph

pytestmark = pytest.mark.ros

OUTLET = "/sfc/plant/outlet"


def outlet_steps(client) -> int:
    return client.counts.get(OUTLET, 0)


def test_busy_port_gives_one_line_and_exit_code_2(tmp_path, ros_domain):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with Graph(ros_domain, str(tmp_path)) as graph:
            bridge = graph.start("bridge", "sfc_foxglove", "bridge_node", {"port": port})
            assert bridge.wait(timeout=60) == 2
    lines = [line for line in bridge.output().splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"sfc_foxglove: cannot serve ws://127.0.0.1:{port}: port {port} is already in use")


@pytest.mark.slow       # 19 s; the bridge serving the loop and its refusals stay in the default suite
def test_slow_and_vanishing_clients_leave_the_bridge_and_the_plant_running(tmp_path, ros_domain):
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        bridge, url = start_bridge(graph, message_backlog_size=64, discovery_period_s=0.2)
        port = int(url.rsplit(":", 1)[1])
        graph.start("estimator", "sfc_estimator", "estimator_node", {"use_sim_time": True})
        graph.start("responder", "sfc_testing", "responder",
                    {"trigger": "narx_state", "source": "mpc", "use_sim_time": True})
        plant = graph.start("plant", "sfc_plant", "plant_node", {
            "mode": "lockstep", "max_steps": 100000, "lockstep_timeout_s": 2.0,
            "startup_min_outlet_subscribers": 2, "startup_min_setpoint_publishers": 1,
            "startup_settle_s": 0.5})
        with FoxgloveClient(url, keep_messages=False) as before:
            before.subscribe([OUTLET])
            assert before.run_until(lambda c: outlet_steps(c) >= 20, 120.0), plant.tail()
            # more traffic (on a topic only the stalled client takes), so that its socket and then
            # its outbox at the server fill up
            graph.start("flood", "sfc_testing", "demo_publisher", args=[
                "--mode", "rate", "--rate-hz", "5000", "--duration-s", "120",
                "--topic", "/sfc/test/flood", "--wait-subscribers", "1"])
            assert before.run_until(lambda c: c.channel_for("/sfc/test/flood") is not None, 60.0)

            stalled = stalled_connection("127.0.0.1", port)     # subscribes to all, never reads
            try:
                full = f"outbox for client 127.0.0.1:{stalled.getsockname()[1]} full"
                assert before.run_until(lambda c: full in bridge.output(), 90.0), \
                    "the stalled client's outbox never filled:\n" + bridge.tail()
                n0 = outlet_steps(before)

                vanishing = stalled_connection("127.0.0.1", port, rcvbuf=1 << 16)
                vanishing.settimeout(10.0)
                got = 0
                while got < 20000:              # mid-stream: some data frames arrived ...
                    got += len(vanishing.recv(65536))
                # ... then the connection is reset (no close handshake)
                vanishing.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                vanishing.close()

                before.run_until(lambda c: False, 5.0)
                n1 = outlet_steps(before)
                assert n1 - n0 >= 10, (n0, n1, plant.tail())
                with FoxgloveClient(url, keep_messages=False) as after:
                    after.subscribe([OUTLET])
                    assert after.run_until(lambda c: outlet_steps(c) >= 10, 60.0), bridge.tail()
                before.run_until(lambda c: False, 1.0)
                assert outlet_steps(before) > n1
            finally:
                stalled.close()
        assert plant.alive() and bridge.alive()
        codes = graph.stop()
    assert codes["bridge"] == 0 and codes["plant"] == 0, codes
    log = bridge.output()
    assert "Traceback" not in log and "Failed to publish" not in log, log[-3000:]
    assert "[ERROR]" not in log and "[FATAL]" not in log, log[-3000:]
    assert all(line.startswith("[WARN]") for line in log.splitlines() if "outbox" in line and "full" in line)


def test_a_topic_of_an_unresolvable_type_is_named_once_and_the_others_are_served(tmp_path, ros_domain):
    """A service event type (``rcl_interfaces/srv/GetParameters_Event``) is importable, but it has
    no .msg definition in the ament index: the bridge cannot give Foxglove a schema for it."""
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("sfc_odd_publisher", context=context)
    try:
        odd = node.create_publisher(GetParameters.Event, "/sfc/test/odd_type", 10)
        clock = node.create_publisher(Clock, "/clock", 10)
        with Graph(ros_domain, str(tmp_path)) as graph:
            bridge, url = start_bridge(graph, discovery_period_s=0.2)
            with FoxgloveClient(url, keep_messages=False) as client:
                client.subscribe(["/clock"])
                ok = client.run_until(lambda c: "not bridged" in bridge.output() and c.channel_for("/clock")
                                      is not None, 60.0)
                assert ok, bridge.tail()
                for i in range(30):
                    odd.publish(GetParameters.Event())
                    clock.publish(Clock())
                    client.poll(timeout=0.05)
                assert client.run_until(lambda c: c.counts.get("/clock", 0) >= 10, 20.0), client.counts
                assert client.channel_for("/sfc/test/odd_type") is None
            time.sleep(1.0)    # a few more discovery rounds: still named once
            assert bridge.alive()
        warnings = [line for line in bridge.output().splitlines() if "/sfc/test/odd_type" in line]
        assert len(warnings) == 1, warnings
        assert "[WARN]" in warnings[0] and "rcl_interfaces/srv/GetParameters_Event" in warnings[0]
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_sigterm_stops_the_bridge_cleanly(tmp_path, ros_domain):
    import signal

    with Graph(ros_domain, str(tmp_path)) as graph:
        bridge, url = start_bridge(graph)
        with FoxgloveClient(url) as client:
            assert client.run_until(lambda c: c.server_info is not None, 10.0)
            bridge.send_signal(signal.SIGTERM)
            assert bridge.wait(timeout=30) == 0
            client.run_until(lambda c: False, 2.0)
            assert client.closed
    out = bridge.output()
    assert "sfc_foxglove: stopped" in out and "Traceback" not in out
