"""Foxglove bridge node: every topic of the graph, live, over the Foxglove WebSocket protocol.

What a ``foxglove_bridge`` does on a full ROS 2 install, built on the ``foxglove-sdk`` server:

* raw subscriptions (serialized CDR, never deserialized here) to every topic of the graph, created
  as topics appear (``get_topic_names_and_types`` polled every ``discovery_period_s``); each is a
  Foxglove channel with the full ``ros2msg`` schema the bags carry, so Foxglove decodes it with no
  extra file. QoS follows the publishers (reliable / transient local when every publisher offers
  it, as the recorder does): the latched /sfc/plant/feed and /sfc/setpoint reach a late client;
* the callbacks only hand the bytes to the SDK, which queues per client (``message_backlog_size``)
  and drops the oldest data for a slow client: a publisher is never held up;
* ``/clock`` always passes through; with ``time_source:=clock`` (default) its time is broadcast to
  the clients and stamps every message, so Foxglove plots run in simulation time;
* the connection graph (nodes, topics, publishers, subscribers, services) and every node's
  parameters, read once through its ``list_parameters`` / ``get_parameters`` services and kept up
  to date from ``/parameter_events``; read-only: a client's set request is refused (status warning,
  the values stay).

Faults: a busy port gives one line on stderr and exit code 2; a topic whose type cannot be resolved
is logged once by name and not bridged (the others are unaffected); a slow or vanished client is the
SDK's business (it drops or disconnects that client only).

Once listening it prints ``sfc_foxglove: serving ws://<address>:<port>`` on stdout.

Run:  bridge_node --ros-args -p port:=8765 [-p address:=127.0.0.1] [-p topic_regex:='^/sfc/']
"""
from __future__ import annotations

import logging
import sys
import time
from collections import deque

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    import foxglove
    from foxglove import ConnectionGraph, Parameter, ParameterType, Schema, StatusLevel
    from foxglove.websocket import Capability
    from rcl_interfaces.msg import ParameterEvent
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.exceptions import ParameterException
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from sfc_bags.rosutil import import_msg_type, subscription_qos
    from sfc_ros.params import boolean, float_range, int_range, refuse_unknown_parameters, string
    from sfc_ros.run import run_node

    from . import core
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

NAME = "sfc_foxglove"
TIME_SOURCES = ("clock", "wall")
_HINTS = {core.HINT_FLOAT64: ParameterType.Float64, core.HINT_FLOAT64_ARRAY: ParameterType.Float64Array,
          core.HINT_BYTE_ARRAY: ParameterType.ByteArray}
#: wall seconds a node's parameter services may take to answer before the snapshot is retried
PARAM_CALL_TIMEOUT_S = 5.0
#: discovery rounds to wait for a node's parameter services before giving up on its parameters
PARAM_SERVICE_ROUNDS = 40


class BridgeStartError(RuntimeError):
    """The server could not start (e.g. the port is taken); one line, exit code 2."""


def _fx_parameter(entry) -> "Parameter":
    hint = _HINTS.get(entry.hint)
    if entry.value is None:
        return Parameter(entry.name)
    return Parameter(entry.name, value=entry.value, type=hint) if hint else Parameter(entry.name, value=entry.value)


class _Listener:
    """The SDK's server callbacks (called on the server's threads): parameters served from the
    snapshot, set requests refused, subscriptions logged."""

    def __init__(self, bridge: "BridgeNode"):
        self.bridge = bridge
        self.store = bridge.params
        self.log = bridge.log_queue

    def on_subscribe(self, client, channel) -> None:
        self.log.info(f"client {client.id} subscribed to {channel.topic}")

    def on_unsubscribe(self, client, channel) -> None:
        self.log.info(f"client {client.id} unsubscribed from {channel.topic}")

    def on_get_parameters(self, client, param_names, request_id=None):
        return [_fx_parameter(e) for e in self.store.get(list(param_names))]

    def on_set_parameters(self, client, parameters, request_id=None):
        names = [p.name for p in parameters]
        self.log.warning(f"client {client.id} tried to set {names}: parameters are read-only here")
        server = self.bridge.server
        if server is not None:
            server.publish_status(f"{NAME}: parameters are read-only; not set: {', '.join(names)}",
                                  StatusLevel.Warning)
        # the answer carries the unchanged values: the client shows that nothing was set
        return [_fx_parameter(e) for e in self.store.get(names)]

    def on_parameters_subscribe(self, param_names) -> None:
        return None

    def on_parameters_unsubscribe(self, param_names) -> None:
        return None

    def on_connection_graph_subscribe(self) -> None:
        return None

    def on_connection_graph_unsubscribe(self) -> None:
        return None


class LogQueue:
    """Log lines from the server's threads, written by the node's own thread (a timer drains it):
    the ROS logger is only used where the ROS context is known to be alive. Lines posted before
    :meth:`open` (the server listens) are held back, so a failed start is reported by the one
    error line alone; after :meth:`close` they are dropped."""

    MAX = 10000

    def __init__(self, ros_logger):
        self.ros_logger = ros_logger
        self._lines: deque = deque(maxlen=self.MAX)
        self._open = False
        self._closed = False

    def info(self, text: str) -> None:
        if not self._closed:
            self._lines.append((logging.INFO, text))

    def warning(self, text: str) -> None:
        if not self._closed:
            self._lines.append((logging.WARNING, text))

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._closed = True
        self._lines.clear()

    def drain(self) -> None:
        if not self._open:
            return
        while self._lines and not self._closed:
            level, text = self._lines.popleft()
            repeats = 0
            while self._lines and self._lines[0] == (level, text):    # e.g. one broken pipe per send
                self._lines.popleft()
                repeats += 1
            if repeats:
                text = f"{text} (and {repeats} more times)"
            # one call site per severity (rclpy's logger keys its call sites by line)
            if level >= logging.WARNING:
                self.ros_logger.warning(text)
            else:
                self.ros_logger.info(text)


class _SdkLogHandler(logging.Handler):
    """The SDK's own log into the node's log: clients registered / unregistered as info; a client's
    full outbox (it reads too slowly and loses messages), a reset connection, a failed handshake
    as warnings (what the SDK reports at run time concerns one client: at most a warning; the
    server's own failures reach the node as exceptions)."""

    def __init__(self, queue: LogQueue):
        super().__init__(level=logging.INFO)
        self.queue = queue

    def emit(self, record) -> None:
        try:
            text = f"foxglove-sdk: {record.getMessage()}"
            if record.levelno >= logging.WARNING or " full" in text:
                self.queue.warning(text)
            else:
                self.queue.info(text)
        except Exception:  # logging must never raise into the SDK
            pass


def _sdk_logging(queue: LogQueue) -> None:
    """Route the SDK's log (INFO and up) to the node's log queue; the SDK takes its level once,
    before its first server starts."""
    sdk_logger = logging.getLogger("foxglove")
    for old in [h for h in sdk_logger.handlers if isinstance(h, _SdkLogHandler)]:
        sdk_logger.removeHandler(old)
    sdk_logger.addHandler(_SdkLogHandler(queue))
    sdk_logger.setLevel(logging.INFO)
    sdk_logger.propagate = False
    foxglove.set_log_level(logging.INFO)


class BridgeNode(Node):
    """See the module docstring. ``close()`` stops the server (idempotent)."""

    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        p = self.declare_parameter
        self.port = int(p("port", 8765, int_range(
            0, 65535, "TCP port of the Foxglove WebSocket server (0 = any free port, printed on the "
            "ready line)")).value)
        self.address = str(p("address", "127.0.0.1", string(
            "address to listen on (127.0.0.1 = this machine only; 0.0.0.0 = every interface)")).value)
        regex = str(p("topic_regex", "", string(
            "bridge only topics matching this Python regex ('' = every topic; /clock always)")).value)
        hidden = bool(p("include_hidden_topics", False, boolean(
            "also bridge hidden topics (a name element starting with '_')")).value)
        self.discovery_period_s = float(p("discovery_period_s", 0.5, float_range(
            0.05, 60.0, "period of the graph poll: new topics, QoS, connection graph, nodes [s]",
            show_range=True)).value)
        self.depth = int(p("queue_depth", 100, int_range(
            1, 100000, "depth of every ROS subscription (keep last); the SDK queues per client "
            "behind it")).value)
        self.backlog = int(p("message_backlog_size", 1024, int_range(
            1, 1000000, "messages the server queues per client; a slow client loses the oldest "
            "ones (and is disconnected when even its control messages back up)")).value)
        self.time_source = str(p("time_source", "clock", string(
            "log time of the messages: 'clock' = the latest /clock (sim time; broadcast to the "
            "clients), 'wall' = the receive time", choices=TIME_SOURCES)).value)
        self.server_name = str(p("server_name", NAME, string(
            "server name shown by Foxglove")).value)
        refuse_unknown_parameters(self)     # before the server binds: a misspelt name is refused
        if not self.address:
            raise ValueError("parameter address must not be empty")
        if self.time_source not in TIME_SOURCES:
            raise ValueError(f"parameter time_source={self.time_source!r} is not one of {list(TIME_SOURCES)}")

        self.book = core.TopicBook(core.TopicSelector(regex, hidden))
        self.params = core.ParameterStore()
        self.server = None
        self._closed = False
        self._sim_ns = [0]                      # latest /clock [ns], read by every callback
        self._channels: dict = {}              # topic -> foxglove.Channel
        self._subs: dict = {}                  # topic -> (subscription, (reliability, durability))
        self._graph = None
        self._param_nodes: dict = {}           # node -> state dict of its snapshot
        self._self_fqn = core.node_fqn(self.get_name(), self.get_namespace())

        self.log_queue = LogQueue(self.get_logger())
        _sdk_logging(self.log_queue)
        self._ctx = foxglove.Context()
        caps = [Capability.ConnectionGraph, Capability.Parameters]
        if self.time_source == "clock":
            caps.append(Capability.Time)
        try:
            self.server = foxglove.start_server(
                name=self.server_name, host=self.address, port=self.port, context=self._ctx,
                server_listener=_Listener(self), capabilities=caps,
                message_backlog_size=self.backlog)
        except RuntimeError as exc:
            reason = str(exc).replace("FoxgloveError: ", "")
            if "in use" in reason.lower():
                reason = f"port {self.port} is already in use ({reason})"
            raise BridgeStartError(f"cannot serve {core.ws_url(self.address, self.port)}: {reason}") from None
        self.url = core.ws_url(self.address, self.server.port)
        self.log_queue.open()
        self.create_timer(0.1, self.log_queue.drain)

        self.create_subscription(ParameterEvent, "/parameter_events", self._on_parameter_event,
                                 QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                            reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.VOLATILE))
        self.create_timer(self.discovery_period_s, self.discover)
        self.discover()
        print(f"{core.READY_PREFIX}{self.url}", flush=True)

    # ---------------------------------------------------------------------------------- topics
    def _callback_for(self, topic: str, log):
        """The raw callback of one topic: hand the bytes to the SDK, nothing else."""
        if topic == core.CLOCK_TOPIC:
            return self._clock_callback(log)
        if self.time_source == "clock":
            clock = self._sim_ns

            def cb(data):
                log(data, clock[0])
        else:
            def cb(data):
                log(data)
        return cb

    def _clock_callback(self, log):
        clock = self._sim_ns
        server = self.server
        sim = self.time_source == "clock"

        def cb(data):
            try:
                t = core.clock_ns(data)
            except ValueError:
                log(data)
                return
            if sim:
                clock[0] = t
                server.broadcast_time(t)
                log(data, t)
            else:
                log(data)
        return cb

    def _bridge(self, name: str, type_name: str, pubs) -> None:
        """Advertise one topic and subscribe to it, or refuse it with a reason."""
        try:
            msg_type = import_msg_type(type_name)
            schema = core.channel_schema(type_name)
        except (LookupError, core.UnresolvableType) as exc:
            self.book.refuse(name, [type_name], str(exc))
            return
        channel = foxglove.Channel(
            name, schema=Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
            message_encoding=core.MESSAGE_ENCODING, context=self._ctx)
        self._channels[name] = channel
        self.book.add(name, type_name)
        self._subscribe(name, msg_type, pubs)

    def _subscribe(self, name: str, msg_type, pubs) -> None:
        qos = subscription_qos([q.qos_profile for q in pubs], self.depth)
        key = (qos.reliability, qos.durability)
        old = self._subs.get(name)
        if old is not None:
            if old[1] == key:
                return
            self.destroy_subscription(old[0])
        sub = self.create_subscription(msg_type, name, self._callback_for(name, self._channels[name].base.log),
                                       qos, raw=True)
        self._subs[name] = (sub, key)
        self.get_logger().info(f"{'re-' if old else ''}bridging {name} [{self.book.bridged[name]}] "
                               f"{qos.reliability.name.lower()}/{qos.durability.name.lower()}")

    def discover(self) -> None:
        """One graph poll: new topics, QoS changes, the connection graph, new or gone nodes. A
        failure (e.g. the graph changing under the queries) is logged and the next poll retries:
        a viewer must not take itself down over the graph it watches."""
        if self._closed:
            return
        try:
            self._discover()
        except Exception as exc:  # noqa: BLE001 - see the docstring
            self.get_logger().warning(f"graph poll failed ({type(exc).__name__}: {exc}); retrying",
                                      throttle_duration_sec=10.0)

    def _discover(self) -> None:
        names_types = self.get_topic_names_and_types()
        publishers, subscribers = {}, {}
        pub_info = {}
        for name, _types in names_types:
            pubs = self.get_publishers_info_by_topic(name)
            pub_info[name] = pubs
            publishers[name] = [core.node_fqn(p.node_name, p.node_namespace) for p in pubs]
            subscribers[name] = [core.node_fqn(s.node_name, s.node_namespace)
                                 for s in self.get_subscriptions_info_by_topic(name)]
        for name, type_name in self.book.candidates(names_types):
            if pub_info.get(name):     # wait for a publisher: its QoS decides ours
                self._bridge(name, type_name, pub_info[name])
        for name, reason in self.book.take_new_refusals():
            self.get_logger().warning(f"topic {name} not bridged: {reason}")
        for name, (sub, _key) in list(self._subs.items()):
            if pub_info.get(name):     # a publisher with other QoS joined: match it
                self._subscribe(name, sub.msg_type, pub_info[name])
        nodes = {core.node_fqn(n, ns) for n, ns in self.get_node_names_and_namespaces()}
        self._publish_graph(publishers, subscribers, nodes)
        self._refresh_parameters(nodes - {self._self_fqn})

    def _publish_graph(self, publishers, subscribers, nodes) -> None:
        services = {}
        for fqn in sorted(nodes):
            ns, _, name = fqn.rpartition("/")
            try:
                for srv, _types in self.get_service_names_and_types_by_node(name, ns or "/"):
                    services.setdefault(srv, []).append(fqn)
            except Exception:  # the node left between the two calls
                continue
        snap = core.graph_snapshot(publishers, subscribers, services)
        if snap == self._graph:
            return
        graph = ConnectionGraph()
        for topic, ids in snap.published.items():
            graph.set_published_topic(topic, list(ids))
        for topic, ids in snap.subscribed.items():
            graph.set_subscribed_topic(topic, list(ids))
        for srv, ids in snap.services.items():
            graph.set_advertised_service(srv, list(ids))
        self.server.publish_connection_graph(graph)
        self._graph = snap

    # ------------------------------------------------------------------------------ parameters
    def _refresh_parameters(self, nodes: set) -> None:
        for gone in set(self._param_nodes) - nodes:
            self._drop_param_node(gone)
        now = time.monotonic()
        for fqn in sorted(nodes):
            st = self._param_nodes.setdefault(fqn, {"state": "new", "rounds": 0})
            if st["state"] in ("done", "gave_up"):
                continue
            if st["state"] == "calling":
                if now - st["since"] > PARAM_CALL_TIMEOUT_S:
                    self._destroy_param_clients(st)
                    st["state"] = "new"
                continue
            if "list" not in st:
                st["list"] = self.create_client(ListParameters, f"{fqn}/list_parameters")
                st["get"] = self.create_client(GetParameters, f"{fqn}/get_parameters")
            if not (st["list"].service_is_ready() and st["get"].service_is_ready()):
                st["rounds"] += 1
                if st["rounds"] > PARAM_SERVICE_ROUNDS:
                    self.get_logger().info(f"node {fqn} offers no parameter services; its parameters "
                                           "are not shown")
                    self._destroy_param_clients(st)
                    st["state"] = "gave_up"
                continue
            st["state"], st["since"] = "calling", now
            future = st["list"].call_async(ListParameters.Request())
            future.add_done_callback(lambda f, fqn=fqn, st=st: self._on_listed(fqn, st, f))

    def _on_listed(self, fqn: str, st: dict, future) -> None:
        if self._param_nodes.get(fqn) is not st or st["state"] != "calling" or future.result() is None:
            return
        names = list(future.result().result.names)
        req = GetParameters.Request(names=names)
        fut = st["get"].call_async(req)
        fut.add_done_callback(lambda f: self._on_values(fqn, st, names, f))

    def _on_values(self, fqn: str, st: dict, names, future) -> None:
        if self._param_nodes.get(fqn) is not st or st["state"] != "calling" or future.result() is None:
            return
        values = dict(zip(names, future.result().values))
        self.params.set_node(fqn, values)
        st["state"] = "done"
        self._destroy_param_clients(st)
        self.get_logger().info(f"parameters of {fqn}: {len(values)}")

    def _on_parameter_event(self, event) -> None:
        if event.node == self._self_fqn:
            return
        changed = {p.name: p.value for p in list(event.new_parameters) + list(event.changed_parameters)}
        deleted = [p.name for p in event.deleted_parameters]
        entries = self.params.update(event.node, changed, deleted)
        if entries and self.server is not None:
            self.server.publish_parameter_values([_fx_parameter(e) for e in entries])

    def _destroy_param_clients(self, st: dict) -> None:
        for key in ("list", "get"):
            client = st.pop(key, None)
            if client is not None:
                self.destroy_client(client)

    def _drop_param_node(self, fqn: str) -> None:
        st = self._param_nodes.pop(fqn)
        self._destroy_param_clients(st)
        self.params.drop_node(fqn)

    # ----------------------------------------------------------------------------------- exit
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub, _key in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        # after SIGINT the ROS context is already shut down: the SDK's shutdown log must not go
        # to the ROS logger any more
        self.log_queue.close()
        if self.server is not None:
            self.server.stop()
        for channel in self._channels.values():
            channel.close()
        print(f"{NAME}: stopped ({len(self._channels)} topics bridged)", file=sys.stderr, flush=True)


def main(args=None) -> int:
    return run_node(BridgeNode, NAME, args, hard_exit=True, error_prefix="",
                    config_errors=(ValueError, TypeError, ParameterException, BridgeStartError),
                    on_exit=BridgeNode.close)


if __name__ == "__main__":
    sys.exit(main())
