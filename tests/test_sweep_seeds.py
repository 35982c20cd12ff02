"""`sfc sweep --case-study 1 --seeds ...`: Table 2 as median [min, max] over plant seeds."""
from __future__ import annotations

import subprocess
from pathlib import Path

from sfc_experiments.kpi import format_table2_seeds

ROOT = Path(__file__).resolve().parents[1]


def test_table_gives_median_min_max_over_the_seeds():
    by_seed = {s: {"nn": {"violation_share": v, "avg_relative_violation": 0.01, "avg_stage_cost": -40.0 - s,
                          "solve_time_mean_s": 0.003, "solve_time_max_s": 0.01, "fallbacks": 0,
                          "solver_fallbacks": s % 2},
                   "cqr": {"violation_share": v / 2}}
               for s, v in ((1, 0.30), (2, 0.20), (3, 0.40))}
    table = format_table2_seeds(by_seed)
    row = next(line for line in table.splitlines() if line.startswith("steps violating d90"))
    assert "30.0 % [20.0 %, 40.0 %]" in row and "15.0 % [10.0 %, 20.0 %]" in row
    cost = next(line for line in table.splitlines() if line.startswith("avg stage cost"))
    assert "-42 [-43, -41]" in cost
    assert "1 [0, 1]" in next(line for line in table.splitlines() if line.startswith("solver fallbacks"))
    assert "1 2 3" in next(line for line in table.splitlines() if line.startswith("seeds"))


def test_seed_and_seeds_together_are_refused_before_any_run(tmp_path):
    r = subprocess.run([str(ROOT / "bin" / "sfc"), "sweep", "--case-study", "1", "--seed", "1", "--seeds", "2", "3",
                        "--out-dir", str(tmp_path / "out")], capture_output=True, text=True, timeout=120,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 2, r.stderr
    assert "--seed and --seeds" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()                # nothing started, nothing left behind
