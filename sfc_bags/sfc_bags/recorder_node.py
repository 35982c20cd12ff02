"""Recorder node: every topic of the graph (or a list / regex) into a rosbag2 MCAP bag.

Subscriptions are raw (serialized CDR, no deserialisation) and created as topics appear (graph
polled every ``discovery_period_s``); their QoS adapts to the publishers (reliable / transient local
only when every publisher offers it).  ``/clock`` is recorded like any topic. Log time: the receive time
(wall clock, as rosbag2), or with ``use_sim_time:=true`` (as ``ros2 bag record --use-sim-time``;
``sfc run`` and the launch file set it) the latest ``/clock`` received before the message
(:mod:`sfc_bags.simtime`), so the bag plays in the plant's time; the publish time stays the
sender's wall clock either way. The recorder's own timers run on the steady clock.
SIGINT/SIGTERM finalise the bag (further signals during the finalisation are ignored:
sfc_ros.run).

Under load (e.g. thousands of setpoints a second from another publisher) every topic keeps its
own subscription in its own callback group, and a callback takes what has queued up on its topic
(up to ``DRAIN_MAX`` messages) before the executor moves on, so a flooded topic costs one
executor round per batch instead of one per message and cannot starve the others.

Chunks: besides the size and age triggers, a chunk is written whenever a message of
``flush_on_topic`` (default /sfc/plant/outlet, the plant's step boundary) arrives, so a SIGKILL
loses at most one control step. A file-system failure (disk full, read-only, I/O error) stops the
recording: one error line, the bag cut back to its last complete chunk (readable, repairable),
exit code 2.

A recorder restarted by its supervisor (SFC_RESTART_INCARNATION set, ``sfc run``) continues the
same bag: the killed one's file, up to its last complete chunk, is copied into a new file that
takes its place (sfc_bags.writer), and what was published while no recorder ran comes from the
writers' history (the graph's writers are transient local): the recorder takes everything it is
sent until every topic of the bag has its reader again and nothing has come for
``RECOVERY_QUIET_S`` (at most ``RECOVERY_MAX_S``), drops what the old file already holds and
writes the rest in publication order, each message at the sim time of the latest /clock published
before it, then records as usual.

Run:  recorder_node --ros-args -p output_dir:=bags/runs/my_run -p topic_regex:='^/sfc/'
"""
from __future__ import annotations

import os
import sys
import threading
import time
from datetime import datetime, timezone

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the imports: exit 0, no traceback
try:
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
    from rclpy.clock import Clock, ClockType
    from rclpy.exceptions import ParameterException
    from rclpy.node import Node

    from sfc_contract.paths import runs_dir
    from sfc_contract.topics import CLOCK
    from sfc_ros.internals import take_queued
    from sfc_ros.launcher import RESTART_ENV
    from sfc_ros.params import declare_config
    from sfc_ros.run import run_node

    from .config import RecorderConfig
    from .rosutil import import_msg_type, qos_to_dict, subscription_qos
    from .simtime import SimLogTime, clock_ns
    from .writer import BagWriteError, BagWriter
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

#: messages a callback takes from its topic's queue before returning to the executor
DRAIN_MAX = 200
#: a restarted recorder's recovery from the writers' history: the quiet time that ends it, its
#: longest duration, the poll period [s]
RECOVERY_QUIET_S = 0.5
RECOVERY_MAX_S = 10.0
RECOVERY_POLL_S = 0.05


def default_output_dir() -> str:
    """bags/runs/run_<UTC time> (:func:`sfc_contract.paths.runs_dir`)."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return str(runs_dir() / f"run_{stamp}")


class RecorderNode(Node):
    """See module docstring. ``close()`` finalises the bag (idempotent). Parameters:
    :class:`sfc_bags.config.RecorderConfig` (sfc_bringup/config/recorder.yaml)."""

    def __init__(self, **kwargs):
        super().__init__("sfc_recorder", **kwargs)
        self.config = cfg = declare_config(self, RecorderConfig, last=True)
        out = cfg.output_dir or default_output_dir()
        self.only = set(cfg.topics)
        self.regex = cfg.include
        self.exclude = cfg.exclude
        self.depth = cfg.queue_depth
        self.hidden = cfg.include_hidden_topics
        self.record_clock = cfg.record_clock
        restarted = bool(os.environ.get(RESTART_ENV))
        self.writer = BagWriter(out, compression=cfg.compression, chunk_size=cfg.chunk_size_bytes,
                                flush_interval_s=cfg.flush_interval_s,
                                custom_data=cfg.custom_data_dict(),
                                boundary_topic=cfg.flush_on_topic or None, resume=restarted)
        # a restarted recorder first takes the writers' history (see the module docstring)
        self._recovering = restarted
        self._recovery_lock = threading.Lock()
        self._recovered: list = []
        self._recovery_started = time.monotonic()
        self._recovery_last = None
        self._subs = {}
        self._skipped: set[str] = set()
        self._closed = False
        self.received = 0
        try:
            self._start(cfg)
        except BaseException:
            # a stop signal (or an error) during the construction: the node object never reaches
            # run_node's teardown, so finalise the (empty) bag here -- never leave it unfinalised
            self.writer.close()
            raise

    def _start(self, cfg) -> None:
        # log time: receive time, or with use_sim_time the latest /clock (sfc_bags.simtime)
        self.sim = SimLogTime() if self.get_parameter("use_sim_time").value else None
        self._timer_group = MutuallyExclusiveCallbackGroup()
        steady = Clock(clock_type=ClockType.STEADY_TIME)    # not sim time: /clock jumps or stops
        self.create_timer(cfg.discovery_period_s, self.discover, callback_group=self._timer_group,
                          clock=steady)
        self.create_timer(min(0.1, cfg.flush_interval_s / 2), self._flush_tick,
                          callback_group=self._timer_group, clock=steady)
        self.get_logger().info(f"recording into {self.writer.bag_dir} (log time: "
                               f"{'/clock, sim time' if self.sim else 'receive time'})")
        if self._recovering:
            self.get_logger().info(f"continuing the bag: {self.writer.continued_from} messages kept from "
                                   "the killed recorder's file; taking the writers' history")
            self._recovery_timer = self.create_timer(RECOVERY_POLL_S, self._recovery_tick,
                                                     callback_group=self._timer_group, clock=steady)
        self.discover()

    def wanted(self, name: str) -> bool:
        if name == CLOCK and self.record_clock:
            return self.exclude is None or not self.exclude.search(name)
        if self.only and name not in self.only:
            return False
        if self.regex is not None and not self.regex.search(name):
            return False
        if self.exclude is not None and self.exclude.search(name):
            return False
        if not self.hidden and any(p.startswith("_") for p in name.split("/") if p):
            return False
        return True

    def discover(self) -> None:
        if self._closed:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or name in self._skipped or not self.wanted(name):
                continue
            if len(types) != 1:
                self.get_logger().warning(f"topic {name} has several types {types}; not recorded")
                self._skipped.add(name)
                continue
            pubs = self.get_publishers_info_by_topic(name)
            if not pubs:
                continue  # only subscribers so far: wait until a publisher tells us its QoS
            type_name = types[0]
            try:
                msg_type = import_msg_type(type_name)
            except LookupError as exc:
                self.get_logger().warning(f"topic {name} not recorded: {exc}")
                self._skipped.add(name)
                continue
            pub_qos = [p.qos_profile for p in pubs]
            hashes = {str(p.topic_type_hash) for p in pubs} - {"INVALID"}
            try:
                self.writer.add_topic(name, type_name, [qos_to_dict(q) for q in pub_qos],
                                      type_hash=sorted(hashes)[0] if hashes else None)
            except Exception as exc:  # definition not found etc.: record nothing rather than junk
                self.get_logger().error(f"topic {name} ({type_name}) not recorded: {exc}")
                self._skipped.add(name)
                continue
            # reliable readers keep all: a foreign writer's flood cannot evict a producer's sample
            qos = subscription_qos(pub_qos, self.depth, keep_all=True)
            holder = []
            self._subs[name] = sub = self.create_subscription(
                msg_type, name, self._callback_for(name, msg_type, holder), qos, raw=True,
                callback_group=MutuallyExclusiveCallbackGroup())
            holder.append(sub)
            self.get_logger().info(
                f"recording {name} [{type_name}] {qos.reliability.name.lower()}/"
                f"{qos.durability.name.lower()}")

    def _recovery_tick(self) -> None:
        now = time.monotonic()
        quiet = self._recovery_last is not None and now - self._recovery_last >= RECOVERY_QUIET_S
        # every topic of the bag so far has its reader again (its writers' history came with it)
        back = all(name in self._subs for name in self.writer.topics)
        if self._recovering and ((quiet and back) or now - self._recovery_started >= RECOVERY_MAX_S):
            self._end_recovery()

    def _end_recovery(self) -> None:
        """Write what the writers' history brought that the bag lacks, in publication order."""
        self._recovery_timer.cancel()
        with self._recovery_lock:
            self._recovering = False
            got, self._recovered = self._recovered, []
        got.sort(key=lambda r: (r[3], r[4]))        # publish time, sequence
        clocks = [(publish, clock_ns(data)) for name, data, _, publish, _ in got if name == CLOCK]
        written = dup = 0
        latest_sim, ci = None, 0
        for name, data, recv, publish, seq in got:
            while ci < len(clocks) and clocks[ci][0] <= publish:
                latest_sim = clocks[ci][1]
                ci += 1
            if self.writer.recorded_before(name, data):
                dup += 1
                continue
            log_time = recv
            if self.sim is not None:
                log_time = latest_sim if latest_sim is not None else (clocks[0][1] if clocks else 0)
            self.writer.write(name, data, log_time, publish_time_ns=publish, sequence=seq)
            written += 1
        if self.sim is not None and clocks:
            self.sim.clock(time.time_ns(), clocks[-1][1])      # live from here on
        self.get_logger().info(
            f"continued the bag: {written} messages from the writers' history written, {dup} already "
            f"in it ({time.monotonic() - self._recovery_started:.2f} s)")

    def _record(self, name: str, data, info) -> None:
        if self._recovering:
            with self._recovery_lock:
                if self._recovering:
                    now = time.time_ns()
                    recv = info.get("received_timestamp") or now
                    self._recovered.append((name, bytes(data), recv, info.get("source_timestamp") or recv,
                                            info.get("publication_sequence_number", 0) or 0))
                    self._recovery_last = time.monotonic()
                    self.received += 1
                    return
        now = time.time_ns()
        # receive time = when the middleware received the sample (not when the executor got to
        # it), so the bag keeps the arrival order across topics even if this process lags
        recv = info.get("received_timestamp") or 0
        log_time = recv if 0 < recv <= now and now - recv < 60_000_000_000 else now
        self.received += 1
        publish = info.get("source_timestamp") or now
        seq = info.get("publication_sequence_number", 0) or 0
        if self.sim is not None:
            if name == CLOCK:
                self._take_clock(data, log_time, publish, seq)
                return
            self._take_pending_clock()
            sim = self.sim.time_of(log_time)
            if sim is None:                      # before the run's first /clock
                if self.sim.hold((name, bytes(data), publish, seq)):
                    return
                sim = 0
            log_time = sim
        self.writer.write(name, data, log_time, publish_time_ns=publish, sequence=seq)

    def _take_clock(self, data, recv_ns: int, publish: int, seq: int) -> None:
        try:
            sim = clock_ns(data)
        except ValueError:
            sim = self.sim.time_of(recv_ns) or 0
        first = not self.sim.started
        self.sim.clock(recv_ns, sim)
        if first:     # what came before the first /clock starts the bag with it
            for name, held, p, s in self.sim.release():
                self.writer.write(name, held, sim, publish_time_ns=p, sequence=s)
        self.writer.write(CLOCK, data, sim, publish_time_ns=publish, sequence=seq)

    def _take_pending_clock(self) -> None:
        """Take the /clock samples already delivered (their callback may come after this one's),
        so a message is stamped with the latest /clock that arrived before it."""
        sub = self._subs.get(CLOCK)
        if sub is None:
            return
        for data, info in take_queued(sub, raw=True):
            now = time.time_ns()
            recv = info.get("received_timestamp") or 0
            recv = recv if 0 < recv <= now and now - recv < 60_000_000_000 else now
            self.received += 1
            self._take_clock(data, recv, info.get("source_timestamp") or now,
                             info.get("publication_sequence_number", 0) or 0)

    def _callback_for(self, name: str, msg_type, holder: list):
        record = self._record

        def cb(data, info):
            if self._closed:
                return
            record(name, data, info)
            # take what else is queued on this topic (bounded: the other topics get their turn)
            for got in take_queued(holder[0], raw=True, limit=DRAIN_MAX):
                record(name, *got)
        return cb

    def _drain_all(self) -> None:
        """Write what is still queued on every subscription (a stop must not drop the backlog)."""
        for name, sub in list(self._subs.items()):
            for got in take_queued(sub, raw=True):
                self._record(name, *got)

    def _flush_tick(self) -> None:
        if not self._closed:
            self.writer.maybe_flush()

    def close(self) -> None:
        """Stop recording and finalise the bag (idempotent). BagWriteError when the bag cannot
        be finalised (it is then left readable, cut at its last complete chunk)."""
        if self._closed:
            return
        if self.writer.failed is None:
            self._drain_all()
            if self._recovering:
                self._end_recovery()
            if self.sim is not None and self.sim.held:   # no /clock came: receive order, time 0
                for name, held, p, seq in self.sim.release():
                    self.writer.write(name, held, 0, publish_time_ns=p, sequence=seq)
        self._closed = True
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        w = self.writer
        failed = w.failed
        w.close()
        what = "stopped after writing" if failed is not None else "wrote"
        print(f"sfc_recorder: {what} {w.flushed_message_count} messages on "
              f"{len(w.topics)} topics to {w.bag_dir}", file=sys.stderr, flush=True)


def main(args=None) -> int:
    return run_node(RecorderNode, "sfc_recorder", args, hard_exit=True, error_prefix="",
                    config_errors=(ValueError, TypeError, OSError, ParameterException),
                    run_errors=(ValueError, FileExistsError, BagWriteError),
                    on_exit=RecorderNode.close)


if __name__ == "__main__":
    sys.exit(main())
