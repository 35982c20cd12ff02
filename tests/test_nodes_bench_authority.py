"""The command authority benchmark (sfc_bench.authority, one of `sfc bench`'s modules) runs and
reports its figures; nothing here asserts a speed."""
import math

import pytest

pytestmark = pytest.mark.ros

FIGURES = {"lockstep_signed_steps_per_10s", "flood_lockstep_steps_per_10s", "flood_lockstep_ratio",
           "flood_invalid_lockstep_steps_per_10s", "flood_rogue_msgs_per_s", "flood_misses",
           "lockstep_signed_all_steps_per_10s", "flood_inputs_lockstep_steps_per_10s",
           "flood_inputs_lockstep_ratio_shared_cpus", "flood_inputs_rogue_msgs_per_s", "loop_auth_sign_us",
           "loop_auth_verify_us"}
#: the input flood from another host (emulated: network namespaces, CPUs of its own), where it can be
REMOTE_FIGURES = {"lockstep_signed_all_pinned_steps_per_10s", "flood_inputs_lockstep_steps_per_10s",
                  "flood_inputs_lockstep_ratio", "flood_inputs_rogue_cpu", "flood_inputs_consumers_cpu"}


def _remote_or_skip():
    from sfc_bench import authority as bench_authority

    try:
        bench_authority.remote_placement()
    except RuntimeError as exc:
        pytest.skip(f"an attacker on another host cannot be emulated here: {exc}")

#: offered flood rates [msg/s]: one the consumers refuse with room to spare on a shared 2-core machine
#: (default suite) and the benchmark's 5000 (slow: refusing 5000 forged samples a second in Python
#: depends on the consumer's CPU share -- at load 13-14 a reader filled and a step was missed; a
#: capacity, which the benchmark reports as flood_misses)
FLOOD_RATES = [1500, pytest.param(5000, marks=pytest.mark.slow, id="5000")]
#: the plant's wait for a step's answer in these tests: longer than Fast DDS's 3 s heartbeat period, so
#: that what is asserted is "no step lost", not "no step late". Under a flood on a loaded machine a
#: reader or a shared-memory port can be full when the producer's sample arrives; reliable delivery
#: resends it at the writer's next heartbeat (CI: 1 of 30 steps at the benchmark's 2 s, 1 run in 8 with
#: two busy loops beside it). How often a step is late is the benchmark's flood_misses.
LOCKSTEP_TIMEOUT_S = 10.0


@pytest.mark.slow
def test_bench_authority_reports_its_figures(ros_available):
    from sfc_bench import authority as bench_authority
    from sfc_bench import runner as bench

    assert "sfc_bench.authority" in bench.MODULES
    try:
        bench_authority.remote_placement()
        expected = FIGURES | REMOTE_FIGURES
    except RuntimeError:
        expected = FIGURES
    rows = bench_authority.run(quick=True)
    assert {name for name, _, _ in rows} == expected
    for name, value, unit in rows:
        assert isinstance(value, float) and math.isfinite(value) and value >= 0, (name, value)
        assert unit


@pytest.mark.parametrize("rate", FLOOD_RATES)
def test_flooded_signed_lockstep_completes_every_step(ros_available, ros_domain, rate):
    """The benchmark's flooded loop itself: every step answered by the signing responder, the
    rogue's setpoints refused, none applied."""
    from sfc_bench import authority as bench_authority

    r = bench_authority.measure(30, rogue="valid", domain_id=ros_domain, rate_hz=rate,
                                lockstep_timeout_s=LOCKSTEP_TIMEOUT_S)
    assert r["steps"] == 30 and r["misses"] == 0 and r["refused"] > 0, r
    assert r["rogue"]["published"] > 0 and r["rogue"]["subscribers"] >= 1, r["rogue"]


@pytest.mark.parametrize("rate", FLOOD_RATES)
def test_input_flooded_all_signed_lockstep_completes_every_step(ros_available, ros_domain, rate):
    """The benchmark's input-flooded loop: every loop message signed and verified, forged outlet and
    state samples from two rogues; every step answered, none missed."""
    from sfc_bench import authority as bench_authority

    r = bench_authority.measure(30, input_flood=True, domain_id=ros_domain, rate_hz=rate,
                                lockstep_timeout_s=LOCKSTEP_TIMEOUT_S)
    assert r["steps"] == 30 and r["misses"] == 0, r
    assert r["rogue"]["rate_hz_achieved"] > 0, r["rogue"]


@pytest.mark.parametrize("rate", FLOOD_RATES)
def test_input_flood_from_another_host_completes_every_step(ros_available, ros_domain, rate):
    """The input flood as from another host (the benchmark's flood_inputs_lockstep_ratio): the rogues in
    their own network namespace and on their own CPU, the loop's nodes in the other; every step
    answered, none missed, the forged samples sent."""
    from sfc_bench import authority as bench_authority

    _remote_or_skip()
    r = bench_authority.measure(30, input_flood=True, domain_id=ros_domain, rate_hz=rate,
                                lockstep_timeout_s=LOCKSTEP_TIMEOUT_S, attacker="remote")
    assert r["steps"] == 30 and r["misses"] == 0, r
    assert r["rogue"]["rate_hz_achieved"] > 0, r["rogue"]
    where = r["placement"]
    loop, rogues = ("plant", "estimator", "responder"), ("rogue_outlet", "rogue_state")
    assert set(where) == set(loop) | set(rogues), where
    assert len({where[n]["netns"] for n in loop}) == 1 and len({where[n]["netns"] for n in rogues}) == 1, where
    assert where["plant"]["netns"] != where["rogue_state"]["netns"], where
    assert not set(where["plant"]["cpus"]) & set(where["rogue_state"]["cpus"]), where
    assert all(where[n]["cpus"] == where["plant"]["cpus"] for n in loop), where


def test_measure_refuses_an_unknown_attacker_placement():
    from sfc_bench import authority as bench_authority

    with pytest.raises(ValueError, match="attacker 'elsewhere'"):
        bench_authority.measure(1, attacker="elsewhere")


def test_sign_and_verify_cost_is_measured():
    from sfc_bench import authority as bench_authority

    sign_us, verify_us = bench_authority.sign_verify_cost_us(200)
    assert sign_us > 0 and verify_us > 0
