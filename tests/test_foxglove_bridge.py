"""The Foxglove bridge on the closed loop: plant, estimator, MPC, recorder and sfc_foxglove's
bridge_node as processes; a real Foxglove WebSocket client (sfc_foxglove.wsclient, offering
foxglove.sdk.v1 and foxglove.websocket.v1) subscribes to the outlet, the setpoint and the MPC
diagnostics, decodes what it receives with the advertised ros2msg schemas, and finds exactly what
the recorder wrote into the bag of the same run; the connection graph and the nodes' parameters
(read-only) are served too."""
from __future__ import annotations

import copy
import math
import time

import pytest
from mcap_ros2._dynamic import generate_dynamic

from sfc_bags.reader import open_bag
from sfc_contract.graph import closed_loop_graph
from sfc_contract.scenario import DEFAULT_SCENARIO, load_scenario
from sfc_foxglove.process import start_bridge
from sfc_foxglove.wsclient import SUBPROTOCOLS, FoxgloveClient
from sfc_ros.launcher import Graph

pytestmark = pytest.mark.ros

TOPICS = ("/sfc/plant/outlet", "/sfc/setpoint", "/sfc/mpc/diagnostics")
SAMPLE_NS = 50 * 10**9


def plain(v):
    """A decoded value (mcap_ros2 dynamic classes) as plain comparable data (NaN as 'nan')."""
    if hasattr(v, "__slots__"):
        return {name: plain(getattr(v, name)) for name in v.__slots__}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    return v


def test_bridge_serves_the_closed_loop_as_the_bag_records_it(tmp_path, ros_domain):
    scenario = load_scenario(DEFAULT_SCENARIO).with_overrides(control_steps=8)
    bag = tmp_path / "bag"
    # the bridge is one more outlet subscriber; the client subscribes during the settle time
    spec = closed_loop_graph(scenario, "cqr", output_dir=str(bag), record=True, live=True).with_parameters(
        "plant", startup_settle_s=2.0)

    def start(graph, name):
        return graph.start_spec(spec.node(name), hold_signals=False)

    graph_seen = None
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        start(graph, "recorder")
        start(graph, "estimator")
        start(graph, "mpc")
        bridge, url = start_bridge(graph, discovery_period_s=0.2)
        with FoxgloveClient(url) as client:
            assert client.subprotocol in SUBPROTOCOLS
            client.subscribe(TOPICS)
            client.subscribe_connection_graph()
            plant = start(graph, "plant")
            deadline = time.monotonic() + 240.0
            while plant.alive():
                assert time.monotonic() < deadline, f"plant did not finish:\n{plant.tail()}"
                client.poll(timeout=0.2)
                if graph_seen is None and client.counts.get("/sfc/plant/outlet", 0) >= 3:
                    graph_seen = copy.deepcopy(client.graph)
                    # parameters: read from the running nodes, read-only for the client
                    values = {p["name"]: p["value"] for p in client.get_parameters()}
                    refused = client.set_parameters({"/sfc_mpc_node.horizon": 3})
                    statuses = list(client.statuses)
            assert plant.wait() == 0, plant.tail()
            # the MPC answers the last outlet after the plant left; the recorder and the client get it
            n_out = client.counts.get("/sfc/plant/outlet", 0)
            client.run_until(lambda c: c.counts.get("/sfc/mpc/diagnostics", 0) >= n_out
                             and c.counts.get("/sfc/setpoint", 0) >= n_out, 30.0)
            client.run_until(lambda c: False, 1.5)
            channels = {t: client.channel_for(t) for t in TOPICS}
            received = list(client.messages)
            seen = {"closed": client.closed, "counts": dict(client.counts), "statuses": list(client.statuses),
                    "subscriptions": dict(client.subscriptions),
                    "channels": {c: ch["topic"] for c, ch in client.channels.items()}}
            clock_ns = client.time_ns
            assert client.server_info is not None and "parameters" in client.server_info["capabilities"]
        codes = graph.stop()
    assert codes["bridge"] == 0, bridge.tail()
    assert "Traceback" not in bridge.output()
    assert not seen["closed"], ("the bridge closed the client's connection", seen, bridge.tail())

    reader = open_bag(bag)
    assert reader.complete
    for topic in TOPICS:
        ch = channels[topic]
        info = reader.topics[topic]
        # the same schema as the bag's: full concatenated ros2msg definition, CDR
        assert ch["schemaEncoding"] == "ros2msg" and ch["encoding"] == "cdr"
        assert ch["schemaName"] == info.type
        assert ch["schema"] == info.definition
        decode = generate_dynamic(ch["schemaName"], ch["schema"])[ch["schemaName"]]
        live = [m for m in received if m.topic == topic]
        recorded = list(reader.messages([topic]))
        assert len(recorded) >= scenario.warmup_steps + scenario.control_steps - 1, topic
        by_step_live = {}
        for m in live:
            msg = decode(m.payload)
            assert msg.step not in by_step_live, f"{topic}: step {msg.step} twice"
            by_step_live[msg.step] = (m, msg)
        by_step_bag = {reader.decode(r).step: r for r in recorded}
        assert sorted(by_step_live) == sorted(by_step_bag), (topic, seen, bridge.tail())
        for step, raw in by_step_bag.items():
            m, msg = by_step_live[step]
            assert m.payload == raw.data, f"{topic} step {step}: other bytes than in the bag"
            assert plain(msg) == plain(reader.decode(raw))
            # the log time is simulation time: the latest /clock when the bridge got the message,
            # a sample time of the plant, at most one sample from the message's stamp
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert abs(m.log_time_ns - stamp) <= SAMPLE_NS, (topic, step, m.log_time_ns, stamp)
            assert (m.log_time_ns - stamp) % SAMPLE_NS == 0, (topic, step, m.log_time_ns, stamp)
    out = [decode_ for decode_ in received if decode_.topic == "/sfc/plant/outlet"]
    assert clock_ns is not None and clock_ns >= max(m.log_time_ns for m in out)

    # connection graph: who publishes and subscribes what, and the services
    assert graph_seen is not None
    pub, sub = graph_seen["publishedTopics"], graph_seen["subscribedTopics"]
    assert pub["/sfc/plant/outlet"] == ["/sfc_plant"]
    assert {"/sfc_estimator", "/sfc_recorder", "/sfc_foxglove"} <= set(sub["/sfc/plant/outlet"])
    assert pub["/sfc/setpoint"] == ["/sfc_mpc_node"] and "/sfc_plant" in sub["/sfc/setpoint"]
    assert "/sfc_mpc_node" in pub["/sfc/mpc/diagnostics"]
    assert graph_seen["advertisedServices"]["/sfc_plant/get_parameters"] == ["/sfc_plant"]

    # parameters of the running nodes, as they were given; a set request is refused
    assert values["/sfc_mpc_node.model_kind"] == "cqr"
    assert values["/sfc_mpc_node.horizon"] == 20
    assert values["/sfc_plant.max_steps"] == scenario.max_steps
    assert values["/sfc_plant.startup_min_outlet_subscribers"] == 3
    assert refused == [{"name": "/sfc_mpc_node.horizon", "value": 20}]
    assert any(s["level"] == 1 and "read-only" in s["message"] for s in statuses), statuses
