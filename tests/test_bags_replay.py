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
    # paced at rate 2: no message goes out before its recorded time / 2, so the replayed run is
    # not shorter than half the recorded one, less the first message's delivery (allowed 1 s; as
    # fast as possible would be a few ms). Load only stretches it: there is no upper bound.
    half = ref.duration_ns / 2e9
    assert got.duration_ns / 1e9 > half - 1.0, (got.duration_ns / 1e9, half)


def test_replay_rate_filter_and_window(tmp_path, ros_domain):
    topics = ["/clock", "/sfc/plant/outlet"]
    got, expected = replay_into_recorder(tmp_path, ros_domain, rate=0.5, topics=topics,
                                         start_offset_s=1.0, end_offset_s=1.6)
    assert set(t for t, i in got.topics.items() if i.count) == set(topics)
    for topic in topics:
        assert [m.data for m in got.messages([topic])] == [m.data for m in expected[topic]]
    src = [m.log_time_ns for t in topics for m in expected[t]]
    span_src = (max(src) - min(src)) / 1e9
    span_got = got.duration_ns / 1e9
    assert span_src > 0.5
    # at rate 0.5 no message goes out before twice its recorded offset: the replayed span is longer
    # than the recorded one (half of it allowed for the first message's delivery; no upper bound)
    assert span_got > 1.5 * span_src, (span_got, span_src)


def test_replay_cli_rejects_bad_input(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not a bag at all")
    assert replay_main([str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(bad) in err and "not an MCAP file" in err
    assert replay_main([str(REFERENCE), "--rate", "-1"]) == 2
    assert "--rate" in capsys.readouterr().err
