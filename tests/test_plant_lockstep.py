"""The plant node's state machine (sfc_plant.lockstep.PlantLoop) without processes: a real
simulator, a fake wall clock, events in, actions out. Startup gating, lockstep answers, timeouts
and misses, the held setpoint, late / early / wrong answers, max_steps and the exit linger, and the
realtime mode's setpoint ageing and /clock interpolation."""
import math
import os

import numpy as np
import pytest

from sfc_contract.units import M3S_PER_ML_MIN as ML
from sfc_plant import lockstep as ls
from sfc_plant.config import PlantNodeConfig, build_runner
from sfc_plant.sim import PlantInputs, PlantParams, Simulator

SEED = 4
NOM = (20 * ML, 20 * ML, 600 * ML)
HIGH = (30 * ML, 15 * ML, 900 * ML)


class FakeClock:
    """Wall time that only moves when the test says so."""

    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t

    def advance(self, dt):
        self.t += dt


@pytest.fixture(scope="module")
def steady_file(steady_states):
    return steady_states(SEED)


def make_loop(steady_file, clock=None, **params):
    base = dict(initial_state=steady_file, seed=SEED, lockstep_timeout_s=2.0, startup_settle_s=0.0)
    base.update(params)
    cfg = PlantNodeConfig(**base)
    clock = clock or FakeClock()
    return ls.PlantLoop(cfg, build_runner(cfg), clock=clock), clock


def started(steady_file, **params):
    """A loop past startup (step 0 published); returns (loop, clock, startup actions)."""
    loop, clock = make_loop(steady_file, **params)
    acts = loop.on_startup_tick(0, 0)
    assert loop.phase == "running"
    return loop, clock, acts


def kinds(actions):
    return [type(a).__name__ for a in actions]


def startup_kinds(actions):
    """The actions of a startup tick but the /clock every tick publishes (checked once)."""
    return [k for k in kinds(actions) if k != "PublishClock"]


def sp(loop, q=NOM, step=None, stamp=None, source="mpc"):
    """A setpoint answering the plant's current step (unless told otherwise)."""
    r = loop.runner
    return ls.Setpoint(*q, source=source, step=r.step if step is None else step,
                       stamp_s=r.t_s if stamp is None else stamp)


def reference(steady_file, flows):
    """The simulator's outlets y_0..y_n for the applied flows u_0..u_{n-1}."""
    sim = Simulator.load_state(steady_file)
    outs = [sim.outlet()]
    for q in flows:
        outs.append(sim.advance(PlantInputs(q[0], q[1], q[2], 0.01), 50.0))
    return outs


def samples(actions):
    return [a for a in actions if isinstance(a, ls.PublishSample)]


def diag(action):
    return dict(action.diagnostics)


# ------------------------------------------------------------------------------------- startup
def test_startup_waits_for_the_graph_then_publishes_step_0(steady_file):
    loop, clock = make_loop(steady_file, startup_min_outlet_subscribers=2,
                            startup_min_setpoint_publishers=1, startup_settle_s=0.5)
    t0 = loop.runner.t_s
    first = loop.on_startup_tick(0, 0)
    assert first == [ls.PublishClock(t0)]                             # /clock at every tick
    clock.advance(5.0)
    assert loop.on_startup_tick(2, 0) == [ls.PublishClock(t0)]        # still one publisher short
    # a setpoint before step 0 answers nothing
    early = loop.on_setpoint(ls.Setpoint(*NOM, source="mpc", step=0, stamp_s=t0))
    assert kinds(early) == ["RefuseSetpoint"]
    assert early[0].reason == "plant not started yet (no sample published)" and loop.refused == 1
    assert early[0].category == "not_started" and loop.refusals == {"not_started": 1}
    assert startup_kinds(loop.on_startup_tick(2, 1)) == []            # ready: settling
    clock.advance(0.4)
    assert startup_kinds(loop.on_startup_tick(2, 1)) == [] and loop.phase == "startup"
    clock.advance(0.1)
    acts = [a for a in loop.on_startup_tick(2, 1) if not isinstance(a, ls.PublishClock)]
    assert kinds(acts) == ["PublishSample", "StartTimers", "Log"]      # "step 0 at t=..."
    s0 = acts[0]
    assert s0.step == 0 and s0.t_s == t0 and not s0.warn and s0.message == "step 0 ok"
    np.testing.assert_array_equal(s0.y, Simulator.load_state(steady_file).outlet().y())
    assert acts[1] == ls.StartTimers(timeout_s=2.0)
    assert loop.on_startup_tick(2, 1) == []                           # startup is over


def test_startup_gives_up_waiting_after_the_timeout(steady_file):
    loop, clock = make_loop(steady_file, startup_min_outlet_subscribers=1, startup_timeout_s=3.0)
    loop.on_startup_tick(0, 0)
    clock.advance(2.9)
    assert startup_kinds(loop.on_startup_tick(0, 0)) == []
    clock.advance(0.2)
    acts = [a for a in loop.on_startup_tick(0, 0) if not isinstance(a, ls.PublishClock)]
    assert kinds(acts) == ["Log", "PublishSample", "StartTimers", "Log"]   # gave up waiting; step 0
    assert acts[0].level == "warn" and "starting anyway" in acts[0].text
    assert "only 0 outlet subscribers" in acts[0].text


def test_startup_waits_for_the_named_subscribers_not_only_their_count(steady_file):
    # a foreign outlet subscriber (a ros2 topic echo, a rogue) makes the count; the recorder is not there
    loop, clock = make_loop(steady_file, startup_min_outlet_subscribers=2, startup_settle_s=0.5,
                            startup_timeout_s=10.0, startup_outlet_subscriber_nodes="sfc_estimator,sfc_recorder")
    missing = ["sfc_recorder on /sfc/plant/outlet"]
    loop.on_startup_tick(2, 0, 0, missing)
    clock.advance(5.0)
    assert startup_kinds(loop.on_startup_tick(2, 0, 0, missing)) == [] and loop.phase == "startup"
    assert startup_kinds(loop.on_startup_tick(3, 0, 0, [])) == []       # there now: settling
    clock.advance(0.5)
    acts = [a for a in loop.on_startup_tick(3, 0, 0, []) if not isinstance(a, ls.PublishClock)]
    assert kinds(acts) == ["PublishSample", "StartTimers", "Log"] and acts[0].step == 0


def test_startup_timeout_names_the_missing_subscriber(steady_file):
    loop, clock = make_loop(steady_file, startup_timeout_s=3.0, startup_outlet_subscriber_nodes="sfc_recorder")
    loop.on_startup_tick(5, 0, 0, ["sfc_recorder on /sfc/plant/outlet"])
    clock.advance(3.1)
    acts = [a for a in loop.on_startup_tick(5, 0, 0, ["sfc_recorder on /sfc/plant/outlet"])
            if not isinstance(a, ls.PublishClock)]
    assert kinds(acts) == ["Log", "PublishSample", "StartTimers", "Log"]
    assert "not yet subscribed: sfc_recorder on /sfc/plant/outlet" in acts[0].text


# ------------------------------------------------------------------------------------ lockstep
def test_answers_advance_at_once_and_equal_the_simulator(steady_file):
    loop, clock, _ = started(steady_file)
    flows = [NOM, HIGH, HIGH]
    outs = []
    for k, q in enumerate(flows):
        clock.advance(0.05)
        acts = loop.on_setpoint(sp(loop, q))
        assert kinds(acts) == ["PublishApplied", "PublishClock", "PublishSample", "RestartTimeout"]
        applied = acts[0]
        assert applied.step == k and (applied.flows.q_pm_m3s, applied.flows.q_air_m3s,
                                      applied.flows.q_tm_m3s) == q
        assert applied.flows.source == "mpc" and applied.flows.step == k
        outs.append(acts[2])
        assert loop.wait_started == clock.t
    ref = reference(steady_file, flows)
    for k, s in enumerate(outs, start=1):
        assert s.step == k and s.t_s == ref[k].t_s
        np.testing.assert_array_equal(s.y, ref[k].y())
        np.testing.assert_array_equal(s.psd_counts, ref[k].psd_counts)
        assert s.particle_count == ref[k].particle_count
    d = diag(outs[-1])
    assert d["accepted_setpoints"] == "3" and d["misses"] == "0" and d["refused_setpoints"] == "0"
    assert d["applied_q_tm_m3s"] == repr(HIGH[2]) and d["applied_answered_step"] == "2"


def test_timeout_is_a_miss_that_holds_the_last_valid_setpoint(steady_file):
    loop, clock, _ = started(steady_file, lockstep_timeout_s=2.0)
    assert loop.on_timeout() == []                     # the timer cannot fire early ...
    clock.advance(1.99)
    assert loop.on_timeout() == [] and loop.misses == 0  # ... nor before its time has passed
    clock.advance(0.01)
    acts = loop.on_timeout()                           # step 0: nobody answered
    assert kinds(acts) == ["Log", "PublishApplied", "PublishClock", "PublishSample", "RestartTimeout"]
    assert loop.misses == 1 and "missed step 0: no valid setpoint within 2 s" in acts[0].text
    assert acts[1].flows == loop.config.initial_flows   # held: the initial flows
    s1 = acts[3]
    assert s1.warn and s1.message.startswith("missed step 0") and diag(s1)["misses"] == "1"
    # step 1 answered, step 2 not: the held setpoint is the answer of step 1
    loop.on_setpoint(sp(loop, HIGH))
    clock.advance(2.0)
    acts = loop.on_timeout()
    assert loop.misses == 2 and acts[1].step == 2
    held = acts[1].flows
    assert (held.q_pm_m3s, held.q_air_m3s, held.q_tm_m3s) == HIGH
    assert held.source == "mpc" and held.step == 1     # which answer is held
    ref = reference(steady_file, [NOM, HIGH, HIGH])
    np.testing.assert_array_equal(samples(acts)[0].y, ref[3].y())


def test_late_early_and_wrong_answers_are_refused_and_the_wait_goes_on(steady_file):
    loop, clock, _ = started(steady_file)
    loop.on_setpoint(sp(loop))                         # step 0 answered: the plant waits for 1
    t1 = loop.runner.t_s
    wrong = {
        "late": sp(loop, step=0, stamp=t1 - 50.0),
        "future step": sp(loop, step=2),
        "future stamp": sp(loop, stamp=t1 + 50.0),
        "stale stamp": sp(loop, stamp=t1 - 50.0),
        "outside": sp(loop, q=(60 * ML, NOM[1], NOM[2])),
        "nan": sp(loop, q=(math.nan, NOM[1], NOM[2])),
        "source": sp(loop, source="hacker"),
    }
    expected = {"late": "stale: answers step 0, the plant waits for step 1", "future step": "future step 2",
                "future stamp": "future stamp", "stale stamp": "stale stamp",
                "outside": "outside the operating window", "nan": "q_pm_m3s is NaN",
                "source": "unknown source 'hacker'"}
    categories = {"late": "stale_step", "future step": "future_step", "future stamp": "future_stamp",
                  "stale stamp": "stale_stamp", "outside": "invalid_flows", "nan": "invalid_flows",
                  "source": "unknown_source"}
    for name, setpoint in wrong.items():
        clock.advance(0.1)
        acts = loop.on_setpoint(setpoint)
        assert kinds(acts) == ["RefuseSetpoint"], name          # counted, nothing published per refusal
        assert expected[name] in acts[0].reason, (name, acts[0].reason)
        assert acts[0].category == categories[name] and acts[0].setpoint is setpoint
    assert loop.refused == len(wrong) and loop.runner.step == 1 and loop.accepted == 1
    assert "hacker" in loop.last_refusal
    # the report of the period: counts per reason, the last one of each, what is kept
    report = loop.on_report_tick([])
    assert kinds(report) == ["Log", "PublishAuthority"]
    assert "refused 7 setpoints in the last 0.7 s" in report[0].text and report[0].throttled
    assert "keeping Q_PM=20 Q_air=20 Q_TM=600 mL/min" in report[0].text
    d = diag(report[1])
    assert d["window.invalid_flows"] == "2" and "q_pm_m3s is NaN" in d["last.invalid_flows"]
    assert d["window.stale_step"] == "1" and d["refused_in_window"] == "7" and d["command_authority"] != "on"
    assert report[1].level == "warn"          # authority off (development) and refusals: not an alarm
    # the wait did not restart with the refusals: the timeout of step 1 counts from its start
    clock.advance(2.0 - 0.1 * len(wrong))
    acts = loop.on_timeout()
    assert loop.misses == 1 and samples(acts)[0].step == 2
    assert diag(samples(acts)[0])["refused_setpoints"] == str(len(wrong))
    # a second answer for a step already answered is stale
    loop.on_setpoint(sp(loop))
    acts = loop.on_setpoint(sp(loop, step=2, stamp=loop.runner.t_s - 50.0))
    assert "stale: answers step 2, the plant waits for step 3" in acts[0].reason


def test_max_steps_finishes_then_lingers_then_exits(steady_file):
    loop, clock, _ = started(steady_file, max_steps=3, exit_linger_s=0.3)
    for _ in range(2):
        clock.advance(0.1)
        loop.on_setpoint(sp(loop))
    clock.advance(2.0)
    acts = loop.on_timeout()                           # the last step may be a miss, too
    assert kinds(acts)[-4:] == ["PublishSample", "Log", "PublishAuthority", "Finish"]  # the last report
    assert samples(acts)[0].step == 3 and acts[-1] == ls.Finish(linger_s=0.3)
    text = acts[-3].text
    assert "max_steps=3 reached" in text and "(misses 1, refused 0)" in text
    assert "throughput: 3 steps in 2.200 s wall" in text
    assert loop.phase == "done" and not loop.finished
    # nothing moves any more
    assert loop.on_setpoint(sp(loop)) == [] and loop.on_timeout() == [] and loop.runner.step == 3
    assert loop.on_linger_done() == [ls.Exit()] and loop.finished
    assert loop.on_linger_done() == []


def test_max_steps_zero_runs_on(steady_file):
    loop, clock, _ = started(steady_file, max_steps=0)
    for _ in range(4):
        acts = loop.on_setpoint(sp(loop))
        assert kinds(acts)[-1] == "RestartTimeout"
    assert loop.phase == "running" and loop.runner.step == 4


def test_actions_are_delivered_as_they_happen(steady_file):
    """on_action sees every action in order, and the applied setpoint before the plant advances."""
    seen = []
    cfg = PlantNodeConfig(initial_state=steady_file, seed=SEED, startup_settle_s=0.0)
    runner = build_runner(cfg)
    loop = ls.PlantLoop(cfg, runner, clock=FakeClock(),
                        on_action=lambda a: seen.append((a, runner.step)))
    returned = loop.on_startup_tick(0, 0) + loop.on_setpoint(sp(loop))
    assert [a for a, _ in seen] == returned
    applied = [(a, k) for a, k in seen if isinstance(a, ls.PublishApplied)]
    assert applied == [(applied[0][0], 0)]            # published while the runner was still at step 0


def test_outlet_problems_and_feed_changes_are_reported(steady_file, tmp_path):
    # an empty tube has no outlet crystals yet: step 0 goes out as is, with a warning
    fresh = tmp_path / "fresh.npz"
    Simulator(PlantParams(), seed=SEED).save_state(str(fresh))
    loop, clock = make_loop(str(fresh))
    s0 = samples(loop.on_startup_tick(0, 0))[0]
    assert s0.warn and "outlet of step 0 has non-finite" in s0.message and "d90_m" in s0.message
    assert s0.particle_count == 0
    # a w_cryst change 100 s after step 0 is logged when step 2 goes out and carried by its feed
    loop, clock, acts = started(steady_file, feed_schedule_times_s=[100.0], feed_schedule_w_cryst=[0.001])
    assert samples(acts)[0].feed.w_cryst == 0.01
    loop.on_setpoint(sp(loop))
    acts = loop.on_setpoint(sp(loop))
    logs = [a.text for a in acts if isinstance(a, ls.Log)]
    assert logs == ["feed change at step 2 (t=%.0f s): w_cryst 0.01 -> 0.001" % loop.runner.t_s]
    assert samples(acts)[0].feed.w_cryst == 0.001


# ------------------------------------------------------------------------------------ realtime
def test_realtime_holds_or_applies_the_latest_valid_setpoint(steady_file):
    loop, clock, acts = started(steady_file, mode="realtime", real_time_factor=200.0,
                                realtime_clock_period_s=0.05, realtime_max_setpoint_age_steps=1)
    assert acts[-1] == ls.StartTimers(realtime_period_s=0.25, clock_period_s=0.05)
    assert loop.on_timeout() == []                     # no lockstep waiting in realtime mode
    clock.advance(0.25)
    acts = loop.on_realtime_tick()                     # nobody answered: held
    assert kinds(acts) == ["PublishApplied", "PublishClock", "PublishSample"]
    assert loop.held_steps == 1 and acts[0].flows == loop.config.initial_flows
    # an answer to the current step is applied at the next tick, not at once
    assert loop.on_setpoint(sp(loop, HIGH)) == [] and loop.runner.step == 1
    clock.advance(0.25)
    acts = loop.on_realtime_tick()
    assert acts[0].flows.q_tm_m3s == HIGH[2] and acts[0].flows.step == 1 and loop.held_steps == 1
    # one sample old is still usable, two are stale; older than the applied one is stale too
    k, t = loop.runner.step, loop.runner.t_s
    assert loop.on_setpoint(sp(loop, NOM, step=k - 1, stamp=t - 50.0)) == []
    refused = loop.on_setpoint(sp(loop, NOM, step=k - 2, stamp=t - 100.0))
    assert "stale: answers step 0, a setpoint for step 1 is applied" in refused[0].reason
    loop.last_accepted_step = -1                       # the age rule on its own
    refused = loop.on_setpoint(sp(loop, NOM, step=k - 2, stamp=t - 100.0))
    assert "more than 1 behind" in refused[0].reason
    assert "future step" in loop.on_setpoint(sp(loop, NOM, step=k + 1))[0].reason
    clock.advance(0.25)
    acts = loop.on_realtime_tick()
    assert acts[0].flows.step == k - 1 and acts[0].flows.q_tm_m3s == NOM[2]
    d = diag(samples(acts)[0])
    assert d["mode"] == "realtime" and d["held_steps"] == "1" and d["accepted_setpoints"] == "2"


def test_realtime_clock_interpolates_between_samples(steady_file):
    loop, clock, _ = started(steady_file, mode="realtime", real_time_factor=100.0)
    t0 = loop.runner.t_s
    assert loop.on_realtime_clock() == []              # no wall time passed: nothing new
    clock.advance(0.2)
    acts = loop.on_realtime_clock()
    assert kinds(acts) == ["PublishClock"] and acts[0].t_s == pytest.approx(t0 + 20.0)
    clock.advance(10.0)                                # far beyond the next sample time
    acts = loop.on_realtime_clock()
    assert t0 + 49.9 < acts[0].t_s < t0 + 50.0        # never reaches t_k+1 before the sample
    acts = loop.on_realtime_tick()                     # the sample itself is t_k+1
    clocks = [a.t_s for a in acts if isinstance(a, ls.PublishClock)]
    assert clocks == [t0 + 50.0]


def test_config_validates_every_value():
    assert PlantNodeConfig().lockstep and not PlantNodeConfig(mode="realtime").lockstep
    for bad, fragment in ((dict(mode="fast"), "mode: 'fast' is not one of lockstep, realtime"),
                          (dict(sample_time_s=1.0), "sample_time_s: 1.0 outside [5.0, 3600.0]"),
                          (dict(initial_q_pm_m3s=100 * ML), "initial_q_pm_m3s"),
                          (dict(measurement_noise_std=(-1.0,) + (0.0,) * 5), "below its minimum 0.0"),
                          (dict(seed=-1), "seed: -1 outside"),
                          (dict(lockstep_timeout_s=math.inf), "not finite")):
        with pytest.raises(ValueError, match="parameter") as ei:
            PlantNodeConfig(**bad)
        assert fragment in str(ei.value), str(ei.value)
    c = PlantNodeConfig(sample_time_s=100, feed_schedule_times_s=[1950], feed_schedule_w_cryst=[0.001])
    assert c.sample_time_s == 100.0 and isinstance(c.sample_time_s, float)
    assert c.feed_schedule_times_s == (1950.0,) and c.feed_schedule_w_cryst == (0.001,)


def test_the_core_imports_no_ros():
    import subprocess
    import sys

    code = ("import sys, sfc_plant.lockstep, sfc_plant.config, sfc_plant.plant_core, sfc_plant.sim; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rcl_interfaces', "
            "'sfc_ros', 'sfc_interfaces')); assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------------- command authority
KEY = bytes(range(32))
OPERATOR_KEY = bytes(range(100, 132))


@pytest.fixture
def key_files(tmp_path):
    """The deployment key and an operator key, as files (mode 0600)."""
    from sfc_contract.authority import create_key_file

    return create_key_file(str(tmp_path / "deploy.key")), create_key_file(str(tmp_path / "operator.key"))


def signed_sp(loop, signer, q=NOM, step=None, stamp=None, source="mpc"):
    """A setpoint answering the plant's current step, signed by ``signer`` (stamp in whole ns)."""
    r = loop.runner
    step = r.step if step is None else step
    stamp_ns = int(round((r.t_s if stamp is None else stamp) * 1e9))
    s = signer.sign(step, stamp_ns, q[0], q[1], q[2], source)
    return ls.Setpoint(*q, source=source, step=step, stamp_s=stamp_ns * 1e-9, controller_id=s.controller_id,
                       sequence=s.sequence, auth_tag=s.auth_tag, stamp_ns=stamp_ns)


def authority_loop(steady_file, key_files, **params):
    from sfc_contract.authority import Signer, load_key

    deploy, operator = key_files
    loop, clock, _ = started(steady_file, authority_key_file=deploy, **params)
    mpc = Signer(load_key(deploy), "sfc_mpc_node", first_sequence=1000)
    return loop, clock, mpc


def test_authority_applies_only_the_controllers_signed_setpoints(steady_file, key_files):
    from sfc_contract.authority import Signer

    loop, clock, mpc = authority_loop(steady_file, key_files)
    assert loop.verifier is not None and loop.commanding_id() == "sfc_mpc_node"
    acts = loop.on_setpoint(signed_sp(loop, mpc, HIGH))
    applied = acts[0]
    assert kinds(acts)[0] == "PublishApplied" and not applied.held
    assert applied.flows.q_tm_m3s == HIGH[2] and applied.flows.controller_id == "sfc_mpc_node"
    assert applied.flows.sequence == 1000 and loop.runner.step == 1
    r = loop.runner
    rogue_key = Signer(bytes(32), "sfc_mpc_node", first_sequence=5000)        # the wrong key
    stranger = Signer(KEY, "sfc_rogue", first_sequence=1)                      # an id without a key
    tampered = signed_sp(loop, mpc, NOM)
    tampered = ls.Setpoint(*HIGH, source="mpc", step=tampered.step, stamp_s=tampered.stamp_s,
                           controller_id=tampered.controller_id, sequence=tampered.sequence,
                           auth_tag=tampered.auth_tag, stamp_ns=tampered.stamp_ns)
    attempts = {
        "unsigned": sp(loop, HIGH),                               # a valid answer, no tag
        "faked": ls.Setpoint(*HIGH, source="mpc", step=r.step, stamp_s=r.t_s, controller_id="sfc_mpc_node",
                             sequence=10**19, auth_tag=bytes(range(32))),
        "wrong key": signed_sp(loop, rogue_key, HIGH),
        "stranger": signed_sp(loop, stranger, HIGH),
        "tampered": tampered,
        "manual": signed_sp(loop, mpc, HIGH, source="manual"),   # the controller may not claim manual
    }
    expected = {"unsigned": "unsigned", "faked": "bad_tag", "wrong key": "bad_tag",
                "stranger": "unknown_controller", "tampered": "bad_tag", "manual": "not_in_command"}
    for name, setpoint in attempts.items():
        acts = loop.on_setpoint(setpoint)
        assert kinds(acts) == ["RefuseSetpoint"] and acts[0].category == expected[name], (name, acts)
    assert loop.runner.step == 1 and loop.accepted == 1 and loop.refused == len(attempts)
    # the controller's answer still gets through after all of them
    acts = loop.on_setpoint(signed_sp(loop, mpc, NOM))
    assert kinds(acts)[0] == "PublishApplied" and loop.runner.step == 2
    d = diag(samples(acts)[0])
    assert d["command_authority"] == "on" and d["command_mode"] == "controller"
    assert d["refused_by_reason"] == "bad_tag=3 not_in_command=1 unknown_controller=1 unsigned=1"


def test_authority_refuses_replays_and_old_sequence_numbers(steady_file, key_files):
    from sfc_contract.authority import Signer

    loop, clock, mpc = authority_loop(steady_file, key_files, mode="realtime", real_time_factor=200.0)
    first = signed_sp(loop, mpc, HIGH)
    assert loop.on_setpoint(first) == [] and loop.pending is not None      # realtime: applied at the tick
    again = loop.on_setpoint(first)                                         # the same message again
    assert again[0].category == "replayed_sequence" and "not above the last accepted 1000" in again[0].reason
    # an authentic but older answer (a lower sequence number) for the current step
    old = Signer(loop.verifier.keys["sfc_mpc_node"], "sfc_mpc_node", first_sequence=999)
    assert loop.on_setpoint(signed_sp(loop, old, NOM))[0].category == "replayed_sequence"
    clock.advance(0.25)
    loop.on_realtime_tick()
    # recorded step-0 setpoint replayed at step 1: its tag covers step 0, it is old anyway
    assert loop.on_setpoint(first)[0].category == "replayed_sequence"
    # re-labelled for the current step: the tag no longer verifies
    k, t = loop.runner.step, loop.runner.t_s
    moved = ls.Setpoint(*HIGH, source="mpc", step=k, stamp_s=t, controller_id=first.controller_id,
                        sequence=first.sequence + 10, auth_tag=first.auth_tag, stamp_ns=int(round(t * 1e9)))
    assert loop.on_setpoint(moved)[0].category == "bad_tag"
    assert loop.on_setpoint(signed_sp(loop, mpc, NOM)) == [] and loop.accepted == 2


def test_oversized_fields_are_refused_without_copying_them(steady_file, key_files):
    loop, clock, mpc = authority_loop(steady_file, key_files)
    huge = "x" * 100_000
    r = loop.runner
    for setpoint in (ls.Setpoint(*NOM, source=huge, step=r.step, stamp_s=r.t_s),
                     ls.Setpoint(*NOM, source="mpc", step=r.step, stamp_s=r.t_s, controller_id=huge)):
        acts = loop.on_setpoint(setpoint)
        assert acts[0].category == "oversized_field" and "of 100000 characters" in acts[0].reason
    loop.on_unreadable(r.step, "source of 100001 bytes on the wire")
    assert loop.refusals == {"oversized_field": 3}
    clock.advance(1.0)
    report = loop.on_report_tick(["/sfc_mpc_node"])
    text = " ".join([report[0].text, report[1].message] + [v for _, v in report[1].diagnostics])
    assert "xxxxxxxxxx" not in text and len(report[0].text) <= ls.MAX_MESSAGE_CHARS
    assert report[1].level == "error"                                   # someone tried: the alarm
    assert all(len(v) <= ls.MAX_MESSAGE_CHARS for _, v in report[1].diagnostics)


def test_a_flood_is_counted_per_reason_and_reported_once_per_period(steady_file, key_files):
    """5000 rogue setpoints between two answers of the controller: nothing of them is applied or
    published one by one; the report names the rogue node and counts them by reason."""
    loop, clock, mpc = authority_loop(steady_file, key_files)
    r = loop.runner
    faked = ls.Setpoint(*HIGH, source="mpc", step=r.step, stamp_s=r.t_s, controller_id="sfc_mpc_node",
                        sequence=1, auth_tag=bytes(32))
    nan = ls.Setpoint(math.nan, math.nan, math.nan, source="mpc", step=r.step, stamp_s=r.t_s)
    for i in range(5000):
        acts = loop.on_setpoint(faked if i % 2 else nan)
        assert kinds(acts) == ["RefuseSetpoint"]
    acts = loop.on_setpoint(signed_sp(loop, mpc, NOM))
    assert kinds(acts)[0] == "PublishApplied" and acts[0].flows.controller_id == "sfc_mpc_node"
    clock.advance(1.0)
    report = loop.on_report_tick(["/sfc_mpc_node", "/sfc_rogue"])
    logs = [a for a in report if isinstance(a, ls.Log)]
    auth = [a for a in report if isinstance(a, ls.PublishAuthority)]
    assert len(auth) == 1 and len(logs) == 2 and all(a.throttled for a in logs)
    assert "unauthorized publisher(s) on /sfc/setpoint: /sfc_rogue" in logs[0].text
    assert "refused 5000 setpoints in the last 1.0 s (bad_tag 2500, unsigned 2500)" in logs[1].text
    a = auth[0]
    assert a.level == "error" and a.message.startswith("ALARM: not the controller on /sfc/setpoint: /sfc_rogue")
    d = dict(a.diagnostics)
    assert d["unauthorized_publishers"] == "/sfc_rogue" and d["window.bad_tag"] == "2500"
    assert d["refused_in_window"] == "5000" and d["accepted_setpoints"] == "1"
    # the next period: the rogue is gone, nothing refused: ok again (and no repeated log)
    clock.advance(1.0)
    report = loop.on_report_tick(["/sfc_mpc_node"])
    assert kinds(report) == ["PublishAuthority"] and report[0].level == "ok"
    assert dict(report[0].diagnostics)["refused_total"] == "5000"
    # two publishers with the controller's name: an alarm too
    assert loop.on_report_tick(["/sfc_mpc_node", "/other/sfc_mpc_node"])[-1].level == "error"
    # a fully qualified authority_controller compares the namespace
    assert ls.name_matches("/plant1/sfc_mpc_node", "sfc_mpc_node")
    assert not ls.name_matches("/plant1/sfc_mpc_node", "/sfc_mpc_node")


def test_manual_mode_is_an_explicit_logged_change_and_applies_only_the_operator(steady_file, key_files):
    from sfc_contract.authority import Signer, load_key

    deploy, operator_file = key_files
    loop, clock, mpc = authority_loop(steady_file, key_files, authority_operator_key_file=operator_file)
    operator = Signer(load_key(operator_file), "sfc_operator", first_sequence=1)
    # in controller mode the operator's manual setpoint is refused
    assert loop.on_setpoint(signed_sp(loop, operator, HIGH, source="manual"))[0].category == "not_in_command"
    acts = loop.set_command_mode("manual", "set through the parameter service at T by someone")
    log = acts[0]
    assert log.level == "warn" and "command_mode controller -> manual at plant step 0" in log.text
    assert "by someone" in log.text and "only the manual setpoints of 'sfc_operator' are applied" in log.text
    auth = [a for a in acts if isinstance(a, ls.PublishAuthority)][0]
    assert auth.level == "warn" and dict(auth.diagnostics)["command_mode"] == "manual"
    assert dict(auth.diagnostics)["mode_changes"] == "1"
    assert loop.set_command_mode("manual") == []                       # no change, nothing said
    with pytest.raises(ValueError):
        loop.set_command_mode("anyone")
    # now the MPC's answers are refused, the operator's applied (signed with the operator key)
    assert loop.on_setpoint(signed_sp(loop, mpc, NOM))[0].category == "not_in_command"
    assert loop.on_setpoint(signed_sp(loop, Signer(load_key(deploy), "sfc_operator"), HIGH,
                                      source="manual"))[0].category == "bad_tag"   # the wrong key
    assert loop.on_setpoint(signed_sp(loop, operator, HIGH, source="mpc"))[0].category == "not_in_command"
    acts = loop.on_setpoint(signed_sp(loop, operator, HIGH, source="manual"))
    assert acts[0].flows.source == "manual" and acts[0].flows.controller_id == "sfc_operator"
    # the operator publishing is fine in manual mode; anyone else is still an alarm
    assert loop.on_report_tick(["/sfc_mpc_node", "/sfc_operator"])[-1].level == "error"   # the bad tag
    assert loop.on_report_tick(["/sfc_mpc_node", "/sfc_operator"])[-1].level == "warn"    # manual mode
    assert loop.on_report_tick(["/sfc_operator", "/x"])[-1].level == "error"
    loop.set_command_mode("controller", "back")
    assert kinds(loop.on_setpoint(signed_sp(loop, mpc, NOM)))[0] == "PublishApplied"


def test_held_steps_are_marked_held_with_the_held_setpoints_source(steady_file):
    loop, clock, _ = started(steady_file, lockstep_timeout_s=2.0)
    loop.on_setpoint(sp(loop, HIGH, source="fallback"))
    clock.advance(2.0)
    acts = loop.on_timeout()
    applied = [a for a in acts if isinstance(a, ls.PublishApplied)][0]
    assert applied.held and applied.flows.source == "fallback" and applied.flows.step == 0
    assert "lockstep miss" in applied.hold_reason
    assert diag(samples(acts)[0])["hold_reason"].startswith("lockstep miss")
    acts = loop.on_setpoint(sp(loop, NOM))
    assert not acts[0].held and diag(samples(acts)[0])["hold_reason"] == ""
    rt, clock, _ = started(steady_file, mode="realtime", real_time_factor=200.0)
    clock.advance(0.25)
    held = rt.on_realtime_tick()[0]
    assert held.held and held.flows.source == "manual" and "realtime" in held.hold_reason


def test_authority_off_is_reported_and_manual_mode_still_applies_only_manual(steady_file):
    loop, clock, _ = started(steady_file)
    assert loop.verifier is None
    report = loop.on_report_tick(["/anyone"])
    assert report[-1].level == "error" and "authority OFF" in report[-1].message   # anyone publishing
    assert dict(report[-1].diagnostics)["command_authority"] == "off (development)"
    assert loop.on_report_tick([])[-1].level == "warn"                # off is never plain ok
    loop.set_command_mode("manual", "test")
    assert loop.on_setpoint(sp(loop, source="mpc"))[0].category == "not_in_command"
    assert kinds(loop.on_setpoint(sp(loop, source="manual")))[0] == "PublishApplied"


def test_authority_config_errors_name_the_parameter_or_file(steady_file, tmp_path, key_files):
    from sfc_contract.authority import KeyFileError
    from sfc_plant.config import build_verifier

    bad = tmp_path / "open.key"
    bad.write_text("ab" * 32)
    os.chmod(bad, 0o644)
    with pytest.raises(KeyFileError, match=f"{bad}: mode 0644"):
        make_loop(steady_file, authority_key_file=str(bad))
    with pytest.raises(ValueError, match="authority_controller and authority_operator must differ"):
        PlantNodeConfig(authority_controller="x", authority_operator="/ns/x")
    with pytest.raises(ValueError, match="command_mode"):
        PlantNodeConfig(command_mode="anyone")
    with pytest.raises(ValueError, match="authority_operator_key_file is set but authority_key_file"):
        build_verifier(PlantNodeConfig(authority_operator_key_file=key_files[1]))
    v = build_verifier(PlantNodeConfig(authority_key_file=key_files[0], authority_controller="/ns/ctl"))
    assert set(v.keys) == {"ctl", "sfc_operator"} and v.keys["ctl"] == v.keys["sfc_operator"]


def test_a_controller_gone_from_the_graph_ends_the_run_after_the_timeout(steady_file):
    """controller_lost_timeout_s: the commanding node seen on /sfc/setpoint, then missing from its
    publishers for the timeout (its host died or is unreachable beyond the DDS lease): the plant
    holds meanwhile, then says so and ends (exit code 4 through the node's main)."""
    loop, clock, _ = started(steady_file, controller_lost_timeout_s=30.0, lockstep_timeout_s=10.0)
    assert not loop.on_report_tick(["/sfc_plant_other"]) or not loop.controller_lost   # never seen yet
    clock.advance(100.0)
    loop.on_report_tick(["/other"])
    assert loop.phase == "running" and not loop.controller_lost     # not lost before it was there
    loop.on_report_tick(["/sfc_mpc_node"])
    clock.advance(10.0)
    loop.on_timeout()                                  # a held step while it is gone
    loop.on_report_tick([])
    clock.advance(19.0)
    assert "Finish" not in kinds(loop.on_report_tick([]))
    loop.on_report_tick(["/sfc_mpc_node"])             # back within the timeout: seen anew
    clock.advance(29.0)
    assert "Finish" not in kinds(loop.on_report_tick([]))
    clock.advance(1.5)
    acts = loop.on_report_tick([])
    assert "Finish" in kinds(acts) and loop.phase == "done"
    assert "controller 'sfc_mpc_node' lost" in loop.controller_lost and "misses 1" in loop.controller_lost
    assert any(isinstance(a, ls.Log) and "exit code 4" in a.text for a in acts)
    assert ls.EXIT_CONTROLLER_LOST == 4
    clock.advance(1.0)
    assert "Exit" in kinds(loop.on_linger_done()) and loop.finished
    off, clock2, _ = started(steady_file, controller_lost_timeout_s=0.0)
    off.on_report_tick(["/sfc_mpc_node"])
    clock2.advance(1e5)
    assert "Finish" not in kinds(off.on_report_tick([])) and off.phase == "running"
