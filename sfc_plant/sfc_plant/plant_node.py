"""ROS 2 node around the slug flow crystallizer simulator: a thin shell over the ROS-free core.

The parameters are :class:`sfc_plant.plant_core.PlantNodeConfig` (declared with
``sfc_ros.params.declare_config``; every one is listed in sfc_bringup/config/plant.yaml), the
stepping logic is :class:`sfc_plant.lockstep.PlantLoop`: this module only turns timers and messages
into the loop's events and the loop's actions into messages, timers and log lines.

Topics (docs/architecture.md, "Topics"):
  publishes  /clock                        rosgraph_msgs/Clock            the plant owns sim time
             /sfc/plant/outlet             OutletMeasurement              reliable, depth 10
             /sfc/plant/psd                ParticleSizeDistribution       reliable, depth 10
             /sfc/plant/feed               FeedCondition                  reliable, transient local
             /sfc/plant/applied_setpoint   FlowSetpoint                   reliable, transient local,
                                           depth 10: the flows actually applied during
                                           [t_k, t_k+1) (step k, stamp t_k), published before the
                                           plant advances; the estimator builds u_history from it
                                           (it also covers held setpoints after misses/refusals)
             /diagnostics                  diagnostic_msgs/DiagnosticArray: the step status
                                           ("sfc_plant: plant", every sample) and the command
                                           authority report ("sfc_plant: command authority", every
                                           authority_report_period_s: refusals per reason, the
                                           /sfc/setpoint publishers, the command mode; ERROR = alarm)
  subscribes /sfc/setpoint                 FlowSetpoint                   reliable, transient local,
                                           keep all (see QOS_SETPOINT_SUB)

Command authority (docs/authority.md): with ``authority_key_file`` the plant applies only setpoints
signed by ``authority_controller`` (``command_mode`` controller) or ``authority_operator`` (manual);
without one (authority off, development) it warns at start and says so in every report.

Modes: ``lockstep`` (publish y_k, wait for the setpoint answering step k, advance; after
``lockstep_timeout_s`` of wall time hold the last valid setpoint and count a miss) and ``realtime``
(a wall timer advances one sample every sample_time_s / real_time_factor seconds with the latest
valid setpoint). The waits never block the executor: callbacks drive the loop.

The plant does not use sim time itself (it publishes /clock); its timers run on the steady clock.
"""
from __future__ import annotations

import array
import os
import sys
import time

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    import numpy as np
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.clock import Clock, ClockType
    from rclpy.duration import Duration
    from rclpy.exceptions import InvalidHandle, ParameterException
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock as ClockMsg

    from sfc_contract import loop_auth as la
    from sfc_contract.authority import KeyFileError
    from sfc_contract.topics import MODE_REQUEST
    from sfc_interfaces.msg import FeedCondition, FlowSetpoint, ModeRequest, OutletMeasurement, ParticleSizeDistribution
    from sfc_plant import lockstep as ls
    from sfc_plant.checkpoint import PlantCheckpointer, restore_loop
    from sfc_plant.config import PlantNodeConfig, build_runner, build_verifier, resume_runner
    from sfc_ros import setpoint_wire as wire
    from sfc_ros import topics
    from sfc_ros.input_auth import NodeAuth, endpoints
    from sfc_ros.internals import take_one
    from sfc_ros.launcher import RESTART_ENV
    from sfc_ros.params import declare_config
    from sfc_ros.run import run_node
    from sfc_ros.time import to_time_msg
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

# the outlet and the PSD keep their history for late readers (a restarted estimator primes its NARX
# history from it), deep enough for a stalled recorder to recover its backlog
QOS_OUTLET = topics.latched(topics.PUBLISH_DEPTH)
QOS_LATCHED = topics.latched(topics.LATCHED_PUBLISH_DEPTH)
QOS_SETPOINT = topics.latched(topics.LATCHED_PUBLISH_DEPTH)
# The setpoint subscription keeps every sample (KEEP_ALL, reliable): a flood from other writers can
# delay the controller's answer (a full reader makes the writers resend) but never evict it, as a
# KEEP_LAST history does once the backlog exceeds its depth. It is read raw (setpoint_wire: no
# message object, oversized strings never decoded) and drained for up to DRAIN_BUDGET_S per wake-up,
# so the plant takes samples faster than a Python flood can send them (docs/authority.md, measured).
QOS_SETPOINT_SUB = topics.latched_keep_all()
QOS_CLOCK = topics.latched(topics.PUBLISH_DEPTH)   # history: a restarted recorder stamps what it missed
#: longest wall time one setpoint callback keeps taking samples from the reader [s]
DRAIN_BUDGET_S = 0.01
#: under a flood: poll period of an empty reader within DRAIN_BUDGET_S [s]
FLOOD_POLL_S = 0.0005
#: under a flood of forged mode requests: how long one wake-up polls that input at most [s] (short: the
#: plant's setpoint intake and step timer are not among the inputs polled then; sfc_ros.input_auth)
MODE_REQUEST_FLOOD_BUDGET_S = 0.005


def _kv(pairs):
    return [KeyValue(key=k, value=v) for k, v in pairs]


class PlantNode(Node):
    """The plant node; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("sfc_plant", **kwargs)
        if self.get_parameter("use_sim_time").value:
            self.get_logger().warn("use_sim_time=true ignored: the plant publishes /clock itself "
                                   "and runs on wall/steady time")
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
        self.config = declare_config(self, PlantNodeConfig, last=True)
        # restarted by its supervisor with a checkpoint: resume there (no new steady state)
        resumed = resume_runner(self.config, self._log) if os.environ.get(RESTART_ENV) else None
        runner = resumed[0] if resumed else build_runner(self.config, self._log)
        verifier = build_verifier(self.config, self._log)
        self.loop = ls.PlantLoop(self.config, runner, clock=time.monotonic, on_action=self._do,
                                 verifier=verifier)
        self.checkpointer = None
        if resumed:
            restore_loop(self.loop, resumed[1])
        if self.config.checkpoint_file:
            self.checkpointer = PlantCheckpointer(self.config.checkpoint_file, resume=bool(resumed))
            self.loop.checkpointer = self.checkpointer
        if verifier is None:
            self.get_logger().warn(
                "command authority OFF (authority_key_file is ''): any node on this domain that publishes a "
                "valid setpoint on /sfc/setpoint commands the plant; development only (docs/authority.md)")
        else:
            self.get_logger().info(
                f"command authority on: key {self.config.authority_key_file}; "
                f"{self.loop.commanding_id()!r} commands (command_mode {self.loop.command_mode})")

        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, QOS_CLOCK)
        self.pub_outlet = self.create_publisher(OutletMeasurement, topics.OUTLET, QOS_OUTLET)
        self.pub_psd = self.create_publisher(ParticleSizeDistribution, topics.PSD, QOS_OUTLET)
        self.pub_feed = self.create_publisher(FeedCondition, topics.FEED, QOS_LATCHED)
        self.pub_applied = self.create_publisher(FlowSetpoint, topics.APPLIED_SETPOINT, QOS_SETPOINT)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.diagnostics_qos())
        # producer authentication (docs/authority.md): outlet, feed and applied setpoint signed with
        # the plant's own key; /clock has no signature, so any other /clock publisher is an alarm
        # command_mode changes only through an operator-signed request (docs/authority.md)
        operator = self.loop.operator_id
        op_key = {operator: verifier.keys[operator]} if verifier is not None else {}
        self.auth = NodeAuth(self, self.config.authority_keyring_file, la.PLANT_ID,
                             trusted={la.MODE_REQUEST: (MODE_REQUEST, operator)} if op_key else {},
                             watch={topics.CLOCK: self.get_name()},
                             report_period_s=self.config.authority_report_period_s, extra_keys=op_key,
                             flood_budget_s=MODE_REQUEST_FLOOD_BUDGET_S)
        self.auth.subscribe(ModeRequest, MODE_REQUEST, self._on_mode_request, topics.volatile(10))
        self._sfc_internal_set = False
        self._unresolved = la.UnresolvedGids()   # /sfc/setpoint publishers whose names are not resolved yet
        self.sub_setpoint = self.create_subscription(FlowSetpoint, topics.SETPOINT, self._on_setpoint,
                                                     QOS_SETPOINT_SUB, raw=True)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._startup_timer = self.create_timer(ls.STARTUP_TICK_S, self._on_startup_tick, clock=self._steady)
        self._report_timer = self.create_timer(self.config.authority_report_period_s, self._on_report_tick,
                                               clock=self._steady)
        self._timeout_timer = None
        self._step_timers = []
        self._linger_timer = None
        cfg = self.config
        self.get_logger().info(
            f"plant ready: mode={cfg.mode}, t0={runner.t_s:.1f} s, sample {runner.sample_time_s:g} s, "
            f"seed {cfg.seed}, initial {runner.applied.as_ml_min()}, w_cryst {cfg.w_cryst:g}")

    @property
    def finished(self) -> bool:
        return self.loop.finished

    def _log(self, level: str, text: str) -> None:
        # one call site per severity (rclpy refuses a call site whose severity changes)
        if level == "warn":
            self.get_logger().warn(text)
        else:
            self.get_logger().info(text)

    # ------------------------------------------------------------------ events -> the loop
    def _setpoint_publishers(self) -> list:
        """Fully qualified node names of the /sfc/setpoint publishers the graph shows. A publisher
        whose node the graph has not resolved yet (placeholder names while a participant is being
        discovered) is listed only once it has stayed unresolved for UNRESOLVED_GRACE_S, as "unknown
        publisher at gid ..." (never the placeholder: that was a false alarm naming nobody)."""
        eps = endpoints(self, topics.SETPOINT)
        names = [e.node for e in eps if e.resolved]
        names += [f"unknown publisher at gid {g}" for g in
                  self._unresolved.update({e.gid for e in eps if not e.resolved})]
        return names

    def _on_startup_tick(self):
        if self.loop.verifier is None:
            publishers = self.count_publishers(topics.SETPOINT)
        else:   # with the authority on, only the commanding node's publisher counts
            wanted = (self.config.authority_controller if self.loop.command_mode == "controller"
                      else self.config.authority_operator)
            publishers = sum(ls.name_matches(n, wanted) for n in self._setpoint_publishers())
        # and matched with this reader: the graph can show a publisher whose endpoint is not matched
        # yet (on a lossy link to another host, seconds later), whose answers would come too late
        publishers = min(publishers, self.sub_setpoint.get_publisher_count())
        outlet = self.pub_outlet.get_subscription_count()
        inputs = min(self.pub_applied.get_subscription_count(), self.pub_feed.get_subscription_count())
        if inputs < self.config.startup_min_input_subscribers:
            outlet = 0      # not ready: as if the outlet had no subscriber yet
        missing = (self._missing_subscribers(topics.OUTLET, self.config.startup_outlet_subscriber_nodes)
                   + self._missing_subscribers(topics.MPC_DIAGNOSTICS,
                                               self.config.startup_diagnostics_subscriber_nodes)
                   + self._missing_subscribers(topics.NARX_STATE, self.config.startup_state_subscriber_nodes))
        self.loop.on_startup_tick(outlet, publishers, self.count_subscribers(topics.MPC_DIAGNOSTICS), missing)

    def _missing_subscribers(self, topic: str, wanted: str) -> list:
        """The names of ``wanted`` (comma-separated) without a subscription on ``topic`` in the graph,
        as 'name on topic'."""
        names = [n.strip() for n in wanted.split(",") if n.strip()]
        if not names:
            return []
        present = [i.node_namespace.rstrip("/") + "/" + i.node_name
                   for i in self.get_subscriptions_info_by_topic(topic)]
        return [f"{n} on {topic}" for n in names if not any(ls.name_matches(p, n) for p in present)]

    def _on_report_tick(self):
        self.loop.on_report_tick(self._setpoint_publishers())

    def _on_mode_request(self, msg):
        """An operator's command_mode request: applied only when signed by authority_operator with a
        new sequence and stamped within MODE_REQUEST_MAX_AGE_S of this wall clock (refusals counted in
        the input authentication report, an alarm); the change is logged and reported at once, and the
        command_mode parameter shows it."""
        seq = int(msg.signer_sequence)
        if self.loop.verifier is not None:
            age_s = (time.time_ns() - (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)) * 1e-9
            if abs(age_s) > la.MODE_REQUEST_MAX_AGE_S and self.auth.verifier is not None:
                self.auth.verifier.count(la.MODE_REQUEST, la.STALE_REQUEST,
                                         f"mode request stamped {age_s:.1f} s from this wall clock (at most "
                                         f"{la.MODE_REQUEST_MAX_AGE_S:g} s)")
                return
            if self.auth.refuse(la.MODE_REQUEST, msg):
                return
            how = f"by an operator-signed request (signer {msg.signer_id!r}, sequence {seq})"
        else:
            how = "by an unsigned request (command authority OFF, development)"
        mode = str(msg.mode)[:32]
        if mode not in ("controller", "manual"):
            self.get_logger().warn(f"mode request {how}: command_mode {mode!r} is not controller or manual")
            return
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(msg.header.stamp.sec))
        self.loop.set_command_mode(mode, f"{how}, signed at {stamp}")
        self._sfc_internal_set = True
        try:
            self.set_parameters([Parameter("command_mode", Parameter.Type.STRING, mode)])
        finally:
            self._sfc_internal_set = False

    def _on_setpoint(self, raw: bytes):
        """The setpoint subscription (raw): this sample, then whatever else the reader holds, for at
        most DRAIN_BUDGET_S. When this callback refused something (a flood), an empty reader is
        polled every FLOOD_POLL_S until the budget is spent, so that a flood costs one executor
        wake-up (a few hundred microseconds in rclpy) per batch, not per sample; an authorized
        setpoint arriving meanwhile is applied at once. Without refusals it returns at once."""
        refused = self.loop.refused
        self._one_setpoint(raw)
        deadline = time.monotonic() + DRAIN_BUDGET_S
        try:
            while True:
                got = take_one(self.sub_setpoint, raw=True)
                now = time.monotonic()
                if got is not None:
                    self._one_setpoint(got[0])
                elif self.loop.refused == refused or now + FLOOD_POLL_S > deadline:
                    break
                else:
                    time.sleep(FLOOD_POLL_S)
                if now > deadline:
                    break
        except InvalidHandle:        # shutting down
            pass

    def _one_setpoint(self, raw: bytes):
        # read straight from the wire: string lengths first (nothing oversized is decoded or copied),
        # then the loop checks the tag before anything else
        w = wire.parse_setpoint(raw, FlowSetpoint)
        if w is wire.NOT_PLAIN_CDR:
            w = wire.from_message(deserialize_message(raw, FlowSetpoint))
        elif isinstance(w, wire.Oversized):
            self.loop.on_unreadable(w.step, wire.oversized_reason(w))
            return
        self.loop.on_setpoint(ls.Setpoint(
            q_pm_m3s=w.q_pm_m3s, q_air_m3s=w.q_air_m3s, q_tm_m3s=w.q_tm_m3s, source=w.source, step=w.step,
            stamp_s=w.sec + w.nanosec * 1e-9, controller_id=w.controller_id, sequence=w.sequence,
            auth_tag=w.auth_tag, stamp_ns=w.sec * 1_000_000_000 + w.nanosec))

    # ------------------------------------------------------------------ actions -> ROS
    def _do(self, action) -> None:
        handler = self._HANDLERS[type(action)]
        handler(self, action)

    def _clock(self, a: ls.PublishClock):
        self.pub_clock.publish(ClockMsg(clock=to_time_msg(a.t_s)))

    def _sample(self, a: ls.PublishSample):
        stamp = to_time_msg(a.t_s)
        fm = FeedCondition()
        fm.header.stamp = stamp
        fm.header.frame_id = "sfc_inlet"
        fm.step = a.step
        fm.w_cryst, fm.c_in_kgkg = a.feed.w_cryst, a.feed.c_in_kgkg
        fm.t_pm_in_k, fm.t_tm_in_k = a.feed.t_pm_in_k, a.feed.t_tm_in_k
        self.auth.stamp_s = a.t_s
        self.pub_feed.publish(self.auth.sign(la.FEED, fm))
        om = OutletMeasurement()
        om.header.stamp = stamp
        om.header.frame_id = "sfc_outlet"
        om.step = a.step
        (om.t_pm_k, om.t_tm_k, om.c_pm_kgkg, om.d10_m, om.d50_m, om.d90_m) = (float(v) for v in a.y)
        om.particle_count = int(max(0, min(2**32 - 1, a.particle_count)))
        self.pub_outlet.publish(self.auth.sign(la.OUTLET, om))
        pm = ParticleSizeDistribution()
        pm.header.stamp = stamp
        pm.header.frame_id = "sfc_outlet"
        pm.step = a.step
        pm.bin_edges_m = array.array("d", np.asarray(a.psd_edges_m, dtype=float).tobytes())
        pm.counts = array.array("d", np.asarray(a.psd_counts, dtype=float).tobytes())
        self.pub_psd.publish(pm)
        st = DiagnosticStatus(name="sfc_plant: plant", hardware_id="sfc_plant", message=a.message,
                              level=DiagnosticStatus.WARN if a.warn else DiagnosticStatus.OK)
        st.values = _kv(a.diagnostics)
        self._publish_diag(a.t_s, st)

    def _applied(self, a: ls.PublishApplied):
        am = FlowSetpoint()
        am.header.stamp = to_time_msg(a.t_s)
        am.header.frame_id = "sfc_plant"
        am.step = a.step
        am.q_pm_m3s, am.q_air_m3s, am.q_tm_m3s = a.flows.q_pm_m3s, a.flows.q_air_m3s, a.flows.q_tm_m3s
        am.source = a.flows.source
        am.held = bool(a.held)
        am.controller_id = a.flows.controller_id
        am.sequence = int(a.flows.sequence)
        self.pub_applied.publish(self.auth.sign(la.APPLIED, am))

    def _refused(self, a: ls.RefuseSetpoint):
        pass            # counted by the loop; reported with the next PublishAuthority

    _LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}

    def _authority(self, a: ls.PublishAuthority):
        st = DiagnosticStatus(name="sfc_plant: command authority", hardware_id="sfc_plant",
                              message=a.message, level=self._LEVELS[a.level])
        st.values = _kv(a.diagnostics)
        self._publish_diag(a.t_s, st)

    def _publish_diag(self, t_s: float, status) -> None:
        da = DiagnosticArray()
        da.header.stamp = to_time_msg(t_s)
        da.status = [status]
        self.pub_diag.publish(da)

    def _logged(self, a: ls.Log):
        # the loop reports once per period already; never more than once a second per kind (a call
        # site each: rclpy throttles per call site)
        if a.throttled == "refusals":
            self.get_logger().warn(a.text, throttle_duration_sec=1.0)
        elif a.throttled:
            self.get_logger().warn(a.text, throttle_duration_sec=1.0)
        else:
            self._log(a.level, a.text)

    def _start_timers(self, a: ls.StartTimers):
        self._startup_timer.cancel()
        if a.timeout_s is not None:
            self._timeout_timer = self.create_timer(a.timeout_s, self.loop.on_timeout, clock=self._steady)
            self._step_timers.append(self._timeout_timer)
        if a.realtime_period_s is not None:
            self._step_timers.append(self.create_timer(a.realtime_period_s, self.loop.on_realtime_tick,
                                                       clock=self._steady))
        if a.clock_period_s is not None:
            self._step_timers.append(self.create_timer(a.clock_period_s, self.loop.on_realtime_clock,
                                                       clock=self._steady))

    def _restart_timeout(self, a: ls.RestartTimeout):
        self._timeout_timer.reset()

    def _finish(self, a: ls.Finish):
        for t in self._step_timers:
            t.cancel()
        self._finished_at = time.monotonic()
        self._said_waiting = False
        self._linger_timer = self.create_timer(a.linger_s, self._on_linger, clock=self._steady)

    def _on_linger(self):
        """The linger is over: exit, unless a reader the start-up waited for is missing or has not
        acknowledged every sample (a recorder restarted near the end takes what it missed from this
        node's history, which goes with the process; a killed reader's ghost never acknowledges),
        for at most exit_wait_for_readers_s (0: off, the default; ``sfc run`` sets it, its nodes
        send a heartbeat every 0.1 s, so the wait costs a tenth of a second, not Fast DDS's 3 s)."""
        wait = self.config.exit_wait_for_readers_s
        if wait > 0 and time.monotonic() - self._finished_at < wait and not self._readers_caught_up():
            if not self._said_waiting:
                self._said_waiting = True
                self.get_logger().info(f"finished; waiting (at most {wait:g} s) for the outlet's readers to "
                                       "be back and acknowledge every sample")
            return
        if self._said_waiting:
            self.get_logger().info(f"the outlet's readers have every sample after "
                                   f"{time.monotonic() - self._finished_at:.1f} s; exiting")
        self.loop.on_linger_done()

    def _readers_caught_up(self) -> bool:
        cfg = self.config
        if self.pub_outlet.get_subscription_count() < cfg.startup_min_outlet_subscribers:
            return False
        if self._missing_subscribers(topics.OUTLET, cfg.startup_outlet_subscriber_nodes):
            return False
        # the per-step samples (the bag's completeness); /diagnostics, sent at its own pace, is not
        # waited for (its acknowledgement can take seconds)
        ack = Duration(seconds=0.05)
        return all(p.wait_for_all_acked(ack) for p in (self.pub_outlet, self.pub_applied, self.pub_clock))

    def _exit(self, a: ls.Exit):
        self._linger_timer.cancel()

    _HANDLERS = {ls.PublishClock: _clock, ls.PublishSample: _sample, ls.PublishApplied: _applied,
                 ls.RefuseSetpoint: _refused, ls.PublishAuthority: _authority, ls.Log: _logged,
                 ls.StartTimers: _start_timers,
                 ls.RestartTimeout: _restart_timeout, ls.Finish: _finish, ls.Exit: _exit}


def main(args=None):
    # bad configuration: one clear line, no traceback
    return run_node(PlantNode, "sfc_plant", args, hard_exit=True, until=lambda node: node.finished,
                    result=lambda node: ls.EXIT_CONTROLLER_LOST if node.loop.controller_lost else 0,
                    config_errors=(ValueError, FileNotFoundError, TypeError, KeyError,
                                   ParameterException, KeyFileError))


if __name__ == "__main__":
    sys.exit(main())
