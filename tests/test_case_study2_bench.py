"""The case-study-2 benchmark (sfc_bench.sweep, one of `sfc bench`'s modules) runs and reports
its figures; nothing here asserts a speed."""
import math

import pytest

pytestmark = pytest.mark.ros

QUICK = {"sweep_closed_loops_per_hour_1w", "sweep_closed_loops_per_hour_2w", "closed_loop_inprocess_s",
         "closed_loop_graph_s"}


@pytest.mark.slow
def test_bench_sweep_reports_its_figures(ros_available):
    from sfc_bench import runner as bench
    from sfc_bench import sweep as bench_sweep

    assert "sfc_bench.sweep" in bench.MODULES
    rows = bench_sweep.run(quick=True)
    assert {name for name, _, _ in rows} == QUICK          # the default grid only without --quick
    for name, value, unit in rows:
        assert isinstance(value, float) and math.isfinite(value) and value > 0, (name, value)
        assert unit == ("loops/h" if "per_hour" in name else "s")
