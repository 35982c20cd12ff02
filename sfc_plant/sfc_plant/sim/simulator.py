"""The slug flow crystallizer simulator: the paper's section-2 dynamic model, vectorised
(docs/model.md describes the model and where it departs from the paper and the authors' code).

Step of length dt (``PlantParams.dt_s``, default 5 s), in this order (operator splitting as in the
paper's Algorithm 1, explicit in the coupling):

1. Hydrodynamics for the current flows (cached while the flows do not change), see
   :mod:`.hydro`.
2. Advance every slug with its local velocity, z <- z + dt v(z) (explicit Euler, order preserving
   because v increases with z). Slugs with z >= L leave the tube *before* their state update
   (paper) and become the outlet record; if several leave, the last of them (the youngest) is the
   outlet slug; if none leaves, the previous record is held.
3. Heat exchange of each remaining slug with the TM volume that holds its new position
   (paper: dT/dt = U A (T_TM - T)/(m c_p)). The ODE is linear with T_TM frozen over the step, so
   it is integrated exactly: T <- T_TM + (T - T_TM) exp(-U A dt/(m c_p)). (Explicit Euler has
   U A dt/(m c_p) = 4 U dt/(rho c_p d_i) = 1.39 at dt = 5 s and would overshoot T_TM.) The heat
   E = m c_p (T_new - T_old) taken from the TM is split over the TM volumes the slug passed during
   the step in proportion to the distance travelled in each (paper's Qdot_k equations), so energy
   leaving the slugs is exactly the energy entering the TM (to round-off).
4. Growth with G(c, T) of the start of the step (size-independent, no nucleation, no dissolution:
   G = 0 for dS <= 0). Growth is applied lazily: a slug keeps its cumulative growth ``cum`` and its
   particles store L - cum, so that no particle is touched by growth. The moments mu0..mu3 of every
   slug are updated exactly, mu3 <- mu3 + 3 g mu2 + 3 g^2 mu1 + g^3 mu0 (g = G dt) etc., and the
   concentration falls with the crystal mass gained: c <- c - rho_c k_v (mu3_new - mu3_old) /
   m_solvent (c is kg solute per kg solvent; m_solvent = m_liq / (1 + c_in) of the new slug).
5. Agglomeration, constant-time-step Monte Carlo (van Peborgh Gooch & Hounslow 1996), no
   constant-N trick. Kernel beta = beta0 G^beta1 v^beta2 [m^3/s] in the number-density form
   (events per volume and time = 1/2 beta n^2), size independent (the same for every pair).
   Particles only meet inside the same *real* slug (volume v_real from the slug length
   correlation); a simulated slug of liquid volume V holds M = V / v_real real slugs, so its event
   rate is  r = 1/2 beta N (N - M) / V  (N = number of crystals; = 1/2 beta N(N-1)/V when the
   simulated slug is one real slug). This makes the result independent of dt. Per step each slug
   draws k ~ Poisson(r dt) events; each merges a uniformly chosen pair with volume conservation
   L = (L1^3 + L2^3)^(1/3): the merged crystal takes the first slot and the second is removed by
   moving the last crystal of the slug into its slot (segments stay contiguous). mu3 is unchanged,
   mu0..mu2 are updated.
   What v is (``agg_volume_basis``): with beta0 = 2e4 (paper Table A.2, units 1/m when v is a
   volume and beta1 = beta2 = 1) only a crystal-sized v gives a plausible amount of agglomeration:
   v = slug volume yields ~1000 merges per step in the tube at the nominal point and crystals of
   millimetres. The default "mean_crystal" uses the mean crystal volume of the slug, k_v mu3/mu0 --
   the same for every pair (beta != f(L) of the pair), ~8 merges per step. "real_slug" and
   "simulated_slug" are available for comparison; docs/model.md ("Departures") compares this with
   the authors' code.
6. Tempering medium advanced over dt with the slug heat as a source, see :mod:`.tempering`.
7. A new slug enters at z = 0 with mass m_liq = rho_PM Q_PM dt, c_in, T_PM,in and seed crystals:
   lengths ~ Normal(seed_mean, seed_std) truncated to [seed_min, seed_max] (70-430 um by default;
   draws outside are rejected), drawn in vectorised batches until the crystal mass reaches
   w_cryst m_liq (the crystal that crosses the target is kept).

Outlet (:class:`Outlet`): T_PM, c and the population of the outlet slug; T_TM of the last volume;
d10/d50/d90 are number-based quantiles (linear interpolation, as numpy's default) of the outlet
population after it is reduced at random (without replacement) to the number of crystals in one real
slug, round(N v_real / V); ``psd_counts`` is the histogram of that reduced population on fixed
edges [0, psd_max_m] (crystals beyond the last edge are counted in the last bin). The reduction
uses a second generator owned by the simulator (spawned from the same seed), drawn once per outlet
slug, so the plant's dynamics do not depend on how often it is sampled. Before the first slug has
left the tube the outlet holds T_PM,in, c_in of the first inputs and an empty population
(particle_count 0, d10/d50/d90 NaN) -- the only case with NaN, flagged by particle_count == 0.

Data layout: slugs in creation order in preallocated arrays [s_lo, s_hi) (oldest first), particles in
one flat array, each slug owning the contiguous segment [pstart, pend). Leaving slugs just move s_lo;
buffers are compacted when their end is reached and doubled only if more than half full, so memory
stays flat. No Python loop over slugs or particles in a step; the only loop is over agglomeration
"rounds" (one event per slug per round, as many rounds as the largest event count of the step).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

from sfc_contract.narx import OUTPUT_NAMES

from .hydro import Hydro, hydrodynamics
from .params import PlantInputs, PlantParams
from .tempering import TemperingMedium

__all__ = ["Simulator", "Outlet", "solubility", "growth_rate"]

STATE_FORMAT = "sfc-sim-state"
STATE_VERSION = 2          # 2: .npz arrays + one JSON document (1 was a pickle, refused)
_ZIP_MAGIC = b"PK\x03\x04"
_PICKLE_MAGIC = b"\x80"


def solubility(params: PlantParams, t_k):
    """c* [kg/kg] = a exp(b T[degC])."""
    return params.solubility_a_kgkg * np.exp(params.solubility_b_perc * (np.asarray(t_k) - 273.15))


def growth_rate(params: PlantParams, c, t_k):
    """G [m/s] = k dS^2 tanh(g/dS) for dS > 0, else 0 (no dissolution)."""
    cs = solubility(params, t_k)
    ds = (np.asarray(c) - cs) / cs
    pos = ds > 0.0
    dsp = np.where(pos, ds, 1.0)
    return np.where(pos, params.growth_k_ms * dsp * dsp * np.tanh(params.growth_g / dsp), 0.0)


@dataclass(frozen=True, eq=False)
class Outlet:
    """Outlet measurement at time t_s (SI units)."""

    t_s: float
    t_pm_k: float
    t_tm_k: float
    c_pm_kgkg: float
    d10_m: float
    d50_m: float
    d90_m: float
    particle_count: int
    psd_edges_m: np.ndarray
    psd_counts: np.ndarray

    def y(self) -> np.ndarray:
        """NARX output vector in sfc_contract.narx.OUTPUT_NAMES order (t_pm_k, t_tm_k, c_pm_kgkg,
        d10_m, d50_m, d90_m)."""
        return np.array([getattr(self, n) for n in OUTPUT_NAMES])

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_SLUG_F = ("z", "m_liq", "m_solv", "v_liq", "v_real", "area", "decay", "c", "t", "cum",
           "mu0", "mu1", "mu2", "mu3")
#: the per-slug fields of the state (get_state's ``slugs``), in order
SLUG_FIELDS = _SLUG_F


class Simulator:
    """The SFC plant. ``Simulator(params, seed)`` owns ``np.random.Generator``s seeded with ``seed``."""

    def __init__(self, params: Optional[PlantParams] = None, seed: int = 0):
        self.params = params if params is not None else PlantParams()
        self.seed = int(seed)
        ss = np.random.SeedSequence(self.seed)
        c_dyn, c_meas = ss.spawn(2)
        self.rng = np.random.Generator(np.random.PCG64(c_dyn))        # plant dynamics
        self.rng_meas = np.random.Generator(np.random.PCG64(c_meas))  # outlet reduction
        p = self.params
        self.tm = TemperingMedium(p)
        self.time_s = 0.0
        self.step_count = 0
        self._alloc_slugs(256)
        self._alloc_particles(1 << 18)
        self._hydro_key = None
        self._hydro: Optional[Hydro] = None
        self._dep = np.zeros(self.tm.n)
        self.psd_edges_m = np.linspace(0.0, p.psd_max_m, p.psd_bins + 1)
        accept, _, _, e3 = p.seed_moments_m()
        self._seed_accept = accept                                   # of the rejection sampling
        self._seed_mass_mean = p.rho_cryst_kgm3 * p.k_v * e3         # mean mass of a seed crystal
        # outlet record (raw, the slug that left last)
        self._out_set = False
        self._out_t_pm = float("nan")
        self._out_c = float("nan")
        self._out_l = np.empty(0)
        self._out_ratio = 0.0
        self._out_version = 0
        self._meas_version = -1
        self._meas_cache = None
        # ledgers [J]
        self.pm_h_in_j = 0.0       # enthalpy (m c_p T) of slugs entering
        self.pm_h_out_j = 0.0      # enthalpy of slugs leaving
        self.pm_heat_gain_j = 0.0  # heat received by slugs from the TM (sum of m c_p dT)
        self.n_agg_events = 0
        self.last_inputs: Optional[PlantInputs] = None

    # ------------------------------------------------------------------ buffers
    def _alloc_slugs(self, cap):
        self._scap = cap
        for f in _SLUG_F:
            setattr(self, "_s_" + f, np.full(cap, 0.0))   # touched: resident from the start
        self._s_pstart = np.zeros(cap, dtype=np.int64)
        self._s_pend = np.zeros(cap, dtype=np.int64)
        self.s_lo = 0
        self.s_hi = 0

    def _alloc_particles(self, cap):
        self._pcap = cap
        self._pl = np.full(cap, 0.0)   # touched now, so RSS does not creep as it fills
        self.p_hi = 0

    def _ensure_slug_room(self):
        if self.s_hi < self._scap:
            return
        lo, hi = self.s_lo, self.s_hi
        n = hi - lo
        cap = self._scap * 2 if n > self._scap // 2 else self._scap
        for f in ("_s_" + f for f in _SLUG_F + ("pstart", "pend")):
            old = getattr(self, f)
            new = np.zeros(cap, dtype=old.dtype)
            new[:n] = old[lo:hi]
            setattr(self, f, new)
        self._scap = cap
        self.s_lo, self.s_hi = 0, n

    def _ensure_particle_room(self, k):
        if self.p_hi + k <= self._pcap:
            return
        lo, hi = self.s_lo, self.s_hi
        p_lo = int(self._s_pstart[lo]) if hi > lo else self.p_hi
        n = self.p_hi - p_lo
        cap = self._pcap
        while n + k > cap // 2:
            cap *= 2
        if cap != self._pcap:
            new = np.zeros(cap)
            new[:n] = self._pl[p_lo:self.p_hi]
            self._pl = new
            self._pcap = cap
        else:
            self._pl[:n] = self._pl[p_lo:self.p_hi].copy()
        self._s_pstart[lo:hi] -= p_lo
        self._s_pend[lo:hi] -= p_lo
        self.p_hi = n

    # ------------------------------------------------------------------ hydrodynamics
    def hydro(self, u: PlantInputs) -> Hydro:
        key = (u.q_pm_m3s, u.q_air_m3s)
        if key != self._hydro_key:
            self._hydro = hydrodynamics(self.params, u)
            self._hydro_key = key
        return self._hydro

    # ------------------------------------------------------------------ properties
    @property
    def n_slugs(self) -> int:
        return self.s_hi - self.s_lo

    @property
    def n_particles(self) -> int:
        return int(self._s_mu0[self.s_lo:self.s_hi].sum())

    @property
    def tm_temperature_k(self) -> np.ndarray:
        return self.tm.t.copy()

    def slugs(self) -> dict:
        """Copy of the per-slug state (oldest first): z, m_liq, c, t, mu0..mu3, ..."""
        sl = slice(self.s_lo, self.s_hi)
        out = {f: getattr(self, "_s_" + f)[sl].copy() for f in _SLUG_F}
        out["pstart"] = self._s_pstart[sl].copy()
        out["pend"] = self._s_pend[sl].copy()
        return out

    def slug_particles(self, i: int) -> np.ndarray:
        """Actual crystal lengths [m] of slug i (0 = oldest in the tube)."""
        j = self.s_lo + i
        if not 0 <= i < self.n_slugs:
            raise IndexError(f"slug index {i} outside 0..{self.n_slugs - 1}")
        return self._pl[self._s_pstart[j]:self._s_pend[j]] + self._s_cum[j]

    def energy_ledger(self) -> dict:
        """Cumulative energy flows [J] of the process and tempering media."""
        return dict(pm_h_in_j=self.pm_h_in_j, pm_h_out_j=self.pm_h_out_j,
                    pm_heat_gain_j=self.pm_heat_gain_j,
                    pm_h_tube_j=float(np.sum(self._s_m_liq[self.s_lo:self.s_hi] * self._s_t[self.s_lo:self.s_hi])
                                      * self.params.cp_pm_jkgk),
                    tm_slug_heat_in_j=self.tm.e_slugs_in_j, tm_adv_in_j=self.tm.e_adv_in_j,
                    tm_adv_out_j=self.tm.e_adv_out_j, tm_env_loss_j=self.tm.e_env_loss_j,
                    tm_content_j=self.tm.energy_content_j())

    # ------------------------------------------------------------------ stepping
    def advance(self, u: PlantInputs, duration_s: float) -> Outlet:
        """Run int(round(duration_s / dt)) steps under the inputs u; return the outlet at the end."""
        if not isinstance(u, PlantInputs):
            raise TypeError(f"advance: u must be PlantInputs, got {type(u).__name__}")
        d = float(duration_s)
        if not math.isfinite(d) or d < 0.0:
            raise ValueError(f"advance: duration_s = {duration_s!r} must be finite and >= 0")
        n = int(round(d / self.params.dt_s))
        if self.last_inputs is None and not self._out_set:
            self._out_t_pm = u.t_pm_in_k
            self._out_c = u.c_in_kgkg
        self.last_inputs = u
        for _ in range(n):
            self._step(u)
        return self.outlet()

    def _step(self, u: PlantInputs) -> None:
        p = self.params
        dt = p.dt_s
        h = self.hydro(u)
        tm = self.tm
        lo, hi = self.s_lo, self.s_hi
        if hi > lo:
            z0 = self._s_z[lo:hi]
            z1 = z0 + dt * h.velocity(z0)
            n_exit = int(np.count_nonzero(z1 >= p.length_m))
            if n_exit:
                self._record_exit(lo, lo + n_exit)
                lo += n_exit
                self.s_lo = lo
                z0 = z0[n_exit:]
                z1 = z1[n_exit:]
        if hi > lo:
            sl = slice(lo, hi)
            # ---- heat exchange (exact for frozen T_TM) and split over the passed TM volumes
            dz = tm.dz
            ntm = tm.n
            k1 = np.minimum((z1 * (1.0 / dz)).astype(np.int64), ntm - 1)
            k0 = np.minimum((z0 * (1.0 / dz)).astype(np.int64), ntm - 1)
            t_old = self._s_t[sl]
            t_tm = tm.t[k1]
            t_new = t_tm + (t_old - t_tm) * self._s_decay[sl]
            e_slug = self._s_m_liq[sl] * p.cp_pm_jkgk * (t_new - t_old)   # J into each slug
            self.pm_heat_gain_j += float(e_slug.sum())
            q = -e_slug / (z1 - z0)                                        # J/m to the TM
            same = k0 == k1
            edges = tm.edges
            first = np.where(same, -e_slug, q * (edges[k0 + 1] - z0))
            last = np.where(same, 0.0, q * (z1 - edges[k1]))
            mid = np.where(same, 0.0, q * dz)
            dep = np.bincount(k0, weights=first, minlength=ntm)
            dep += np.bincount(k1, weights=last, minlength=ntm)
            dmid = np.bincount(k0 + 1, weights=mid, minlength=ntm + 1)
            dmid -= np.bincount(k1, weights=mid, minlength=ntm + 1)
            dep += np.cumsum(dmid[:ntm])
            # ---- growth (start-of-step c, T), exact moment update, exact solute balance
            c = self._s_c[sl]
            g = growth_rate(p, c, t_old) * dt
            mu0 = self._s_mu0[sl]
            mu1 = self._s_mu1[sl]
            mu2 = self._s_mu2[sl]
            dmu3 = g * (3.0 * mu2 + g * (3.0 * mu1 + g * mu0))
            self._s_mu3[sl] += dmu3
            self._s_mu2[sl] = mu2 + g * (2.0 * mu1 + g * mu0)
            self._s_mu1[sl] = mu1 + g * mu0
            self._s_cum[sl] += g
            self._s_c[sl] = c - (p.rho_cryst_kgm3 * p.k_v) * dmu3 / self._s_m_solv[sl]
            self._s_t[sl] = t_new
            self._s_z[sl] = z1
            # ---- agglomeration
            if p.agglomeration and p.agg_beta0 > 0.0:
                self._agglomerate(lo, hi, g * (1.0 / dt))
            tm.advance(dt, u.q_tm_m3s, u.t_tm_in_k, dep)
        else:
            self._dep[:] = 0.0
            tm.advance(dt, u.q_tm_m3s, u.t_tm_in_k, self._dep)
        self._new_slug(u, h)
        self.time_s = (self.step_count + 1) * dt
        self.step_count += 1

    def _agglomerate(self, lo, hi, grow):
        p = self.params
        n = self._s_mu0[lo:hi]
        v_liq = self._s_v_liq[lo:hi]
        if p.agg_volume_basis == "mean_crystal":
            vk = p.k_v * self._s_mu3[lo:hi] / np.maximum(n, 1.0)
        elif p.agg_volume_basis == "real_slug":
            vk = self._s_v_real[lo:hi]
        else:
            vk = v_liq
        beta = p.agg_beta0 * grow ** p.agg_beta1 * vk ** p.agg_beta2
        m_real = v_liq / self._s_v_real[lo:hi]
        rate = 0.5 * beta * n * np.maximum(n - m_real, 0.0) / v_liq
        rate[n < 2.0] = 0.0
        k = self.rng.poisson(rate * p.dt_s)
        idx = np.flatnonzero(k)
        if idx.size == 0:
            return
        k = k[idx]
        idx = idx + lo
        pl = self._pl
        rng = self.rng
        while idx.size:
            start = self._s_pstart[idx]
            cnt = self._s_pend[idx] - start
            ok = cnt >= 2
            if not ok.all():
                idx, k, start, cnt = idx[ok], k[ok], start[ok], cnt[ok]
                if idx.size == 0:
                    break
            r = rng.random((2, idx.size))
            i1 = (r[0] * cnt).astype(np.int64)
            i2 = (r[1] * (cnt - 1)).astype(np.int64)
            i2 += i2 >= i1
            i1 += start
            i2 += start
            cum = self._s_cum[idx]
            la = pl[i1] + cum
            lb = pl[i2] + cum
            lnew = np.cbrt(la * la * la + lb * lb * lb)
            self._s_mu0[idx] -= 1.0
            self._s_mu1[idx] += lnew - la - lb
            self._s_mu2[idx] += lnew * lnew - la * la - lb * lb
            pl[i1] = lnew - cum
            last = start + cnt - 1
            pl[i2] = pl[last]
            self._s_pend[idx] = last
            self.n_agg_events += int(idx.size)
            k -= 1
            keep = k > 0
            idx = idx[keep]
            k = k[keep]

    def _sample_seeds(self, target_kg: float) -> np.ndarray:
        if target_kg <= 0.0:
            return np.empty(0)
        p = self.params
        rng = self.rng
        cm = p.rho_cryst_kgm3 * p.k_v
        parts = []
        total = 0.0
        need = target_kg
        lo, hi = p.seed_min_m, p.seed_max_m
        while True:
            n_est = need / self._seed_mass_mean / self._seed_accept
            n_draw = int(n_est * 1.05 + 4.0 * math.sqrt(n_est) + 8)
            x = rng.normal(p.seed_mean_m, p.seed_std_m, n_draw)
            x = x[(x >= lo) & (x <= hi)]      # truncated normal by rejection (sizes always > 0)
            cs = np.cumsum(cm * x * x * x)
            cs += total
            i = int(np.searchsorted(cs, target_kg, side="left"))
            if i < x.size:
                parts.append(x[:i + 1])
                break
            parts.append(x)
            if x.size:
                total = float(cs[-1])
            need = target_kg - total
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _new_slug(self, u: PlantInputs, h: Hydro) -> None:
        p = self.params
        dt = p.dt_s
        self._ensure_slug_room()
        v_liq = u.q_pm_m3s * dt
        m_liq = p.rho_pm_kgm3 * v_liq
        seeds = self._sample_seeds(u.w_cryst * m_liq)
        k = seeds.size
        self._ensure_particle_room(k)
        j = self.s_hi
        ps = self.p_hi
        self._pl[ps:ps + k] = seeds
        self.p_hi = ps + k
        area = 4.0 * v_liq / p.d_pm_inner_m      # pi d_i * liquid length
        self._s_z[j] = 0.0
        self._s_m_liq[j] = m_liq
        self._s_m_solv[j] = m_liq / (1.0 + u.c_in_kgkg)
        self._s_v_liq[j] = v_liq
        self._s_v_real[j] = h.v_real_m3
        self._s_area[j] = area
        self._s_decay[j] = math.exp(-p.u_pm_tm_wm2k * area * dt / (m_liq * p.cp_pm_jkgk))
        self._s_c[j] = u.c_in_kgkg
        self._s_t[j] = u.t_pm_in_k
        self._s_cum[j] = 0.0
        self._s_mu0[j] = float(k)
        if k:
            s2 = seeds * seeds
            self._s_mu1[j] = float(seeds.sum())
            self._s_mu2[j] = float(s2.sum())
            self._s_mu3[j] = float((s2 * seeds).sum())
        else:
            self._s_mu1[j] = self._s_mu2[j] = self._s_mu3[j] = 0.0
        self._s_pstart[j] = ps
        self._s_pend[j] = ps + k
        self.s_hi = j + 1
        self.pm_h_in_j += m_liq * p.cp_pm_jkgk * u.t_pm_in_k

    def _record_exit(self, a: int, b: int) -> None:
        """Slugs [a, b) leave; the last of them becomes the outlet record."""
        p = self.params
        self.pm_h_out_j += float(np.sum(self._s_m_liq[a:b] * self._s_t[a:b])) * p.cp_pm_jkgk
        j = b - 1
        self._out_set = True
        self._out_t_pm = float(self._s_t[j])
        self._out_c = float(self._s_c[j])
        self._out_l = self._pl[self._s_pstart[j]:self._s_pend[j]] + self._s_cum[j]
        self._out_ratio = float(self._s_v_real[j] / self._s_v_liq[j])
        self._out_version += 1

    # ------------------------------------------------------------------ outlet
    def _measure_population(self):
        if self._meas_version == self._out_version and self._meas_cache is not None:
            return self._meas_cache
        pop = self._out_l
        nb = self.params.psd_bins
        if pop.size == 0:
            res = (float("nan"),) * 3 + (0, np.zeros(nb))
        else:
            k = int(round(pop.size * min(self._out_ratio, 1.0)))
            k = max(k, 1)
            if k < pop.size:
                sample = pop[self.rng_meas.choice(pop.size, size=k, replace=False)]
            else:
                sample = pop
            s = np.sort(sample)
            n = s.size
            qs = []
            for q in (0.1, 0.5, 0.9):
                pos = q * (n - 1)
                i = int(math.floor(pos))
                f = pos - i
                qs.append(float(s[i] + (s[min(i + 1, n - 1)] - s[i]) * f))
            bw = self.params.psd_max_m / nb
            bins = np.minimum((s * (1.0 / bw)).astype(np.int64), nb - 1)
            counts = np.bincount(bins, minlength=nb).astype(float)
            res = (qs[0], qs[1], qs[2], int(n), counts)
        self._meas_cache = res
        self._meas_version = self._out_version
        return res

    def outlet(self) -> Outlet:
        """The current outlet measurement (same as the last ``advance`` returned)."""
        d10, d50, d90, cnt, counts = self._measure_population()
        return Outlet(t_s=float(self.time_s), t_pm_k=float(self._out_t_pm), t_tm_k=float(self.tm.t[-1]),
                      c_pm_kgkg=float(self._out_c), d10_m=d10, d50_m=d50, d90_m=d90,
                      particle_count=cnt, psd_edges_m=self.psd_edges_m.copy(), psd_counts=counts.copy())

    # ------------------------------------------------------------------ steady state
    def run_to_steady_state(self, u: PlantInputs, max_time_s: float = 20000.0, tol_k: float = 2e-3,
                            tol_c: float = 2e-5, window_s: Optional[float] = None):
        """Advance under constant u until steady state; return (Outlet, converged: bool).

        Steady means: the window means of T_PM, T_TM and c (sampled every step) of two consecutive
        windows differ by less than tol_k / tol_k / tol_c plus three standard errors of the
        difference (c carries the slug-to-slug Monte Carlo noise), and at least one PM and one TM
        residence time have passed. Window default: max(PM, TM residence time) in [100, 2000] s."""
        p = self.params
        h = self.hydro(u)
        v_tm = u.q_tm_m3s / p.a_tm_m2
        res_tm = p.length_m / v_tm if v_tm > 0 else 1e9
        res_pm = h.residence_time_s()
        if window_s is None:
            window_s = max(100.0, min(max(res_pm, res_tm), 2000.0))
        n_win = max(2, int(round(window_s / p.dt_s)))
        t_end = self.time_s + float(max_time_s)
        t_min = self.time_s + max(res_pm, min(res_tm, 5000.0))
        tol = np.array([tol_k, tol_k, tol_c])
        prev = None
        buf = np.empty((n_win, 3))
        while self.time_s < t_end - 1e-9:
            for i in range(n_win):
                self.advance(u, p.dt_s)
                buf[i] = (self._out_t_pm, self.tm.t[-1], self._out_c)
            mean = buf.mean(axis=0)
            var = buf.var(axis=0, ddof=1) / n_win
            if prev is not None and self.time_s >= t_min and self._out_set:
                se = np.sqrt(var + prev[1])
                if np.all(np.abs(mean - prev[0]) < tol + 3.0 * se):
                    return self.outlet(), True
            prev = (mean, var)
        return self.outlet(), False

    # ------------------------------------------------------------------ state
    def get_state(self, copy: bool = True) -> dict:
        """Full state as a dict of plain values and arrays (includes both generators' states).
        ``copy=False``: the arrays are views of the simulator's own, valid until it advances, and
        the particles are not gathered: ``particles`` is None and ``particle_segments`` the views of
        each slug's, in order (for a writer that copies them at once: :mod:`sfc_plant.checkpoint`)."""
        cp = np.copy if copy else np.asarray
        lo, hi = self.s_lo, self.s_hi
        starts = self._s_pstart[lo:hi]
        ends = self._s_pend[lo:hi]
        counts = ends - starts
        segments = [self._pl[s:e] for s, e in zip(starts.tolist(), ends.tolist())] if hi > lo else []
        if not copy:        # the caller gathers them (sfc_plant.checkpoint writes them in place)
            parts = None
        elif segments and counts.sum():
            parts = np.concatenate(segments)
        else:
            parts = np.empty(0)
        st = {
            "format": STATE_FORMAT, "version": STATE_VERSION,
            "params": self.params.to_dict(), "seed": self.seed,
            "time_s": self.time_s, "step_count": self.step_count,
            "rng": self.rng.bit_generator.state, "rng_meas": self.rng_meas.bit_generator.state,
            "slugs": {f: cp(getattr(self, "_s_" + f)[lo:hi]) for f in _SLUG_F},
            "slug_counts": cp(counts), "particles": parts,
            "tm_t": cp(self.tm.t),
            "tm_ledger": (self.tm.e_slugs_in_j, self.tm.e_adv_in_j, self.tm.e_adv_out_j, self.tm.e_env_loss_j),
            "pm_ledger": (self.pm_h_in_j, self.pm_h_out_j, self.pm_heat_gain_j),
            "n_agg_events": self.n_agg_events,
            "out": (self._out_set, self._out_t_pm, self._out_c, cp(self._out_l), self._out_ratio,
                    self._out_version),
            "meas": (self._meas_version, None if self._meas_cache is None else
                     tuple(cp(x) if isinstance(x, np.ndarray) else x for x in self._meas_cache)),
            "last_inputs": None if self.last_inputs is None else self.last_inputs.to_dict(),
        }
        if not copy:
            st["particle_segments"] = segments
        return st

    def set_state(self, st: dict) -> None:
        """Restore a state from :meth:`get_state` (the parameters must match)."""
        if not isinstance(st, dict) or st.get("format") != STATE_FORMAT:
            raise ValueError("set_state: not an sfc simulator state")
        if st.get("version") != STATE_VERSION:
            raise ValueError(f"set_state: state version {st.get('version')!r}, expected {STATE_VERSION}")
        if st["params"] != self.params.to_dict():
            mine = self.params.to_dict()
            diff = sorted(k for k in set(st["params"]) | set(mine) if st["params"].get(k) != mine.get(k))
            raise ValueError(f"set_state: parameters differ from this simulator's in {diff}")
        n = len(st["slug_counts"])
        cap = 256
        while cap < 2 * n + 2:
            cap *= 2
        self._alloc_slugs(cap)
        for f in _SLUG_F:
            getattr(self, "_s_" + f)[:n] = st["slugs"][f]
        counts = np.asarray(st["slug_counts"], dtype=np.int64)
        ends = np.cumsum(counts)
        self._s_pstart[:n] = ends - counts
        self._s_pend[:n] = ends
        parts = np.asarray(st["particles"], dtype=float)
        pcap = 1 << 18
        while pcap < 2 * parts.size + 2:
            pcap *= 2
        self._alloc_particles(pcap)
        self._pl[:parts.size] = parts
        self.p_hi = parts.size
        self.s_lo, self.s_hi = 0, n
        self.time_s = float(st["time_s"])
        self.step_count = int(st["step_count"])
        self.rng.bit_generator.state = st["rng"]
        self.rng_meas.bit_generator.state = st["rng_meas"]
        self.tm.t = np.array(st["tm_t"], dtype=float)
        (self.tm.e_slugs_in_j, self.tm.e_adv_in_j, self.tm.e_adv_out_j, self.tm.e_env_loss_j) = st["tm_ledger"]
        self.pm_h_in_j, self.pm_h_out_j, self.pm_heat_gain_j = st["pm_ledger"]
        self.n_agg_events = int(st["n_agg_events"])
        (self._out_set, self._out_t_pm, self._out_c, out_l, self._out_ratio, self._out_version) = st["out"]
        self._out_l = np.array(out_l, dtype=float)
        self._meas_version, mc = st["meas"]
        self._meas_cache = None if mc is None else tuple(x.copy() if isinstance(x, np.ndarray) else x for x in mc)
        li = st["last_inputs"]
        self.last_inputs = None if li is None else PlantInputs(**li)
        self._hydro_key = None

    def save_state(self, path) -> None:
        """Write the state (and parameters) to ``path`` as a plain NumPy ``.npz`` archive: every
        array as an array, everything else (format, version, parameters, generator states, scalars)
        as one JSON document in the entry ``meta``. Nothing in it is executable: :meth:`load_state`
        reads it with ``allow_pickle=False``."""
        meta, arrays = self.state_document(self.get_state())
        arrays["meta"] = np.array(json.dumps(meta, allow_nan=False, sort_keys=True))
        with open(path, "wb") as fh:     # a file object: np.savez adds no '.npz' to the name
            np.savez(fh, **arrays)

    @staticmethod
    def state_document(st: dict) -> tuple:
        """A :meth:`get_state` dict as (meta, arrays): a JSON-able dict of everything that is not an
        array, and the arrays by name (the layout of :meth:`save_state`'s archive and of the plant's
        checkpoints). :meth:`state_from_document` is its inverse."""
        out_set, out_t_pm, out_c, out_l, out_ratio, out_version = st["out"]
        meas_version, mc = st["meas"]
        meta = {
            "format": STATE_FORMAT, "version": STATE_VERSION,
            "params": st["params"], "seed": int(st["seed"]),
            "time_s": float(st["time_s"]), "step_count": int(st["step_count"]),
            "rng": st["rng"], "rng_meas": st["rng_meas"],
            "tm_ledger": [float(x) for x in st["tm_ledger"]],
            "pm_ledger": [float(x) for x in st["pm_ledger"]],
            "n_agg_events": int(st["n_agg_events"]),
            "out_set": bool(out_set), "out_version": int(out_version),
            "meas_version": int(meas_version),
            "meas_particle_count": None if mc is None else int(mc[3]),
            "last_inputs": st["last_inputs"],
        }
        arrays = {"slug_" + f: np.asarray(v, dtype=float) for f, v in st["slugs"].items()}
        arrays.update(
            slug_counts=np.asarray(st["slug_counts"], dtype=np.int64),
            tm_t=np.asarray(st["tm_t"], dtype=float),
            # may hold NaN (no outlet yet), so arrays rather than JSON numbers
            out_values=np.array([out_t_pm, out_c, out_ratio], dtype=float),
            out_l=np.asarray(out_l, dtype=float))
        if st["particles"] is not None:     # else: the caller adds them (get_state(copy=False))
            arrays["particles"] = np.asarray(st["particles"], dtype=float)
        if mc is not None:
            arrays["meas_quantiles_m"] = np.array(mc[:3], dtype=float)
            arrays["meas_counts"] = np.asarray(mc[4], dtype=float)
        return meta, arrays

    @staticmethod
    def read_state_file(path) -> dict:
        """The state dict (as :meth:`get_state` gives it) stored in ``path`` by :meth:`save_state`;
        ValueError with one line naming the file for anything else, an old pickle file included."""
        with open(path, "rb") as fh:
            head = fh.read(4)
        if head.startswith(_PICKLE_MAGIC):
            raise ValueError(f"{path}: a pickle simulator state (written by an older sfc) is not "
                             "loaded, since loading a pickle runs code from the file; save the state "
                             "again (sfc simulate --save-state FILE)")
        if head != _ZIP_MAGIC:
            raise ValueError(f"{path}: not an sfc simulator state file (expected the .npz archive "
                             "Simulator.save_state writes)")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(str(arrays.pop("meta")[()]))
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{path}: not a readable sfc simulator state file ({exc})") from None
        return Simulator.state_from_document(meta, arrays, path)

    @staticmethod
    def state_from_document(meta, arrays: dict, source) -> dict:
        """The :meth:`get_state` dict of a :meth:`state_document` (meta, arrays); ValueError with one
        line naming ``source`` for a document that is not one."""
        path = source
        if not isinstance(meta, dict) or meta.get("format") != STATE_FORMAT:
            raise ValueError(f"{path}: not an sfc simulator state file (format "
                             f"{meta.get('format') if isinstance(meta, dict) else None!r})")
        if meta.get("version") != STATE_VERSION:
            raise ValueError(f"{path}: simulator state version {meta.get('version')!r}, this sfc "
                             f"reads version {STATE_VERSION}; save the state again")
        try:
            out_t_pm, out_c, out_ratio = (float(x) for x in arrays["out_values"])
            mc = None
            if meta["meas_particle_count"] is not None:
                q = [float(x) for x in arrays["meas_quantiles_m"]]
                mc = (q[0], q[1], q[2], int(meta["meas_particle_count"]), arrays["meas_counts"])
            return {
                "format": STATE_FORMAT, "version": STATE_VERSION,
                "params": meta["params"], "seed": int(meta["seed"]),
                "time_s": float(meta["time_s"]), "step_count": int(meta["step_count"]),
                "rng": meta["rng"], "rng_meas": meta["rng_meas"],
                "slugs": {f: arrays["slug_" + f] for f in _SLUG_F},
                "slug_counts": arrays["slug_counts"], "particles": arrays["particles"],
                "tm_t": arrays["tm_t"],
                "tm_ledger": tuple(meta["tm_ledger"]), "pm_ledger": tuple(meta["pm_ledger"]),
                "n_agg_events": int(meta["n_agg_events"]),
                "out": (bool(meta["out_set"]), out_t_pm, out_c, arrays["out_l"], out_ratio,
                        int(meta["out_version"])),
                "meas": (int(meta["meas_version"]), mc),
                "last_inputs": meta["last_inputs"],
            }
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: incomplete sfc simulator state file (missing or bad {exc})") \
                from None

    @classmethod
    def load_state(cls, path) -> "Simulator":
        """A new simulator with the parameters and state stored in ``path`` (:meth:`save_state`)."""
        st = cls.read_state_file(path)
        sim = cls(PlantParams.from_dict(st["params"], source=str(path)), seed=st["seed"])
        sim.set_state(st)
        return sim
