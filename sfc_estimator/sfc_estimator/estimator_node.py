"""ROS 2 node: the NARX state of the crystallizer from the plant's topics (thin shell over narx.py).

Subscribes  /sfc/plant/outlet            OutletMeasurement  (reliable, transient local, keep all)
            /sfc/plant/applied_setpoint  FlowSetpoint       (reliable, transient local, depth 10):
                                         the flows the plant applied during [t_j, t_j+1), step j;
                                         parameter ``applied_input_topic`` ('/sfc/setpoint' uses
                                         the requested setpoints instead, for a plant that does
                                         not report what it applied)
            /sfc/plant/feed              FeedCondition      (reliable, transient local)
Publishes   /sfc/estimator/narx_state    NarxState          (reliable, depth 10), once per outlet
            /diagnostics                 DiagnosticArray

The state for step k is published once the measurement y_k, the applied input u_{k-1} and the feed
of t_k are known (or after ``input_wait_timeout_s`` of wall time, then marked not valid with the
reason if something is missing).  A rejected measurement is published at once as not valid.
Stale or duplicate measurements are ignored (reported on /diagnostics), they do not publish a state.
Run it with use_sim_time:=true in the graph (the stamps it publishes are the measurement stamps).

Restarted by its supervisor (SFC_RESTART_INCARNATION set), it first primes from the history the
plant's writers keep (transient local: the outlets, the applied setpoints and the feed of the run
so far), releasing nothing, until every input is matched with its writer and no sample has come for
PRIMING_QUIET_S; then it releases the
newest step's state, its NARX history full (sfc_estimator.gate). No LAG new steps to wait for.

Parameters: :class:`sfc_estimator.narx.EstimatorConfig` (sfc_bringup/config/estimator.yaml).
"""
from __future__ import annotations

import os
import sys

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.clock import Clock, ClockType
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.node import Node

    from sfc_contract import loop_auth as la
    from sfc_estimator.gate import StateGate
    from sfc_estimator.narx import INPUT_NAMES, OUTPUT_NAMES, EstimatorConfig
    from sfc_interfaces.msg import FeedCondition, FlowSetpoint, NarxState, OutletMeasurement
    from sfc_ros import topics
    from sfc_ros.input_auth import NodeAuth
    from sfc_ros.launcher import RESTART_ENV
    from sfc_ros.params import declare_config
    from sfc_ros.readiness import WhenMatched
    from sfc_ros.run import run_node
    from sfc_ros.time import from_time_msg, to_time_msg
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

# the inputs keep every sample (KEEP_ALL): forged samples from another writer are refused after
# verification and must not evict the plant's from the reader's history (docs/authority.md)
QOS_OUTLET_SUB = topics.volatile_keep_all()
# a restarted estimator's: transient local, so that it gets the plant's outlet history (the plant's
# writer keeps it); a volatile writer does not match it, so a first start keeps the volatile reader
QOS_OUTLET_PRIMING_SUB = topics.latched_keep_all()
#: priming of a restarted estimator: poll period, quiet time that ends it, longest wait [s]
PRIMING_POLL_S = 0.05
PRIMING_QUIET_S = 0.5
PRIMING_MAX_S = 5.0
QOS_LATCHED_SUB = topics.latched_keep_all()
# deep enough for a stalled recorder to recover its backlog; transient local: a restarted recorder
# gets what it missed from the writer's history
QOS_STATE_PUB = topics.latched(topics.PUBLISH_DEPTH)

TOPIC_OUTLET = topics.OUTLET
TOPIC_FEED = topics.FEED
TOPIC_APPLIED = topics.APPLIED_SETPOINT
TOPIC_STATE = topics.NARX_STATE
TOPIC_DIAGNOSTICS = topics.DIAGNOSTICS


class EstimatorNode(Node):
    """See the module docstring. The release rule is :class:`sfc_estimator.gate.StateGate`'s; this
    node turns messages into its events and its releases into messages, and runs its wait."""

    def __init__(self, **kwargs):
        super().__init__("sfc_estimator", **kwargs)
        self.config = cfg = declare_config(self, EstimatorConfig, last=True)
        self.p_input_topic = cfg.applied_input_topic
        self.gate = StateGate(cfg)
        self.core = self.gate.core
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_state = None
        # a subscriber that (re)joins gets the latest state at once: after a stall longer than
        # the DDS lease (the MPC stopped for 30 s) the reader is matched anew and a volatile
        # reader would miss the state published meanwhile (the step the plant waits for)
        self.pub_state = self.create_publisher(
            NarxState, TOPIC_STATE, QOS_STATE_PUB,
            event_callbacks=PublisherEventCallbacks(matched=self._on_state_matched))
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, topics.diagnostics_qos())
        # producer authentication (docs/authority.md): the plant's samples are verified before use
        # (a refused one is counted and does nothing: as if it had not arrived), the state is signed
        plant = cfg.authority_plant_id
        inputs = {la.OUTLET: (TOPIC_OUTLET, plant), la.FEED: (TOPIC_FEED, plant)}
        if self.p_input_topic == TOPIC_APPLIED:
            inputs[la.APPLIED] = (TOPIC_APPLIED, plant)
        elif cfg.authority_keyring_file:
            raise ValueError(f"applied_input_topic {self.p_input_topic}: with authority_keyring_file the inputs "
                             f"must be the plant's signed {TOPIC_APPLIED}")
        self.auth = NodeAuth(self, cfg.authority_keyring_file, la.ESTIMATOR_ID, trusted=inputs)

        restarted = bool(os.environ.get(RESTART_ENV))

        self._input_subs = []

        def subscribe_inputs():
            # (the subscriptions verify: the callbacks see only what the plant signed)
            self._input_subs = [
                self.auth.subscribe(OutletMeasurement, TOPIC_OUTLET, self._on_outlet,
                                    QOS_OUTLET_PRIMING_SUB if restarted else QOS_OUTLET_SUB, kind=la.OUTLET),
                self.auth.subscribe(FlowSetpoint, self.p_input_topic, self._on_input, QOS_LATCHED_SUB,
                                    kind=la.APPLIED if la.APPLIED in inputs else None),
                self.auth.subscribe(FeedCondition, TOPIC_FEED, self._on_feed, QOS_LATCHED_SUB, kind=la.FEED)]

        # the inputs once the state's readers are matched (sfc_ros.readiness; at once by default)
        self._ready = WhenMatched(self, [(TOPIC_STATE, self.pub_state, cfg.startup_min_state_subscribers)],
                                  cfg.startup_match_timeout_s, subscribe_inputs, clock=self._steady)
        self._timer = self.create_timer(max(cfg.input_wait_timeout_s, 1e-3), self._on_wait_timeout,
                                        clock=self._steady)
        self._timer.cancel()
        # restarted by its supervisor: prime from the plant writers' history first (gate.py)
        self._priming_timer = None
        if restarted:
            self.gate.priming = True
            self._priming_started = self._steady.now().nanoseconds * 1e-9
            self._last_arrival = None
            self._matched_at = None
            self._priming_timer = self.create_timer(PRIMING_POLL_S, self._on_priming_tick, clock=self._steady)
        self.get_logger().info(f"estimator ready: lag {cfg.lag}, sample {cfg.sample_time_s:g} s, inputs "
                               f"from {self.p_input_topic}, psd smoothing "
                               f"{'off' if cfg.psd_smoothing_alpha == 0 else cfg.psd_smoothing_alpha}")

    @property
    def published(self) -> int:
        return self.gate.released

    # ------------------------------------------------------------- callbacks
    def _on_feed(self, msg: FeedCondition):
        self._arrived()
        self._handle(self.gate.on_feed(from_time_msg(msg.header.stamp), msg.w_cryst))

    def _on_input(self, msg: FlowSetpoint):
        self._arrived()
        self._handle(self.gate.on_input(msg.step, msg.q_pm_m3s, msg.q_air_m3s, msg.q_tm_m3s))

    def _on_outlet(self, msg: OutletMeasurement):
        self._arrived()
        self.auth.stamp_s = from_time_msg(msg.header.stamp)
        y = (msg.t_pm_k, msg.t_tm_k, msg.c_pm_kgkg, msg.d10_m, msg.d50_m, msg.d90_m)
        self._handle(self.gate.on_outlet(msg.step, from_time_msg(msg.header.stamp), y, msg.particle_count))

    def _on_priming_tick(self):
        """The history has come in (every input matched with its writer, then no sample for
        PRIMING_QUIET_S), or PRIMING_MAX_S passed: end the priming, release the newest step's state."""
        now = self._steady.now().nanoseconds * 1e-9
        matched = bool(self._input_subs) and all(s.get_publisher_count() > 0 for s in self._input_subs)
        if matched and self._matched_at is None:
            self._matched_at = now          # the last writer's history comes after its match
        quiet = (matched and self._last_arrival is not None
                 and now - max(self._last_arrival, self._matched_at) >= PRIMING_QUIET_S)
        if not (quiet or now - self._priming_started >= PRIMING_MAX_S):
            return
        self._priming_timer.cancel()
        out = self.gate.end_priming()
        self.get_logger().info(
            f"primed from the plant's history: {self.gate.primed} outlet samples in "
            f"{now - self._priming_started:.2f} s, newest step {self.core.newest_step}")
        self._handle(out)

    def _arrived(self) -> None:
        if self.gate.priming:
            self._last_arrival = self._steady.now().nanoseconds * 1e-9

    def _on_wait_timeout(self):
        self._timer.cancel()
        self._handle(self.gate.on_wait_timeout())

    def _on_state_matched(self, info) -> None:
        if info.current_count_change > 0 and self._last_state is not None:
            self.pub_state.publish(self._last_state)

    # ---------------------------------------------------------------- output
    def _handle(self, out) -> None:
        for text in out.warnings:
            self.get_logger().warn(text)
        if out.states:
            self._timer.cancel()
        for rel in out.states:
            self._publish_state(rel.state, rel.reason)
        if out.wait:
            self._timer.reset()

    def _publish_state(self, st, reason: str):
        m = NarxState()
        m.header.stamp = to_time_msg(st.t_s)
        m.header.frame_id = "sfc_outlet"
        m.step = int(st.step)
        m.lag = int(st.lag)
        m.output_names = list(OUTPUT_NAMES)
        m.input_names = list(INPUT_NAMES)
        m.y_history = st.y_history.reshape(-1).tolist()
        m.u_history = st.u_history.reshape(-1).tolist()
        m.w_cryst = float(st.w_cryst)
        m.valid = bool(st.valid)
        m.reason = reason
        self.pub_state.publish(self.auth.sign(la.NARX_STATE, m))
        self._last_state = m
        self._publish_diag(st.valid, reason, st.step)

    def _publish_diag(self, valid: bool, reason: str, step: int):
        s = DiagnosticStatus(name="sfc_estimator: narx", hardware_id="sfc_estimator",
                             level=DiagnosticStatus.OK if valid else DiagnosticStatus.WARN,
                             message="valid" if valid else reason)
        c = self.core.counts
        s.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("step", step), ("published", self.published), ("accepted", c["accepted"]),
            ("rejected", c["rejected"]), ("ignored", c["ignored"]), ("gaps", c["gaps"]),
            ("restarts", c["restarts"]))]
        da = DiagnosticArray()
        da.header.stamp = to_time_msg(self.core.newest_t_s or 0.0)
        da.status = [s]
        self.pub_diag.publish(da)


def main(args=None):
    from rclpy.exceptions import ParameterException

    # ParameterException: a value outside a descriptor's range or of the wrong type (rclpy's check)
    return run_node(EstimatorNode, "sfc_estimator", args, hard_exit=True,
                    config_errors=(ValueError, TypeError, ParameterException))


if __name__ == "__main__":
    sys.exit(main())
