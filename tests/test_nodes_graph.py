"""Topic-level tests: the real plant / estimator / responder nodes as separate processes (started
through sfc_ros.launcher), observed (and driven) by an in-process test node, each test on its own
ROS_DOMAIN_ID (the ros_domain fixture)."""
from __future__ import annotations

import math
import os
import time
from collections import defaultdict

import numpy as np
import pytest
from support.nodes import stop_clean

from sfc_ros.launcher import Graph, allocate_domain, release_domain

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)

pytestmark = pytest.mark.ros

ML = 1e-6 / 60.0
NOM = (20 * ML, 20 * ML, 600 * ML)   # q_pm, q_air, q_tm
SEED = 11


# ----------------------------------------------------------------------------- helpers
@pytest.fixture
def graph(ros_domain, tmp_path):
    """The node processes of one test on its private domain (stopped at the end)."""
    with Graph(ros_domain, str(tmp_path / "logs")) as g:
        yield g


def plant(graph, **params):
    base = dict(seed=SEED, lockstep_timeout_s=2.0, startup_min_outlet_subscribers=1,
                startup_settle_s=0.3, exit_linger_s=0.3)
    base.update(params)
    return graph.start("plant", "sfc_plant", "plant_node", base)


def estimator(graph, **params):
    return graph.start("estimator", "sfc_estimator", "estimator_node", dict(use_sim_time=True, **params))


def responder(graph, **params):
    return graph.start("responder", "sfc_testing", "responder", params)


class Probe:
    """An in-process test node on a private context and domain."""

    def __init__(self, domain, use_sim_time=False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(
            "sfc_test_probe", context=self.ctx,
            parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.msgs = defaultdict(list)
        self.subs = {}

    def record(self, topic, msg_type, qos, cb=None):
        def on_msg(m, topic=topic):
            self.msgs[topic].append(m)
            if cb is not None:
                cb(m)
        self.subs[topic] = self.node.create_subscription(msg_type, topic, on_msg, qos)

    def wait_publishers(self, topic, n=1, timeout=15.0):
        """Spin until the recording subscription of ``topic`` is matched with n publishers."""
        sub = self.subs[topic]
        self.spin_until(lambda: sub.get_publisher_count() >= n, timeout,
                        f"{n} publishers on {topic}")

    def spin_until(self, pred, timeout, what="condition"):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)
            if pred():
                return
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)

    def close(self):
        self.ex.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def qos(depth=100, latched=False):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


def t_of(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def y_of(m):
    return np.array([m.t_pm_k, m.t_tm_k, m.c_pm_kgkg, m.d10_m, m.d50_m, m.d90_m])


def diag_values(probe, name):
    """[(message, {key: value})] of every /diagnostics status with this name, in order."""
    out = []
    for arr in probe.msgs["/diagnostics"]:
        for st in arr.status:
            if st.name == name:
                out.append((st.message, {kv.key: kv.value for kv in st.values}))
    return out


def standard_probe(domain, use_sim_time=False):
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock

    from sfc_interfaces.msg import FeedCondition, FlowSetpoint, ParticleSizeDistribution

    pr = Probe(domain, use_sim_time=use_sim_time)
    pr.record("/clock", Clock, qos(1000))
    pr.record("/sfc/plant/psd", ParticleSizeDistribution, qos())
    pr.record("/sfc/plant/feed", FeedCondition, qos(100, latched=True))
    pr.record("/sfc/plant/applied_setpoint", FlowSetpoint, qos(100, latched=True))
    pr.record("/diagnostics", DiagnosticArray, qos(1000))
    return pr


def setpoint(step, stamp, q=NOM, source="mpc"):
    from sfc_interfaces.msg import FlowSetpoint

    sp = FlowSetpoint()
    sp.header.stamp = stamp
    sp.step = int(step)
    sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s = (float(v) for v in q)
    sp.source = source
    return sp


@pytest.fixture(scope="module")
def steady_file(steady_states):
    """A steady state at the nominal inputs, saved once (the plant loads it: fast start)."""
    return steady_states(SEED)


def reference(steady_file, flows_seq, w_of_step=lambda k: 0.01):
    """The core simulator's outlets y_0..y_n for the given applied flows u_0..u_{n-1}."""
    from sfc_plant.sim import PlantInputs, Simulator

    sim = Simulator.load_state(steady_file)
    outs = [sim.outlet()]
    for k, q in enumerate(flows_seq):
        outs.append(sim.advance(PlantInputs(q[0], q[1], q[2], w_of_step(k)), 50.0))
    return outs


# ------------------------------------------------------------------------------- tests
def test_plant_alone_clock_outlets_match_simulator_and_misses(ros_available, graph, steady_file):
    """Started alone (lockstep, nobody answers): /clock advances, outlet stamps follow the sample
    time, outputs equal the core simulator's, each step is a miss reported on /diagnostics."""
    from sfc_interfaces.msg import OutletMeasurement

    n = 5
    pr = standard_probe(graph.domain_id, use_sim_time=True)
    pr.record("/sfc/plant/outlet", OutletMeasurement, qos())
    # use_sim_time:=true as a launch file may pass it to every node: the plant owns /clock and
    # must ignore it (it says so)
    p = plant(graph, initial_state=steady_file, lockstep_timeout_s=0.25, max_steps=n,
              use_sim_time=True)
    try:
        pr.spin_until(lambda: not p.alive(), 20.0, "the plant to exit after max_steps")
        pr.spin_for(0.2)
    finally:
        outs = pr.msgs["/sfc/plant/outlet"]
        clocks = [t_of(c.clock) for c in pr.msgs["/clock"]]
        sim_now = pr.node.get_clock().now().nanoseconds * 1e-9
        pr.close()
    text = stop_clean(p)
    assert "max_steps=5 reached" in text
    assert "use_sim_time=true ignored" in text
    assert [m.step for m in outs] == list(range(n + 1))
    ref = reference(steady_file, [NOM] * n)
    t0 = ref[0].t_s
    for k, m in enumerate(outs):
        assert t_of(m.header.stamp) == pytest.approx(t0 + 50.0 * k, abs=1e-6)
        np.testing.assert_array_equal(y_of(m), ref[k].y())
        assert m.particle_count == ref[k].particle_count
    # clock: monotone, reaches every sample time, and the probe's sim-time clock follows it
    assert clocks == sorted(clocks) and clocks[-1] == pytest.approx(t0 + 50.0 * n)
    assert sim_now == pytest.approx(t0 + 50.0 * n, abs=1e-6)
    psd = pr.msgs["/sfc/plant/psd"]
    assert [m.step for m in psd] == list(range(n + 1))
    np.testing.assert_array_equal(np.asarray(psd[-1].counts), ref[-1].psd_counts)
    assert list(psd[-1].bin_edges_m) == pytest.approx(list(ref[-1].psd_edges_m))
    feeds = pr.msgs["/sfc/plant/feed"]
    assert feeds and all(f.w_cryst == 0.01 and f.c_in_kgkg == 0.19 for f in feeds)
    # every step missed, held at the initial flows, counted on /diagnostics
    plant_diag = diag_values(pr, "sfc_plant: plant")
    assert plant_diag[-1][1]["misses"] == str(n)
    assert sum("missed step" in msg for msg, _ in plant_diag) == n
    applied = pr.msgs["/sfc/plant/applied_setpoint"]
    assert [a.step for a in applied] == list(range(n))
    assert all((a.q_pm_m3s, a.q_air_m3s, a.q_tm_m3s) == NOM for a in applied)
    # marked held, with the source of the held setpoint (the initial flows: manual)
    assert all(a.held and a.source == "manual" for a in applied)


def test_setpoints_move_the_outlet_the_right_way(ros_available, graph, steady_file):
    """A test node answering each outlet raises Q_TM from 600 to 1000 mL/min at step 2: the
    tempering medium loses less heat to the environment per kg, so both outlet temperatures rise
    (the inlets are at 323.15 K, the environment at 293.15 K); the outlets equal the core
    simulator's under the same inputs, and the plant reports the applied setpoints."""
    from sfc_interfaces.msg import OutletMeasurement

    n, k_change = 10, 2
    high = (NOM[0], NOM[1], 1000 * ML)
    pr = standard_probe(graph.domain_id)
    pub = pr.node.create_publisher(type(setpoint(0, None)), "/sfc/setpoint", qos(10, latched=True))

    def answer(m):
        pub.publish(setpoint(m.step, m.header.stamp, high if m.step >= k_change else NOM))

    pr.record("/sfc/plant/outlet", OutletMeasurement, qos(), cb=answer)
    p = plant(graph, initial_state=steady_file, max_steps=n, startup_min_setpoint_publishers=1)
    try:
        pr.spin_until(lambda: not p.alive(), 20.0, "the plant to finish")
        pr.spin_for(0.2)
    finally:
        pr.close()
    stop_clean(p)
    outs = pr.msgs["/sfc/plant/outlet"]
    assert [m.step for m in outs] == list(range(n + 1))
    flows = [high if k >= k_change else NOM for k in range(n)]
    ref = reference(steady_file, flows)
    for k, m in enumerate(outs):
        np.testing.assert_array_equal(y_of(m), ref[k].y())
    y = np.array([y_of(m) for m in outs])
    assert np.all(np.abs(y[: k_change + 1, :2] - y[0, :2]) < 0.05)      # steady before
    assert y[-1, 0] > y[k_change, 0] + 1.0 and y[-1, 1] > y[k_change, 1] + 1.0
    applied = pr.msgs["/sfc/plant/applied_setpoint"]
    assert [(a.step, a.q_tm_m3s, a.source, a.held) for a in applied] == [
        (k, f[2], "mpc", False) for k, f in enumerate(flows)]
    plant_diag = diag_values(pr, "sfc_plant: plant")
    assert plant_diag[-1][1]["misses"] == "0" and plant_diag[-1][1]["refused_setpoints"] == "0"


def _run_closed_loop(domain, log_dir, n, seed):
    """plant (from 'steady', with seeded noise; the noise std a float list, one value an integer
    literal) + the instant responder process; returns the outlets and the plant's final
    diagnostics."""
    from sfc_interfaces.msg import OutletMeasurement

    pr = standard_probe(domain)
    pr.record("/sfc/plant/outlet", OutletMeasurement, qos(1000))
    with Graph(domain, str(log_dir)) as graph:
        r = responder(graph, trigger="outlet", q_tm_m3s=700 * ML, source="mpc")
        p = plant(graph, seed=seed, initial_state="steady", max_steps=n,
                  startup_min_outlet_subscribers=2, startup_min_setpoint_publishers=1,
                  measurement_noise_std=[0.05, 0.05, 1e-4, 2e-6, 2e-6, 0],
                  lockstep_timeout_s=5.0)
        try:
            pr.spin_until(lambda: not p.alive(), 60.0, "the plant to finish")
            pr.spin_for(0.2)
        finally:
            pr.close()
        stop_clean(p)
        stop_clean(r)
    return pr.msgs["/sfc/plant/outlet"], diag_values(pr, "sfc_plant: plant")[-1][1]


def test_lockstep_with_instant_responder_no_miss_and_deterministic(ros_available, ros_domain, tmp_path):
    n = 25
    other = allocate_domain()          # the second run on a fresh domain (nothing latched left)
    try:
        runs = [_run_closed_loop(d, tmp_path / f"logs{i}", n, seed=5)
                for i, d in enumerate((ros_domain, other))]
    finally:
        release_domain(other)
    for outs, diag in runs:
        assert [m.step for m in outs] == list(range(n + 1))
        assert diag["misses"] == "0" and diag["refused_setpoints"] == "0"
        assert diag["accepted_setpoints"] == str(n)
    (a, _), (b, _) = runs
    ya = np.array([y_of(m) for m in a])
    yb = np.array([y_of(m) for m in b])
    np.testing.assert_array_equal(ya, yb)
    assert [t_of(m.header.stamp) for m in a] == [t_of(m.header.stamp) for m in b]
    # the responder's 700 mL/min was applied: T_TM rises above its start value
    assert ya[-1, 1] > ya[0, 1] + 0.3


def test_bad_setpoints_refused_and_reported_plant_keeps_running(ros_available, graph, steady_file):
    from builtin_interfaces.msg import Time

    from sfc_interfaces.msg import OutletMeasurement

    nan, inf = math.nan, math.inf
    pr = standard_probe(graph.domain_id)
    pub = pr.node.create_publisher(type(setpoint(0, None)), "/sfc/setpoint", qos(100, latched=True))
    good = (25 * ML, 15 * ML, 400 * ML)

    def bad_then_good(m):
        k, st = m.step, m.header.stamp
        t = t_of(st)
        if k == 1:
            later = Time(sec=int(t) + 50, nanosec=0)
            earlier = Time(sec=int(t) - 50, nanosec=0)
            for sp in (setpoint(k, st, (nan, NOM[1], NOM[2])),
                       setpoint(k, st, (NOM[0], inf, NOM[2])),
                       setpoint(k, st, (NOM[0], NOM[1], -1e-6)),
                       setpoint(k, st, (60 * ML, NOM[1], NOM[2])),
                       setpoint(k, st, (NOM[0], NOM[1], 1500 * ML)),
                       setpoint(k - 1, st),
                       setpoint(k + 1, st),
                       setpoint(k, later),
                       setpoint(k, earlier),
                       setpoint(k, st, source="hacker")):
                pub.publish(sp)
        if k != 3:           # step 3 gets no answer: a miss holding the last valid setpoint
            pub.publish(setpoint(k, st, good if k >= 1 else NOM))

    pr.record("/sfc/plant/outlet", OutletMeasurement, qos(), cb=bad_then_good)
    p = plant(graph, initial_state=steady_file, max_steps=5, lockstep_timeout_s=0.5,
              startup_min_setpoint_publishers=1)
    try:
        pr.spin_until(lambda: not p.alive(), 20.0, "the plant to finish")
        pr.spin_for(0.2)
    finally:
        pr.close()
    text = stop_clean(p)
    assert [m.step for m in pr.msgs["/sfc/plant/outlet"]] == list(range(6))
    # refusals are counted per reason and reported once per period (not one message each)
    reports = [kv for _, kv in diag_values(pr, "sfc_plant: command authority")]
    counts = defaultdict(int)
    last = {}
    for kv in reports:
        for key, value in kv.items():
            if key.startswith("window."):
                counts[key[7:]] += int(value)
                last[key[7:]] = kv["last." + key[7:]]
    assert dict(counts) == {"invalid_flows": 5, "stale_step": 1, "future_step": 1, "future_stamp": 1,
                            "stale_stamp": 1, "unknown_source": 1}, dict(counts)
    assert "(1500 mL/min) outside the operating window" in last["invalid_flows"]   # the last of them
    for cat, frag in (("stale_step", "stale: answers step 0"), ("future_step", "future step 2"),
                      ("future_stamp", "future stamp"), ("stale_stamp", "stale stamp"),
                      ("unknown_source", "unknown source 'hacker'")):
        assert frag in last[cat], (cat, last[cat])
    assert reports[-1]["command_authority"] == "off (development)"
    assert "refused 10 setpoints in the last" in text and "invalid_flows 5" in text   # logged once
    assert "command authority OFF" in text
    assert not diag_values(pr, "sfc_plant: setpoint")          # no message per refusal
    applied = pr.msgs["/sfc/plant/applied_setpoint"]
    assert [a.step for a in applied] == list(range(5))
    assert (applied[0].q_pm_m3s, applied[0].q_air_m3s, applied[0].q_tm_m3s) == NOM
    for a in applied[1:]:
        assert (a.q_pm_m3s, a.q_air_m3s, a.q_tm_m3s) == good  # incl. step 3, the held miss
    assert [a.held for a in applied] == [False, False, False, True, False]
    final = diag_values(pr, "sfc_plant: plant")[-1][1]
    assert final["refused_setpoints"] == "10" and final["misses"] == "1"


def test_realtime_mode_free_runs(ros_available, graph, steady_file):
    """Realtime mode: the plant advances on its own, publishing samples in order, sample stamps
    50 s apart, /clock interpolated between them, applying the latest setpoint. The speed it
    achieves is only required to be a real, positive ratio of sim to wall time (the figure itself
    is the benchmark's realtime_factor_achieved, sfc_bench.graph)."""
    from sfc_interfaces.msg import OutletMeasurement

    pr = standard_probe(graph.domain_id)
    pub = pr.node.create_publisher(type(setpoint(0, None)), "/sfc/setpoint", qos(10, latched=True))
    high = (NOM[0], NOM[1], 900 * ML)
    pr.record("/sfc/plant/outlet", OutletMeasurement, qos(1000),
              cb=lambda m: (arrivals.append(time.monotonic()),
                            pub.publish(setpoint(m.step, m.header.stamp, high, "manual"))))
    arrivals = []
    p = plant(graph, initial_state=steady_file, mode="realtime", real_time_factor=1000,
              startup_min_setpoint_publishers=1, realtime_clock_period_s=0.01)
    try:
        pr.spin_until(lambda: len(pr.msgs["/sfc/plant/outlet"]) >= 16, 30.0, "16 outlets")
        pr.spin_for(0.5)
        # the /clock samples so far; then the outlets a while longer: a clock sample can be taken
        # before the outlet published ahead of it (two readers), so every outlet that precedes a
        # clock checked below must be in (seen at load 7: clock 2390.97 s, outlet 2390 s not yet)
        n_clock = len(pr.msgs["/clock"])
        pr.spin_for(2.0)
    finally:
        pr.close()
    stop_clean(p)
    outs = pr.msgs["/sfc/plant/outlet"]
    steps = [m.step for m in outs]
    assert len(steps) >= 16 and steps == list(range(len(steps)))
    stamps = np.array([t_of(m.header.stamp) for m in outs])
    np.testing.assert_allclose(np.diff(stamps), 50.0, atol=1e-6)
    # sim time advanced while wall time passed: the achieved factor is a finite, positive number
    factor = (stamps[-1] - stamps[0]) / (arrivals[-1] - arrivals[0])
    assert math.isfinite(factor) and factor > 0, factor
    # /clock: monotone, also between the samples (interpolated), never ahead of the next sample
    clocks = np.array([t_of(c.clock) for c in pr.msgs["/clock"][:n_clock]])
    assert np.all(np.diff(clocks) >= 0)
    between = clocks[~np.isin(np.round(clocks, 6), np.round(stamps, 6))]
    assert between.size > 0 and clocks.max() <= stamps.max() + 50.0 + 1e-6
    applied = pr.msgs["/sfc/plant/applied_setpoint"]
    assert applied[-1].q_tm_m3s == high[2] and applied[-1].source == "manual"


def test_estimator_state_matches_recorded_topics(ros_available, graph, steady_file):
    """plant + estimator processes, the test node answers every outlet with varying flows; a feed
    change (w_cryst 0.01 -> 0.001 after 150 s) lies inside the history. Every NarxState equals the
    history assembled by hand from the recorded outlet, applied-setpoint and feed topics."""
    from sfc_interfaces.msg import NarxState, OutletMeasurement

    n = 12
    pr = standard_probe(graph.domain_id)
    pub = pr.node.create_publisher(type(setpoint(0, None)), "/sfc/setpoint", qos(10, latched=True))

    def flows(k):
        return (20 * ML + k * 0.5 * ML, 20 * ML - k * 0.25 * ML, 600 * ML + 10 * k * ML)

    pr.record("/sfc/plant/outlet", OutletMeasurement, qos(),
              cb=lambda m: pub.publish(setpoint(m.step, m.header.stamp, flows(m.step))))
    pr.record("/sfc/estimator/narx_state", NarxState, qos())
    # what is checked is the state's assembly, not the wait: a budget no load can exhaust
    e = estimator(graph, input_wait_timeout_s=60.0)
    try:
        pr.wait_publishers("/sfc/estimator/narx_state")
        # an integer in a float list ([150]) reaches the plant as a number, as from a YAML file
        p = plant(graph, initial_state=steady_file, max_steps=n,
                  startup_min_outlet_subscribers=2, startup_min_setpoint_publishers=1,
                  feed_schedule_times_s=[150], feed_schedule_w_cryst=[0.001])
        pr.spin_until(lambda: len(pr.msgs["/sfc/estimator/narx_state"]) >= n + 1, 30.0,
                      f"{n + 1} NARX states")
        pr.spin_for(0.2)
    finally:
        pr.close()
    stop_clean(p)
    stop_clean(e)
    outs = {m.step: m for m in pr.msgs["/sfc/plant/outlet"]}
    applied = {a.step: a for a in pr.msgs["/sfc/plant/applied_setpoint"]}
    feeds = sorted((t_of(f.header.stamp), f.w_cryst) for f in pr.msgs["/sfc/plant/feed"])

    def w_at(t):
        return [w for ft, w in feeds if ft <= t + 1e-6][-1]

    states = pr.msgs["/sfc/estimator/narx_state"]
    assert [s.step for s in states] == list(range(n + 1))
    t0 = t_of(outs[0].header.stamp)
    assert w_at(t0 + 100.0) == 0.01 and w_at(t0 + 150.0) == 0.001
    for s in states:
        k = s.step
        assert s.lag == 4 and t_of(s.header.stamp) == t_of(outs[k].header.stamp)
        assert list(s.output_names) == ["t_pm_k", "t_tm_k", "c_pm_kgkg", "d10_m", "d50_m", "d90_m"]
        assert list(s.input_names) == ["q_pm_m3s", "q_tm_m3s", "q_air_m3s", "w_cryst"]
        assert s.w_cryst == w_at(t_of(outs[k].header.stamp))
        if k < 4:
            assert not s.valid and "history not full" in s.reason
            continue
        assert s.valid, s.reason
        assert s.reason == ""
        y_hand = np.concatenate([y_of(outs[k - i]) for i in range(4)])
        u_hand = np.concatenate([
            [applied[j].q_pm_m3s, applied[j].q_tm_m3s, applied[j].q_air_m3s,
             w_at(t_of(applied[j].header.stamp))] for j in range(k - 1, k - 5, -1)])
        np.testing.assert_array_equal(np.asarray(s.y_history), y_hand)
        np.testing.assert_array_equal(np.asarray(s.u_history), u_hand)
        # and the applied inputs are what the test node asked for
        assert applied[k - 1].q_tm_m3s == flows(k - 1)[2]
    # state 4: u_3 already has the new feed (change at step 3), u_2 the old one
    assert states[4].u_history[3] == 0.001 and states[4].u_history[7] == 0.01


def test_estimator_invalid_measurement_not_valid_with_reason(ros_available, graph):
    """The estimator alone, fed by the test node acting as the plant: a NaN d90 at step 6 makes
    state 6 not valid with the reason, the history refills by step 10; a duplicate is ignored."""
    from sfc_interfaces.msg import FeedCondition, FlowSetpoint, NarxState, OutletMeasurement

    pr = Probe(graph.domain_id)
    states = []
    pr.record("/sfc/estimator/narx_state", NarxState, qos(), cb=states.append)
    p_out = pr.node.create_publisher(OutletMeasurement, "/sfc/plant/outlet", qos(100))
    p_app = pr.node.create_publisher(FlowSetpoint, "/sfc/plant/applied_setpoint",
                                     qos(100, latched=True))
    p_feed = pr.node.create_publisher(FeedCondition, "/sfc/plant/feed", qos(1, latched=True))
    e = estimator(graph, input_wait_timeout_s=0.3)
    from builtin_interfaces.msg import Time

    def stamp(k):
        return Time(sec=1000 + 50 * k)

    def publish_step(k, d90=4.5e-4, applied=True):
        f = FeedCondition(w_cryst=0.01, c_in_kgkg=0.19, t_pm_in_k=323.15, t_tm_in_k=323.15)
        f.header.stamp = stamp(k)
        p_feed.publish(f)
        m = OutletMeasurement(step=k, t_pm_k=316.0 + 0.01 * k, t_tm_k=315.9, c_pm_kgkg=0.178,
                              d10_m=1.7e-4, d50_m=3.1e-4, d90_m=d90, particle_count=40)
        m.header.stamp = stamp(k)
        p_out.publish(m)
        if applied:
            p_app.publish(setpoint(k, stamp(k)))

    try:
        pr.spin_until(lambda: p_out.get_subscription_count() >= 1
                      and p_feed.get_subscription_count() >= 1, 15.0, "the estimator")
        pr.wait_publishers("/sfc/estimator/narx_state")
        pr.spin_for(0.3)
        for k in range(11):
            publish_step(k, d90=math.nan if k == 6 else 4.5e-4)
            pr.spin_until(lambda k=k: states and states[-1].step == k, 5.0, f"state {k}")
            if k == 8:
                dup = OutletMeasurement(step=8, t_pm_k=316.0, t_tm_k=315.9, c_pm_kgkg=0.178,
                                        d10_m=1.7e-4, d50_m=3.1e-4, d90_m=4.5e-4,
                                        particle_count=40)
                dup.header.stamp = stamp(8)
                p_out.publish(dup)
                pr.spin_for(0.3)
        # step 11's applied input never comes: state 12 waits input_wait_timeout_s, then goes out
        # not valid, saying why
        publish_step(11, applied=False)
        pr.spin_until(lambda: states and states[-1].step == 11, 5.0, "state 11")
        w0 = time.monotonic()
        publish_step(12)
        pr.spin_until(lambda: states and states[-1].step == 12, 5.0, "state 12")
        waited = time.monotonic() - w0
    finally:
        pr.close()
    stop_clean(e)
    by_step = defaultdict(list)
    for s in states:
        by_step[s.step].append(s)
    assert sorted(by_step) == list(range(13)) and all(len(v) == 1 for v in by_step.values())
    valid = {k: v[0].valid for k, v in by_step.items()}
    assert valid == {k: k in (4, 5, 10, 11) for k in range(13)}
    s12 = by_step[12][0]
    assert "applied inputs (or feed) unknown for steps 11" in s12.reason
    assert "published after waiting 0.3 s" in s12.reason and waited >= 0.25   # it did wait
    assert np.all(np.isfinite(s12.y_history)) and np.isnan(s12.u_history[:4]).all()
    s6 = by_step[6][0]
    assert "measurement step 6 rejected: non-finite d90_m=nan" in s6.reason
    for k in (7, 8, 9):
        assert "history not full" in by_step[k][0].reason
