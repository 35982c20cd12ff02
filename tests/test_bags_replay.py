"""Replay the committed reference run into a fresh subscriber (a recorder process) and compare."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from sfc_bags.cli import replay_main
from sfc_bags.reader import open_bag
from sfc_ros.launcher import Graph
from sfc_testing.bagwait import wait_for_counts

pytestmark = pytest.mark.ros
REFERENCE = Path(__file__).resolve().parents[1] / "bags" / "reference"
# every node logs to /rosout, so a replayed /rosout cannot be compared one to one
NOT_COMPARABLE = {"/rosout", "/parameter_events"}


def comparable_topics():
    return sorted(set(open_bag(REFERENCE).topics) - NOT_COMPARABLE)


def replay_into_recorder(tmp_path, domain, **replay_params):
    bag = tmp_path / "replayed"
    topics = replay_params.setdefault("topics", comparable_topics())
    with Graph(domain, str(tmp_path / "logs")) as graph:
        rec = graph.start("recorder", "sfc_bags", "recorder_node",
                          {"output_dir": str(bag), "topics": topics, "flush_interval_s": 0.2})
        rp = graph.start("replay", "sfc_bags", "replay_node",
                         {"bag": str(REFERENCE), "wait_for_subscribers_s": 15.0, **replay_params})
        assert rp.wait(60) == 0, rp.tail()
        ref = open_bag(REFERENCE)
        start = ref.start_ns + int(replay_params.get("start_offset_s", 0) * 1e9)
        end = ref.start_ns + int(replay_params["end_offset_s"] * 1e9) \
            if replay_params.get("end_offset_s", -1) >= 0 else None
        expected = defaultdict(list)
        for m in ref.messages(topics, start, end):
            expected[m.topic].append(m)
        wait_for_counts(bag, {t: len(v) for t, v in expected.items()}, timeout=20)
        assert rec.stop() == 0, rec.tail()
    return open_bag(bag), expected


def test_replay_reproduces_the_message_sequence(tmp_path, ros_domain):
    got, expected = replay_into_recorder(tmp_path, ros_domain, rate=2.0)
    ref = open_bag(REFERENCE)
    assert set(got.topics) == set(comparable_topics())
    for topic, msgs in expected.items():
        replayed = [m.data for m in got.messages([topic])]
        assert replayed == [m.data for m in msgs], topic
        assert got.topics[topic].offered_qos_profiles[0]["durability"] == \
            ref.topics[topic].offered_qos_profiles[0]["durability"]
    # across topics the replayed stream keeps the recorded order, up to the jitter of separate
    # DDS writers: no message arrives more than 20 ms (recorded time) out of its recorded place
    ref_time = {}
    for topic in comparable_topics():
        for i, m in enumerate(ref.messages([topic])):
            ref_time[(topic, i)] = m.log_time_ns
    seen = defaultdict(int)
    order = []
    for m in got.messages(comparable_topics()):
        order.append(ref_time[(m.topic, seen[m.topic])])
        seen[m.topic] += 1
    running = np.maximum.accumulate(np.array(order))
    worst = int(np.max(running - np.array(order)))
    assert worst <= 20_000_000, f"a message was replayed {worst / 1e6:.1f} ms out of order"
    # when each message goes out (its recorded offset / rate): test_the_pacer_sends_nothing_early


def test_replay_rate_filter_and_window(tmp_path, ros_domain):
    topics = ["/clock", "/sfc/plant/outlet"]
    got, expected = replay_into_recorder(tmp_path, ros_domain, rate=0.5, topics=topics,
                                         start_offset_s=1.0, end_offset_s=1.6)
    assert set(t for t, i in got.topics.items() if i.count) == set(topics)
    for topic in topics:
        assert [m.data for m in got.messages([topic])] == [m.data for m in expected[topic]]
    # the window leaves messages out (so the equality above says the replay left them out too)
    ref = open_bag(REFERENCE)
    assert all(0 < len(expected[t]) < sum(1 for _ in ref.messages([t])) for t in topics)


class FakeWall:
    """A wall clock that moves only when slept on; records every sleep."""

    def __init__(self, t=1000.0):
        self.t, self.sleeps = t, []

    def __call__(self):
        return self.t

    def sleep(self, d):
        self.sleeps.append(d)
        self.t += d


def test_the_pacer_sends_nothing_early():
    """Each message goes out at its recorded offset from the first divided by the rate, in order;
    at rate 0 at once; a late start (the machine loaded) sends the overdue ones without waiting."""
    from sfc_bags.pacing import MAX_SLEEP_S, paced

    ref = open_bag(REFERENCE)
    msgs = list(ref.messages(comparable_topics()))[:200]
    offsets = [(m.log_time_ns - msgs[0].log_time_ns) / 1e9 for m in msgs]
    assert offsets[-1] > 0.5                                  # the reference spans more than that
    for rate in (2.0, 0.5):
        wall = FakeWall()
        sent = [(m, wall()) for m in paced(msgs, rate, clock=wall, sleep=wall.sleep)]
        assert [m for m, _ in sent] == msgs
        assert [t - 1000.0 for _, t in sent] == pytest.approx([o / rate for o in offsets], abs=1e-9)
        assert max(wall.sleeps) <= MAX_SLEEP_S                # a stop is seen between two sleeps
    wall = FakeWall()
    assert list(paced(msgs, 0.0, clock=wall, sleep=wall.sleep)) == msgs and wall.sleeps == []
    # the consumer held up for 0.3 s after the first message: what fell due meanwhile goes at once
    wall = FakeWall()
    late = []
    for i, m in enumerate(paced(msgs, 1.0, clock=wall, sleep=wall.sleep)):
        late.append(wall() - 1000.0)
        if i == 0:
            wall.t += 0.3
    overdue = [i for i, o in enumerate(offsets) if 0 < o <= 0.3]
    assert overdue and all(late[i] == pytest.approx(0.3) for i in overdue)
    assert all(t == pytest.approx(o) for t, o in zip(late, offsets) if o > 0.3)


def test_replay_cli_rejects_bad_input(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not a bag at all")
    assert replay_main([str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(bad) in err and "not an MCAP file" in err
    with pytest.raises(SystemExit) as stop:          # refused while parsing (sfc_contract.argtypes)
        replay_main([str(REFERENCE), "--rate", "-1"])
    assert stop.value.code == 2 and "--rate" in capsys.readouterr().err
