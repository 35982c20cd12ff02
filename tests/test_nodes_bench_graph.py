"""The node-graph benchmark (sfc_bench.graph, one of `sfc bench`'s modules) runs and reports
its figures. What the figures are worth is the benchmark's business, not a test's: nothing here
asserts a speed."""
import math

import pytest

pytestmark = pytest.mark.ros

FIGURES = {"lockstep_steps_per_10s", "lockstep_misses", "realtime_factor_target", "realtime_factor_achieved"}


@pytest.mark.slow
def test_bench_graph_reports_its_figures(ros_available):
    from sfc_bench import graph as bench_graph
    from sfc_bench import runner as bench

    assert "sfc_bench.graph" in bench.MODULES
    rows = bench_graph.run(quick=True)
    assert {name for name, _, _ in rows} == FIGURES
    for name, value, unit in rows:
        assert isinstance(value, float) and math.isfinite(value) and value >= 0, (name, value)
        assert unit
    got = {name: value for name, value, _ in rows}
    assert got["lockstep_steps_per_10s"] > 0 and got["realtime_factor_achieved"] > 0


def test_lockstep_run_completes_every_step_without_a_miss(ros_available, ros_domain):
    """The benchmark's loop itself: every step answered (instant responder), none refused."""
    from sfc_bench import graph as bench_graph

    r = bench_graph.measure(30, domain_id=ros_domain)
    assert r["steps"] == 30 and r["misses"] == 0 and r["refused"] == 0, r
    assert math.isfinite(r["steps_per_10s"]) and r["steps_per_10s"] > 0
