"""Benchmarks of the simulator core (registered with ``sfc bench``; also ``python -m sfc_bench.plant_sim``).

``run(quick) -> [(name, value, unit)]``:

* ``plant_step_ms_nominal``: median wall time of one 5 s step (``advance(u, 5.0)``, including the
  outlet measurement) at 20 / 20 / 600 mL/min (liquid / air / tempering), w_cryst 0.01,
  agglomeration on, starting from steady state (median of 1000 steps, 200 in quick mode).
* ``plant_step_ms_slowest``: the same at the slowest point of the operating window. The candidates
  are the window corners with w_cryst 0.01 that maximise slugs (10/10 mL/min), particles
  (50 mL/min liquid, 10 air) and tempering substeps (1000 mL/min); measured on this machine the
  slowest is 50 / 10 / 1000 mL/min (about 37 slugs, 98 000 crystals, 3 RK3 substeps). Full mode
  measures all candidates and reports the maximum; quick mode measures only 50 / 10 / 1000.
* ``plant_hour_s``: wall seconds of ``advance(u, 3600)`` at the nominal point from steady state.
* ``plant_rss_growth_mb_24h``: resident-set growth over 24 h of plant time under random
  piecewise-constant inputs inside the window (each held 100-800 s, as for training data), after
  a 2 h warm-up at the same kind of inputs. Quick mode runs 6 h and multiplies the growth by 4
  (an honest linear extrapolation; a flat memory profile stays ~0 either way).
"""
from __future__ import annotations

import gc
import time
from typing import List, Tuple

import numpy as np

from sfc_contract.narx import WIRE_FLOW_NAMES
from sfc_contract.units import m3s_to_ml_min
from sfc_contract.window import FLOW_WINDOW_M3S, NOMINAL_FLOWS_M3S, NOMINAL_W_CRYST, W_CRYST_WINDOW
from sfc_plant.sim.params import PlantInputs, PlantParams
from sfc_plant.sim.simulator import Simulator


def _corner(pm: int, air: int, tm: int) -> tuple:
    """A corner of the operating window (0 = low end, 1 = high end of each flow) [m^3/s]."""
    w = FLOW_WINDOW_M3S
    return (w["q_pm_m3s"][pm], w["q_air_m3s"][air], w["q_tm_m3s"][tm])


#: points are (q_pm, q_air, q_tm) [m^3/s], wire order
NOMINAL = tuple(NOMINAL_FLOWS_M3S[n] for n in WIRE_FLOW_NAMES)
CANDIDATES = [_corner(1, 0, 1), _corner(0, 0, 1), _corner(1, 1, 1), _corner(0, 0, 0), _corner(1, 0, 0)]
#: details of the last run() (which point was the slowest, per-point step times; points in mL/min)
LAST_RUN_INFO: dict = {}


def ml_min(point) -> tuple:
    """A point in mL/min, for people to read (rounded to 1e-6 mL/min)."""
    return tuple(round(m3s_to_ml_min(q), 6) for q in point)


def _inputs(q_pm, q_air, q_tm, w=NOMINAL_W_CRYST) -> PlantInputs:
    return PlantInputs(q_pm_m3s=q_pm, q_air_m3s=q_air, q_tm_m3s=q_tm, w_cryst=w)


def _rss_mb() -> float:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def step_ms(point, n_steps: int, seed: int = 0) -> Tuple[float, Simulator]:
    sim = Simulator(PlantParams(), seed=seed)
    u = _inputs(*point)
    sim.run_to_steady_state(u)
    dt = sim.params.dt_s
    for _ in range(20):
        sim.advance(u, dt)
    ts = np.empty(n_steps)
    pc = time.perf_counter
    for i in range(n_steps):
        t0 = pc()
        sim.advance(u, dt)
        ts[i] = pc() - t0
    return float(np.median(ts) * 1e3), sim


def random_schedule(rng: np.random.Generator, duration_s: float):
    """Piecewise-constant random inputs inside the window, each held 100-800 s."""
    t = 0.0
    out = []
    w = FLOW_WINDOW_M3S
    while t < duration_s:
        hold = float(rng.uniform(100.0, 800.0))
        u = _inputs(rng.uniform(*w["q_pm_m3s"]), rng.uniform(*w["q_air_m3s"]), rng.uniform(*w["q_tm_m3s"]),
                    rng.uniform(*W_CRYST_WINDOW))
        out.append((u, hold))
        t += hold
    return out


def rss_growth_mb(hours: float, seed: int = 1) -> float:
    rng = np.random.default_rng(seed)
    sim = Simulator(PlantParams(), seed=seed)
    for u, hold in random_schedule(rng, 2 * 3600.0):
        sim.advance(u, hold)
    gc.collect()
    r0 = _rss_mb()
    for u, hold in random_schedule(rng, hours * 3600.0):
        sim.advance(u, hold)
    gc.collect()
    return _rss_mb() - r0


def run(quick: bool = False) -> List[Tuple[str, float, str]]:
    res = []
    nominal_ms, sim = step_ms(NOMINAL, 200 if quick else 1000)
    res.append(("plant_step_ms_nominal", round(nominal_ms, 4), "ms"))
    points = CANDIDATES[:1] if quick else CANDIDATES
    times = {pt: step_ms(pt, 200 if quick else 500)[0] for pt in points}
    slowest = max(times, key=times.get)
    LAST_RUN_INFO["slowest_point_ml_min"] = ml_min(slowest)
    LAST_RUN_INFO["step_ms_by_point"] = {ml_min(pt): v for pt, v in times.items()}
    res.append(("plant_step_ms_slowest", round(times[slowest], 4), "ms"))
    u = _inputs(*NOMINAL)
    t0 = time.perf_counter()
    sim.advance(u, 3600.0)
    res.append(("plant_hour_s", round(time.perf_counter() - t0, 4), "s"))
    if quick:
        growth = 4.0 * rss_growth_mb(6.0)     # extrapolated from 6 h (see module docstring)
    else:
        growth = rss_growth_mb(24.0)
    res.append(("plant_rss_growth_mb_24h", round(growth, 3), "MB"))
    return res


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m sfc_bench.plant_sim", description="simulator benchmarks")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    for name, value, unit in run(quick=args.quick):
        print(f"{name}: {value} {unit}")
    pt = LAST_RUN_INFO.get("slowest_point_ml_min")
    if pt:
        print(f"# slowest point: Q_PM {pt[0]:g}, Q_air {pt[1]:g}, Q_TM {pt[2]:g} mL/min, w_cryst 0.01; "
              + ", ".join(f"{a:g}/{b:g}/{c:g}: {v:.3f} ms" for (a, b, c), v in
                          LAST_RUN_INFO["step_ms_by_point"].items()))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
