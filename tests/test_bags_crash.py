"""SIGKILL the recorder process mid-run: the bag stays readable up to the last flushed chunk, by
our reader and by mcap's own (linear, footer-less) recovery path; clean SIGINT finalises."""
from __future__ import annotations

import json
import signal
import time

import pytest
import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from sfc_bags.cli import analyze_main
from sfc_bags.reader import open_bag
from sfc_bags.repair import repair
from sfc_ros.launcher import Graph
from sfc_testing.bagwait import metadata_counts, wait_for_counts
from sfc_testing.procs import run_publisher

pytestmark = pytest.mark.ros
TOPIC = "/sfc/plant/outlet"


def start_recorder(graph: Graph, bag, **params):
    return graph.start("recorder", "sfc_bags", "recorder_node",
                       {"output_dir": str(bag), "topics": [TOPIC], **params})


def mcap_recover(path):
    """mcap's recovery: read records linearly until the file ends; decode with mcap_ros2."""
    schemas, channels, steps = {}, {}, []
    factory = DecoderFactory()
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    dec = factory.decoder_for("cdr", schemas[channels[rec.channel_id].schema_id])
                    steps.append(dec(rec.data).step)
        except (McapError, ValueError):
            pass
    return steps


# slow (18 s): a recorder SIGKILLed mid-run and its bag continued is in the default suite (tests/test_restarts.py)
@pytest.mark.slow
def test_sigkill_mid_run_keeps_flushed_chunks(tmp_path, capsys, ros_domain):
    bag = tmp_path / "killed"
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        rec = start_recorder(graph, bag, flush_interval_s=0.2)
        # the publisher runs on while the recorder is killed (it then has no subscriber left)
        pub = graph.start("publisher", "sfc_testing", "demo_publisher", args=[
            "--mode", "rate", "--rate-hz", "500", "--duration-s", "6", "--topic", TOPIC,
            "--wait-timeout-s", "60"])
        got = wait_for_counts(bag, {TOPIC: 600}, timeout=30)
        assert got.get(TOPIC, 0) >= 600, f"recorder never flushed 600 messages: {got}\n{rec.tail()}"
        time.sleep(0.3)
        flushed_before_kill = metadata_counts(bag)[TOPIC]
        rec.send_signal(signal.SIGKILL)
        assert rec.wait(10) == -signal.SIGKILL
        assert pub.wait(120) == 0, pub.tail()
    report = json.loads([ln for ln in pub.output().splitlines() if ln.startswith("{")][-1])
    assert report["published"][TOPIC] == 3000
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["sfc_finalized"] == "false"

    r = open_bag(bag)
    assert r.truncated and not r.complete and r.problem
    steps = [r.decode(m).step for m in r.messages()]
    n = len(steps)
    assert steps == list(range(n)), "recovered messages must be the gap-free start of the run"
    # metadata.yaml is rewritten after each chunk reached the disk: never claims more than is there
    assert n >= meta["message_count"] >= flushed_before_kill >= 600
    assert mcap_recover(r.path) == steps

    assert analyze_main([str(bag), "--out", str(tmp_path / "an"), "--no-figures"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0] and str(r.path) in err[0]
    assert analyze_main([str(bag), "--strict", "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(r.path) in err and ("truncated" in err or "footer" in err)

    # repaired (reindexed) copy: complete, and readable by rosbags, with the same messages
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    assert repair(bag, tmp_path / "repaired") == n
    fixed = open_bag(tmp_path / "repaired")
    assert fixed.complete and [m.data for m in fixed.messages()] == [m.data for m in r.messages()]
    with AnyReader([tmp_path / "repaired"], default_typestore=get_typestore(Stores.EMPTY)) as ar:
        assert [ar.deserialize(raw, c.msgtype).step for c, _t, raw in ar.messages()] == steps


def test_sigint_finalises_summary_and_metadata(tmp_path, ros_domain):
    bag = tmp_path / "clean"
    with Graph(ros_domain, str(tmp_path / "logs")) as graph:
        rec = start_recorder(graph, bag, flush_interval_s=0.2)
        rep = run_publisher(ros_domain, "--mode", "rate", "--rate-hz", "200", "--duration-s", "1",
                            "--topic", TOPIC)
        wait_for_counts(bag, rep["published"], timeout=15)
        rc = rec.stop(signal.SIGINT)
    assert rc == 0, rec.tail()
    r = open_bag(bag)
    assert r.complete and not r.truncated
    assert r.topics[TOPIC].count == rep["published"][TOPIC] == 200
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["sfc_finalized"] == "true" and meta["message_count"] == 200
