"""Bags in sim time (sfc_bags.simtime): the log time of a message is the latest /clock received
before it (as ros2 bag record --use-sim-time), what came before the first /clock starts the bag
with it; `sfc repair --sim-time` rewrites a receive-time bag so; the committed example is in sim
time (every step's messages logged at their own sample time)."""
from __future__ import annotations

import struct
from pathlib import Path

import pytest

from sfc_bags.reader import open_bag
from sfc_bags.repair import repair
from sfc_bags.simtime import SimLogTime, clock_ns

EXAMPLE = Path(__file__).resolve().parents[1] / "bags" / "examples" / "case_study_1_cqr"
REFERENCE = Path(__file__).resolve().parents[1] / "bags" / "reference"
STEP_TOPICS = ("/sfc/plant/outlet", "/sfc/plant/psd", "/sfc/plant/applied_setpoint", "/sfc/estimator/narx_state")


def test_latest_clock_by_receive_time():
    s = SimLogTime(history=4)
    assert s.time_of(5) is None and not s.started
    s.clock(10, 1000)
    s.clock(20, 1050)
    assert s.time_of(15) == 1000 and s.time_of(20) == 1050 and s.time_of(99) == 1050
    assert s.time_of(9) == 1000          # before the oldest kept /clock: that one, never None
    for k in range(3, 9):
        s.clock(10 * k, 1000 + 50 * k)
    assert s.time_of(85) == 1400
    s.clock(70, 2000)                    # a receive time going back: kept in order
    assert s.time_of(85) == 2000


def test_held_until_the_first_clock_and_bounded():
    s = SimLogTime(max_held=2)
    assert s.hold("a") and s.hold("b") and not s.hold("c")
    assert s.release() == ["a", "b"] and s.release() == []


def test_clock_ns_reads_cdr():
    assert clock_ns(b"\x00\x01\x00\x00" + struct.pack("<iI", 1140, 5)) == 1140 * 10**9 + 5
    with pytest.raises(ValueError):
        clock_ns(b"\x00\x01")


def _steps_at_their_stamp(bag) -> int:
    r = open_bag(bag)
    n = 0
    for raw, m in r.decoded(list(STEP_TOPICS)):
        stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert raw.log_time_ns == stamp, (raw.topic, m.step, raw.log_time_ns, stamp)
        n += 1
    return n


def test_the_example_run_is_in_sim_time():
    r = open_bag(EXAMPLE)
    assert r.start_ns == 1140 * 10**9          # the plant's first sample (steady state at 1140 s)
    assert _steps_at_their_stamp(EXAMPLE) == 3 * 154 + 153     # no applied setpoint after the last step


def test_repair_sim_time_rewrites_a_receive_time_bag(tmp_path):
    """The synthetic reference bag is in receive time; rewritten, its messages carry the /clock
    time, every /clock its own, the order of the rest kept."""
    src = open_bag(REFERENCE)
    before = list(src.messages())
    assert before[0].log_time_ns > 10**18             # wall clock
    n = repair(REFERENCE, tmp_path / "sim", sim_time=True)
    after = list(open_bag(tmp_path / "sim").messages())
    assert n == len(before) == len(after)
    clocks = [clock_ns(m.data) for m in after if m.topic == "/clock"]
    assert [m.log_time_ns for m in after if m.topic == "/clock"] == clocks
    assert all(m.log_time_ns in set(clocks) for m in after)
    assert [m.publish_time_ns for m in sorted(before, key=lambda m: (m.topic, m.sequence, m.publish_time_ns))] == \
        [m.publish_time_ns for m in sorted(after, key=lambda m: (m.topic, m.sequence, m.publish_time_ns))]
