"""Parameter set and input vector of the slug flow crystallizer (SFC) simulator.

All quantities are SI; every field name carries its unit (``_m``, ``_kgm3``, ``_wm2k`` ...).
Values are the paper's Tables A.1/A.2 unless the field comment says that a value is a modelling
choice of this implementation; docs/model.md describes the model these parameters feed.

:class:`PlantParams` is a frozen dataclass, validated in ``__post_init__``: a non-finite number,
a negative or zero length, an inconsistent geometry, a property outside physical sense, an unknown
YAML key or a value of the wrong type raises :class:`ValueError` naming the key and the value.

:class:`PlantInputs` holds the manipulated and disturbance inputs for one interval; it is
validated the same way (a negative flow, a crystal fraction outside [0, 0.5], a temperature outside
liquid water etc. are refused).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

from sfc_contract.window import FEED_C_IN_KGKG, FEED_T_PM_IN_K, FEED_T_TM_IN_K, NOMINAL_FLOWS_M3S, NOMINAL_W_CRYST
from sfc_contract.yamlio import load_yaml

__all__ = ["PlantParams", "PlantInputs"]

AGG_VOLUME_BASES = ("mean_crystal", "real_slug", "simulated_slug")


def _check_number(owner: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{owner}.{name} = {value!r}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{owner}.{name} = {value!r}: must be finite")
    return value


@dataclass(frozen=True)
class PlantParams:
    """Every geometry, property, kinetic and numerical parameter of the simulator (SI units)."""

    # --- geometry (paper Table A.1) ---
    length_m: float = 24.0                 # crystallizer length L
    d_pm_inner_m: float = 3.18e-3          # process tube inner diameter d_i
    d_pm_outer_m: float = 4.76e-3          # process tube outer diameter d_a
    d_tm_inner_m: float = 15e-3            # tempering tube inner diameter D_i
    d_tm_outer_m: float = 19e-3            # tempering tube outer diameter D_a (env. loss area)
    # --- properties (paper Table A.1) ---
    rho_pm_kgm3: float = 1000.0
    cp_pm_jkgk: float = 4186.0
    rho_tm_kgm3: float = 1000.0
    cp_tm_jkgk: float = 4186.0
    u_pm_tm_wm2k: float = 925.0            # PM -> TM heat transfer coefficient (on pi*d_i area)
    u_tm_env_wm2k: float = 8.27            # TM -> environment (on pi*D_a area)
    rho_cryst_kgm3: float = 1432.0         # L-alanine (the authors' code used 1500)
    k_v: float = math.pi / 6.0             # volume shape factor
    p_out_pa: float = 1.01e5
    t_env_k: float = 293.15
    mu_liq_pas: float = 0.6527e-3
    sigma_liq_nm: float = 0.06984
    mu_gas_pas: float = 20e-6
    contact_angle_deg: float = 72.0
    # --- hydrodynamics: Kufner/Rix/Wohlgemuth correlations ---
    # liquid slug length L_s = d_i * c1 * (1-eps0)^c2 * eps0^c3 * Re^c4 * Ca^c5,
    # eps0 = liquid volume fraction Q_PM/(Q_PM+Q_air) at the inlet, Re and Ca with the inlet
    # mixture velocity.
    slug_c1: float = 1.969
    slug_c2: float = -1.102
    slug_c3: float = -0.035
    slug_c4: float = -0.176
    slug_c5: float = -0.0605
    # Laplace pressure terms 4*sigma*cos(theta)/d_i per unit cell (implementation choice:
    # one per gas/liquid interface, a unit cell has two).
    laplace_terms_per_unit_cell: float = 2.0
    # --- kinetics (paper Table A.2) ---
    solubility_a_kgkg: float = 0.11238     # c* = a * exp(b * T[degC])
    solubility_b_perc: float = 9.0849e-3
    growth_k_ms: float = 5.857e-5          # G = k * dS^2 * tanh(g / dS), dS > 0; else 0
    growth_g: float = 0.913
    agglomeration: bool = True
    agg_beta0: float = 2e4                 # beta = beta0 * G^beta1 * v^beta2  [m^3/s]
    agg_beta1: float = 1.0
    agg_beta2: float = 1.0
    # What v is (implementation choice, see simulator module docstring):
    # "mean_crystal": mean crystal volume of the slug, k_v*mu3/mu0 [m^3] (default);
    # "real_slug": liquid volume of one real slug [m^3]; "simulated_slug": liquid volume of
    # the simulated slug [m^3]. The kernel never depends on the sizes of the colliding pair.
    agg_volume_basis: str = "mean_crystal"
    # --- seed crystals (paper Table A.2: normal, mean 250 um, std 100 um) ---
    seed_mean_m: float = 250e-6
    seed_std_m: float = 100e-6
    # Truncation of the seed normal distribution to [seed_min_m, seed_max_m] (implementation
    # choice, docs/model.md "Seed crystals"): 70-430 um = mean -/+ 1.8 std, as the authors'
    # code; symmetric, so the mean stays 250 um, and no size is ever non-positive.
    seed_min_m: float = 70e-6
    seed_max_m: float = 430e-6
    # --- numerics (implementation choices) ---
    dt_s: float = 5.0                      # process-medium time step = one simulated slug
    n_tm_volumes: int = 100                # tempering-medium finite volumes
    d_tm_m2s: float = 1.43e-7              # TM axial diffusion coefficient (thermal diffusivity of water)
    cfl_max: float = 0.9                   # max Courant number of a TM SSP-RK3 substep
    weno_eps: float = 1e-6                 # WENO-JS epsilon [K^2]
    t_tm_init_k: float = 330.0             # initial tempering temperature (as in the authors' code)
    psd_max_m: float = 1.5e-3              # outlet histogram range [0, psd_max_m]
    psd_bins: int = 75

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        owner = "PlantParams"
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "agglomeration":
                if not isinstance(v, bool):
                    raise ValueError(f"{owner}.agglomeration = {v!r}: expected true/false")
                continue
            if f.name == "agg_volume_basis":
                if v not in AGG_VOLUME_BASES:
                    raise ValueError(f"{owner}.agg_volume_basis = {v!r}: expected one of {AGG_VOLUME_BASES}")
                continue
            if f.name in ("n_tm_volumes", "psd_bins"):
                if isinstance(v, bool) or not isinstance(v, int) and not (isinstance(v, float) and v.is_integer()):
                    raise ValueError(f"{owner}.{f.name} = {v!r}: expected an integer")
                object.__setattr__(self, f.name, int(v))
                continue
            object.__setattr__(self, f.name, _check_number(owner, f.name, v))

        def need(cond: bool, name: str, what: str) -> None:
            if not cond:
                raise ValueError(f"{owner}.{name} = {getattr(self, name)!r}: {what}")

        positive = ["length_m", "d_pm_inner_m", "d_pm_outer_m", "d_tm_inner_m", "d_tm_outer_m",
                    "rho_pm_kgm3", "cp_pm_jkgk", "rho_tm_kgm3", "cp_tm_jkgk", "rho_cryst_kgm3",
                    "k_v", "p_out_pa", "mu_liq_pas", "sigma_liq_nm", "mu_gas_pas", "slug_c1",
                    "solubility_a_kgkg", "dt_s", "cfl_max", "weno_eps", "psd_max_m", "seed_mean_m",
                    "seed_min_m"]
        for name in positive:
            need(getattr(self, name) > 0.0, name, "must be > 0")
        nonneg = ["u_pm_tm_wm2k", "u_tm_env_wm2k", "growth_k_ms", "growth_g", "agg_beta0",
                  "seed_std_m", "d_tm_m2s", "laplace_terms_per_unit_cell"]
        for name in nonneg:
            need(getattr(self, name) >= 0.0, name, "must be >= 0")
        need(self.d_pm_outer_m > self.d_pm_inner_m, "d_pm_outer_m", "must exceed d_pm_inner_m")
        need(self.d_tm_inner_m > self.d_pm_outer_m, "d_tm_inner_m", "must exceed d_pm_outer_m")
        need(self.d_tm_outer_m > self.d_tm_inner_m, "d_tm_outer_m", "must exceed d_tm_inner_m")
        need(self.length_m <= 1000.0, "length_m", "must be <= 1000 m")
        need(self.d_tm_outer_m <= 1.0, "d_tm_outer_m", "must be <= 1 m (a tube, not a tank)")
        for name in ("rho_pm_kgm3", "rho_tm_kgm3"):
            need(500.0 <= getattr(self, name) <= 2000.0, name, "liquid density must be in [500, 2000] kg/m^3")
        need(1000.0 <= self.rho_cryst_kgm3 <= 5000.0, "rho_cryst_kgm3", "must be in [1000, 5000] kg/m^3")
        for name in ("cp_pm_jkgk", "cp_tm_jkgk"):
            need(500.0 <= getattr(self, name) <= 10000.0, name, "must be in [500, 10000] J/(kg K)")
        need(self.k_v <= 1.0, "k_v", "must be <= 1")
        need(1e4 <= self.p_out_pa <= 1e7, "p_out_pa", "must be in [1e4, 1e7] Pa")
        for name in ("t_env_k", "t_tm_init_k"):
            need(250.0 <= getattr(self, name) <= 400.0, name, "must be in [250, 400] K")
        need(0.0 <= self.contact_angle_deg < 90.0, "contact_angle_deg", "must be in [0, 90) degrees")
        need(self.cfl_max <= 1.4, "cfl_max", "must be <= 1.4 (SSP-RK3/WENO5 stability)")
        need(self.n_tm_volumes >= 10, "n_tm_volumes", "must be >= 10")
        need(self.n_tm_volumes <= 100000, "n_tm_volumes", "must be <= 100000")
        need(self.psd_bins >= 1, "psd_bins", "must be >= 1")
        need(self.dt_s <= 600.0, "dt_s", "must be <= 600 s")
        need(self.seed_mean_m < 0.01, "seed_mean_m", "must be < 1 cm")
        need(self.seed_max_m > self.seed_min_m, "seed_max_m", "must exceed seed_min_m")
        need(self.seed_max_m < 0.01, "seed_max_m", "must be < 1 cm")
        need(self.seed_min_m <= self.seed_mean_m <= self.seed_max_m, "seed_mean_m",
             f"must lie in the seed window [seed_min_m, seed_max_m] = [{self.seed_min_m!r}, {self.seed_max_m!r}]")
        frac = self.seed_moments_m()[0]
        need(frac >= 0.01, "seed_min_m",
             f"the seed window [{self.seed_min_m!r}, {self.seed_max_m!r}] m holds {frac:.3g} of the normal "
             f"distribution ({self.seed_mean_m!r}, {self.seed_std_m!r}); it must hold at least 0.01")
        need(self.agg_beta1 >= 0.0, "agg_beta1", "must be >= 0")

    # ------------------------------------------------------------------ io
    def to_dict(self) -> dict:
        """Plain dict of every field (YAML/JSON-serialisable)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "dict") -> "PlantParams":
        """Build from a (partial) mapping; missing keys take the defaults, unknown keys raise."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: expected a mapping of parameter names to values, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise ValueError(f"{source}: unknown parameter {key!r} (value {data[key]!r}); "
                                 f"known: {', '.join(sorted(known))}")
        try:
            return cls(**dict(data))
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def from_yaml(cls, path) -> "PlantParams":
        """Load from a YAML file holding a flat mapping (optionally under a top-level ``plant_params`` key).

        Read strictly (:func:`sfc_contract.yamlio.load_yaml`): a missing file, malformed YAML, a
        duplicate key or an empty document raise ValueError naming the file (and the line)."""
        data = load_yaml(path, what="model parameters")
        if isinstance(data, Mapping) and set(data.keys()) == {"plant_params"}:
            data = data["plant_params"]
        return cls.from_dict(data, source=str(path))

    def to_yaml(self, path) -> None:
        import yaml

        with open(path, "w", encoding="utf-8") as fh:
            yaml.safe_dump(self.to_dict(), fh, sort_keys=False)

    def replace(self, **changes) -> "PlantParams":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ seed distribution
    def seed_moments_m(self) -> tuple:
        """(P, E[L], E[L^2], E[L^3]) of the seed sizes: the normal distribution (seed_mean_m,
        seed_std_m) truncated to [seed_min_m, seed_max_m]; P is the probability mass of the normal
        inside the window (the acceptance of the rejection sampling)."""
        m, s, lo, hi = self.seed_mean_m, self.seed_std_m, self.seed_min_m, self.seed_max_m
        if s == 0.0:
            return (1.0, m, m * m, m ** 3)
        a, b = (lo - m) / s, (hi - m) / s
        c = 1.0 / math.sqrt(2.0 * math.pi)
        pdf_a, pdf_b = c * math.exp(-0.5 * a * a), c * math.exp(-0.5 * b * b)
        z = 0.5 * (math.erf(b / math.sqrt(2.0)) - math.erf(a / math.sqrt(2.0)))
        if z <= 0.0:
            return (0.0, math.nan, math.nan, math.nan)
        # raw moments of the standard normal truncated to [a, b]:
        # M_k = (k-1) M_(k-2) - (b^(k-1) pdf(b) - a^(k-1) pdf(a)) / Z
        m0 = 1.0
        m1 = -(pdf_b - pdf_a) / z
        m2 = m0 - (b * pdf_b - a * pdf_a) / z
        m3 = 2.0 * m1 - (b * b * pdf_b - a * a * pdf_a) / z
        e1 = m + s * m1
        e2 = m * m + 2.0 * m * s * m1 + s * s * m2
        e3 = m ** 3 + 3.0 * m * m * s * m1 + 3.0 * m * s * s * m2 + s ** 3 * m3
        return (z, e1, e2, e3)

    # ------------------------------------------------------------------ derived geometry
    @property
    def a_pm_m2(self) -> float:
        """Process tube cross-section pi/4 d_i^2."""
        return math.pi / 4.0 * self.d_pm_inner_m ** 2

    @property
    def a_tm_m2(self) -> float:
        """Tempering annulus cross-section pi/4 (D_i^2 - d_a^2)."""
        return math.pi / 4.0 * (self.d_tm_inner_m ** 2 - self.d_pm_outer_m ** 2)


@dataclass(frozen=True)
class PlantInputs:
    """Inputs held constant over an interval (SI units).

    q_pm_m3s, q_air_m3s, q_tm_m3s: volume flows of process medium, air (at inlet conditions) and
    tempering medium; w_cryst: seed crystal mass fraction of the inlet flow; c_in_kgkg: inlet
    concentration (kg solute / kg solvent); t_pm_in_k, t_tm_in_k: inlet temperatures.
    """

    q_pm_m3s: float
    q_air_m3s: float
    q_tm_m3s: float
    w_cryst: float
    c_in_kgkg: float = FEED_C_IN_KGKG
    t_pm_in_k: float = FEED_T_PM_IN_K
    t_tm_in_k: float = FEED_T_TM_IN_K

    def __post_init__(self) -> None:
        owner = "PlantInputs"
        for f in fields(self):
            object.__setattr__(self, f.name, _check_number(owner, f.name, getattr(self, f.name)))

        def need(cond: bool, name: str, what: str) -> None:
            if not cond:
                raise ValueError(f"{owner}.{name} = {getattr(self, name)!r}: {what}")

        # physical sense for a 3.18 mm tube (not the operating window, which is wider-than-MPC-safe)
        need(self.q_pm_m3s > 0.0, "q_pm_m3s", "process medium flow must be > 0")
        need(self.q_pm_m3s <= 1e-5, "q_pm_m3s", "process medium flow must be <= 1e-5 m^3/s (600 mL/min)")
        need(self.q_air_m3s > 0.0, "q_air_m3s", "air flow must be > 0 (no slug flow without gas)")
        need(self.q_air_m3s <= 1e-5, "q_air_m3s", "air flow must be <= 1e-5 m^3/s (600 mL/min)")
        need(self.q_tm_m3s >= 0.0, "q_tm_m3s", "tempering flow must be >= 0")
        need(self.q_tm_m3s <= 1e-4, "q_tm_m3s", "tempering flow must be <= 1e-4 m^3/s (6 L/min)")
        need(0.0 <= self.w_cryst <= 0.5, "w_cryst", "crystal mass fraction must be in [0, 0.5]")
        need(0.0 < self.c_in_kgkg <= 1.0, "c_in_kgkg", "concentration must be in (0, 1] kg/kg")
        for name in ("t_pm_in_k", "t_tm_in_k"):
            need(273.15 <= getattr(self, name) <= 373.15, name, "must be liquid water, 273.15..373.15 K")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def nominal(cls, **changes) -> "PlantInputs":
        """The nominal point (sfc_contract.window: 20 / 20 / 600 mL/min, w_cryst 0.01) with the
        fixed inlet conditions."""
        base = dict(NOMINAL_FLOWS_M3S, w_cryst=NOMINAL_W_CRYST)
        base.update(changes)
        return cls(**base)
