"""The recorder benchmark (sfc_bench.bags): OutletMeasurement at 1000 msg/s from the publisher
process into the recorder process, nothing lost, nothing duplicated, in order (a 3 s run by default,
the 30 s one of the issue is the slow test). The rates are the benchmark's figures, not asserted."""
from __future__ import annotations

import pytest
from sfc_bench.bags import measure, run

pytestmark = pytest.mark.ros


def check(res, n):
    assert res["published"] == n
    assert res["lost"] == 0 and res["duplicates"] == 0 and res["recorded"] == n
    assert res["in_order"]
    assert res["bag_bytes"] > 0


def test_recorder_keeps_every_message_3s(tmp_path, ros_domain):
    check(measure(3.0, 1000.0, domain_id=ros_domain, workdir=str(tmp_path)), 3000)


@pytest.mark.slow
def test_recorder_keeps_every_message_30s(tmp_path, ros_domain):
    check(measure(30.0, 1000.0, domain_id=ros_domain, workdir=str(tmp_path)), 30000)


@pytest.mark.slow
def test_bench_run_reports_figures():
    figures = {name: (value, unit) for name, value, unit in run(quick=True)}
    assert set(figures) == {"recorder_msgs_per_s", "recorder_lost_msgs", "recorder_publish_rate",
                            "recorder_lost_msgs_under_flood", "recorder_flood_offered_rate",
                            "recorder_flood_msgs_kept_share"}
    assert figures["recorder_lost_msgs"] == (0.0, "msgs")
    assert figures["recorder_lost_msgs_under_flood"] == (0.0, "msgs")
    assert figures["recorder_msgs_per_s"][1] == figures["recorder_publish_rate"][1] == "msg/s"
    assert figures["recorder_msgs_per_s"][0] > 0
