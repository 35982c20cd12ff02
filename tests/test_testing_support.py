"""sfc_testing: the demo publisher, the reference-bag maker and the bag watchers, run as the real
processes the other tests and the benchmarks rely on."""
from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from sfc_ros.launcher import default_stop_signals, executable, ros_env

pytestmark = pytest.mark.ros


def test_make_reference_records_every_published_message(ros_available, ros_domain, tmp_path):
    from sfc_testing.bagwait import metadata_counts
    from sfc_testing.demo_publisher import TOPICS, loop_messages

    steps = 12
    out = tmp_path / "ref"
    p = subprocess.run([executable("sfc_testing", "make_reference"), "--out", str(out), "--steps", str(steps),
                        "--period-s", "0.01", "--seed", "3", "--domain", str(ros_domain)],
                       env=ros_env(ros_domain), capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    expected = {}
    for k in range(steps):
        for topic, _msg in loop_messages(k, 3):
            expected[topic] = expected.get(topic, 0) + 1
    assert set(expected) == set(TOPICS)
    assert metadata_counts(out) == expected
    assert f"{sum(expected.values())} messages on {len(TOPICS)} topics -> {out}" in p.stdout


def test_run_publisher_reports_a_missing_subscriber(ros_available, ros_domain):
    from sfc_testing.procs import run_publisher

    with pytest.raises(RuntimeError, match="no subscriber on"):
        run_publisher(ros_domain, "--steps", "2", "--wait-timeout-s", "0.5")


def test_demo_publisher_takes_ros_arguments_and_reports_json(ros_available, ros_domain):
    """No subscriber wanted: it publishes at once and says what; ROS arguments after --ros-args
    go to rclpy (here a node name remap) and not to its own parser."""
    p = subprocess.run([executable("sfc_testing", "demo_publisher"), "--mode", "rate", "--rate-hz", "200",
                        "--duration-s", "0.1", "--wait-subscribers", "0", "--ros-args", "-r", "__node:=renamed"],
                       env=ros_env(ros_domain), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout.strip().splitlines()[-1])
    assert rep["published"] == {"/sfc/plant/outlet": 20} and rep["acked"] is True


def test_make_reference_stops_cleanly_on_sigint(ros_available, ros_domain, tmp_path):
    """SIGINT while it waits for the recorder: exit 130 with one line, no traceback, and the
    recorder it started is gone."""
    out = tmp_path / "ref"
    # SIGINT at its default in the child: a suite run in the background of a script (CI started with
    # '&') passes SIGINT ignored, and Python then never raises KeyboardInterrupt (exit 0, not 130)
    p = subprocess.Popen([executable("sfc_testing", "make_reference"), "--out", str(out), "--domain",
                          str(ros_domain)], env=ros_env(ros_domain), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=default_stop_signals)
    try:
        deadline = time.monotonic() + 60
        while not (out / "metadata.yaml").exists() and time.monotonic() < deadline:   # the recorder is up
            time.sleep(0.1)
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    assert err.strip() == f"make_reference: interrupted; {out} is incomplete"
    left = subprocess.run(["pgrep", "-f", f"recorder_node.*{out}"], capture_output=True, text=True).stdout
    assert left == "", f"recorder still running: {left}"


def test_bag_watchers_on_a_missing_or_partial_bag(tmp_path):
    from sfc_testing.bagwait import metadata_counts, wait_for_counts, wait_for_topics

    assert metadata_counts(tmp_path / "none") == {}
    (tmp_path / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  topics_with_message_count:\n"
        "    - {topic_metadata: {name: /a}, message_count: 3}\n")
    assert metadata_counts(tmp_path) == {"/a": 3}
    assert wait_for_counts(tmp_path, {"/a": 3}, timeout=0.1) == {"/a": 3}
    assert wait_for_counts(tmp_path, {"/a": 4}, timeout=0.1) == {"/a": 3}     # times out, says what it has
    assert wait_for_topics(tmp_path, ["/a"], timeout=0.1)
    assert not wait_for_topics(tmp_path, ["/a", "/b"], timeout=0.1)
