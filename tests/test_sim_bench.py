"""The simulator benchmark module runs and reports the registered figures."""
import math

import pytest

from sfc_bench import plant_sim as bench


def test_step_timing_helper():
    ms, sim = bench.step_ms(bench.NOMINAL, 10)
    # the helper measures (the figure itself belongs to `sfc bench`) at the nominal steady state
    assert math.isfinite(ms) and sim.n_slugs > 20 and sim.n_particles > 10000
    assert bench.ml_min(bench.NOMINAL) == (20.0, 20.0, 600.0)
    assert bench.ml_min(bench.CANDIDATES[0]) == (50.0, 10.0, 1000.0)


@pytest.mark.slow
def test_bench_quick_names():
    res = bench.run(quick=True)
    assert [r[0] for r in res] == ["plant_step_ms_nominal", "plant_step_ms_slowest", "plant_hour_s",
                                   "plant_rss_growth_mb_24h"]
    assert all(math.isfinite(r[1]) for r in res)
    assert bench.LAST_RUN_INFO["slowest_point_ml_min"] == (50.0, 10.0, 1000.0)
