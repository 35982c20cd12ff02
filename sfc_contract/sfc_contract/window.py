"""The operating window: where the flows and the feed crystal fraction may be (SI, inclusive).

It bounds the training data (random excitation inside it), the MPC's box constraints, the plant's
setpoint validation and the experiments' initial flows. Fixed inlet conditions and the nominal
operating point live here too.
"""
from __future__ import annotations

from types import MappingProxyType

import numpy as np

from .narx import INPUT_NAMES
from .units import M3S_PER_ML_MIN

#: flow bounds [m^3/s] by wire name
FLOW_WINDOW_M3S = MappingProxyType({
    "q_pm_m3s": (10.0 * M3S_PER_ML_MIN, 50.0 * M3S_PER_ML_MIN),
    "q_air_m3s": (10.0 * M3S_PER_ML_MIN, 50.0 * M3S_PER_ML_MIN),
    "q_tm_m3s": (50.0 * M3S_PER_ML_MIN, 1000.0 * M3S_PER_ML_MIN),
})
#: feed crystal mass fraction bounds [kg crystals / kg process medium]
W_CRYST_WINDOW = (0.001, 0.01)
#: every NARX input's bounds, by name
INPUT_WINDOW = MappingProxyType({**FLOW_WINDOW_M3S, "w_cryst": W_CRYST_WINDOW})
#: lower / upper bounds as arrays in NARX input order (q_pm, q_tm, q_air, w_cryst)
INPUT_LO = np.array([INPUT_WINDOW[n][0] for n in INPUT_NAMES])
INPUT_HI = np.array([INPUT_WINDOW[n][1] for n in INPUT_NAMES])

#: the product's crystal size limit, d90 <= 600 um (the paper's case studies; the default of every
#: scenario and of the MPC's soft constraint)
D90_MAX_M = 600e-6

#: the nominal operating point: 20 / 20 / 600 mL/min, w_cryst 0.01
NOMINAL_FLOWS_M3S = MappingProxyType({
    "q_pm_m3s": 20.0 * M3S_PER_ML_MIN,
    "q_air_m3s": 20.0 * M3S_PER_ML_MIN,
    "q_tm_m3s": 600.0 * M3S_PER_ML_MIN,
})
NOMINAL_W_CRYST = 0.01
#: fixed inlet conditions: feed concentration [kg/kg] and inlet temperatures [K]
FEED_C_IN_KGKG = 0.19
FEED_T_PM_IN_K = 323.15
FEED_T_TM_IN_K = 323.15
