"""Hydrodynamics of the segmented (slug) flow in the process tube.

One consistent definition (the correlations of Kufner, Rix and Wohlgemuth 2023), all evaluated at
the **inlet** from the current flows:

* mixture velocity  u = (Q_PM + Q_air) / A,  A = pi/4 d_i^2 (Q_air is the air volume flow at the
  inlet pressure);
* gas volume fraction  eps = Q_air / (Q_PM + Q_air), liquid fraction 1 - eps;
* Re = rho_PM u d_i / mu_L,  Ca = mu_L u / sigma;
* liquid slug length  L_s = d_i c1 (1-eps0)^c2 eps0^c3 Re^c4 Ca^c5  with eps0 = 1 - eps the LIQUID
  volume fraction Q_PM / (Q_PM + Q_air), as the correlation defines it (more liquid, longer liquid
  slugs), gas length  L_g = L_s (1-eps0)/eps0 = L_s Q_air / Q_PM, unit cell  L_uc = L_s + L_g;
* pressure drop  dp = 32 u L / d_i^2 [mu_L (1-eps) + mu_G eps]            (laminar wall friction
  of the liquid and the gas parts of the train)
  + (L / L_uc) * n_if * 4 sigma cos(theta) / d_i                          (Laplace terms, n_if
  interfaces per unit cell, ``laplace_terms_per_unit_cell``);
* linear pressure profile  p(z) = p_in - dp z / L,  p_in = p_out + dp;
* isothermal ideal-gas expansion of the gas only: Q_gas(z) = Q_air p_in / p(z), so
  v(z) = (Q_PM + Q_air p_in / p(z)) / A.

The real slug (for the outlet population reduction and the agglomeration confinement) is the
liquid slug of length L_s: its liquid volume is  V_real = L_s A.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import PlantInputs, PlantParams

__all__ = ["Hydro", "hydrodynamics", "velocity"]


@dataclass(frozen=True)
class Hydro:
    u_in_ms: float          # inlet mixture velocity
    eps_gas: float          # gas volume fraction at the inlet
    re: float
    ca: float
    l_slug_m: float         # real liquid slug length
    l_gas_m: float          # real gas slug length at the inlet
    v_real_m3: float        # liquid volume of one real slug
    dp_visc_pa: float
    dp_laplace_pa: float
    dp_pa: float
    p_in_pa: float
    p_out_pa: float
    q_pm_m3s: float
    q_air_m3s: float
    a_m2: float
    length_m: float

    def velocity(self, z_m: np.ndarray) -> np.ndarray:
        """Local slug velocity v(z) [m/s] (vectorised)."""
        p = self.p_in_pa - self.dp_pa * (np.asarray(z_m) / self.length_m)
        return (self.q_pm_m3s + self.q_air_m3s * (self.p_in_pa / p)) / self.a_m2

    @property
    def eps_liq(self) -> float:
        """Liquid volume fraction at the inlet, the slug correlation's eps0."""
        return self.q_pm_m3s / (self.q_pm_m3s + self.q_air_m3s)

    def residence_time_s(self) -> float:
        """Exact residence time of a point moving with v(z) (closed-form integral of dz/v)."""
        # v(z) = (Q_PM + Q_air p_in/p)/A, p = p_in - dp z/L; dz = -(L/dp) dp
        # t = int dz / v = (A L / dp) int_{p_out}^{p_in} p / (Q_PM p + Q_air p_in) dp
        qp, qa, pin, pout = self.q_pm_m3s, self.q_air_m3s, self.p_in_pa, self.p_out_pa
        if self.dp_pa <= 0.0:
            return self.length_m * self.a_m2 / (qp + qa)
        k = qa * pin
        integral = ((pin - pout) / qp - (k / qp ** 2) * math.log((qp * pin + k) / (qp * pout + k)))
        return self.a_m2 * self.length_m / self.dp_pa * integral


def slug_length(params: PlantParams, u_ms: float, eps_liq: float) -> tuple:
    """Real liquid slug length [m] from the correlation, with Re and Ca; ``eps_liq`` is the
    correlation's eps0, the liquid volume fraction Q_PM / (Q_PM + Q_air)."""
    re = params.rho_pm_kgm3 * u_ms * params.d_pm_inner_m / params.mu_liq_pas
    ca = params.mu_liq_pas * u_ms / params.sigma_liq_nm
    ls = (params.d_pm_inner_m * params.slug_c1 * (1.0 - eps_liq) ** params.slug_c2
          * eps_liq ** params.slug_c3 * re ** params.slug_c4 * ca ** params.slug_c5)
    return ls, re, ca


def hydrodynamics(params: PlantParams, u: PlantInputs) -> Hydro:
    """All hydrodynamic quantities for the current flows."""
    a = params.a_pm_m2
    qp, qa = u.q_pm_m3s, u.q_air_m3s
    u_in = (qp + qa) / a
    eps = qa / (qp + qa)
    ls, re, ca = slug_length(params, u_in, qp / (qp + qa))
    lg = ls * qa / qp
    luc = ls + lg
    d = params.d_pm_inner_m
    dp_visc = 32.0 * u_in * params.length_m / d ** 2 * (params.mu_liq_pas * (1.0 - eps) + params.mu_gas_pas * eps)
    n_cells = params.length_m / luc
    dp_lap = (n_cells * params.laplace_terms_per_unit_cell * 4.0 * params.sigma_liq_nm
              * math.cos(math.radians(params.contact_angle_deg)) / d)
    dp = dp_visc + dp_lap
    for name, val in (("slug length", ls), ("pressure drop", dp)):
        if not math.isfinite(val) or val < 0.0:
            raise ValueError(f"hydrodynamics: {name} = {val!r} is not physical for inputs {u}")
    return Hydro(u_in_ms=u_in, eps_gas=eps, re=re, ca=ca, l_slug_m=ls, l_gas_m=lg,
                 v_real_m3=ls * a, dp_visc_pa=dp_visc, dp_laplace_pa=dp_lap, dp_pa=dp,
                 p_in_pa=params.p_out_pa + dp, p_out_pa=params.p_out_pa, q_pm_m3s=qp, q_air_m3s=qa,
                 a_m2=a, length_m=params.length_m)


def velocity(h: Hydro, z_m: np.ndarray) -> np.ndarray:
    return h.velocity(z_m)
