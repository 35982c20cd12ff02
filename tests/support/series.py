"""A closed loop's series read back from its bag, for bit-for-bit comparisons of two runs."""
from __future__ import annotations

import numpy as np

from sfc_contract import topics


def _stamp_ns(m) -> int:
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def closed_loop_series(bag) -> dict:
    """The applied setpoints (step, flows, source, held), the outlet (step, stamp, y, particle
    count) and the feed changes ((stamp, w_cryst), sorted) of a bag, as arrays or lists."""
    from sfc_bags.reader import open_bag

    reader = open_bag(str(bag))
    applied = [m for _, m in reader.decoded([topics.APPLIED_SETPOINT])]
    outlet = [m for _, m in reader.decoded([topics.OUTLET])]
    feed = [m for _, m in reader.decoded([topics.FEED])]
    return {
        "applied_step": np.array([m.step for m in applied], dtype=np.int64),
        "applied_q_m3s": np.array([(m.q_pm_m3s, m.q_air_m3s, m.q_tm_m3s) for m in applied], dtype=float),
        "applied_source": [m.source for m in applied],
        "applied_held": [bool(m.held) for m in applied],
        "outlet_step": np.array([m.step for m in outlet], dtype=np.int64),
        "outlet_stamp_ns": np.array([_stamp_ns(m) for m in outlet]),
        "outlet_y": np.array([(m.t_pm_k, m.t_tm_k, m.c_pm_kgkg, m.d10_m, m.d50_m, m.d90_m) for m in outlet],
                             dtype=float),
        "particle_count": np.array([m.particle_count for m in outlet], dtype=np.int64),
        "feed_w_cryst": sorted({(_stamp_ns(m), m.w_cryst) for m in feed}),
    }
