"""The soak benchmark (sfc_bench.soak) in its quick form: 100 control steps of the soak_24h
scenario with CQR through the graph, RSS sampled per process into a CSV beside the bag, no miss,
the bag complete. Memory figures are the benchmark's, not asserted here."""
from __future__ import annotations

import csv

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_quick_soak_reports_rss_curve_no_miss_complete_bag(tmp_path, ros_domain):
    from sfc_bench.soak import NODES, measure

    res = measure(True, workdir=str(tmp_path), domain_id=ros_domain, sample_s=1.0)
    assert res["misses"] == 0 and res["complete"], res
    assert set(res["rss_growth_mb"]) == set(NODES)
    with open(res["curve"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 5 and set(rows[0]) == {"t_s"} | {f"{n}_mb" for n in NODES}
    assert all(float(r["mpc_mb"]) > 10 for r in rows[2:])
