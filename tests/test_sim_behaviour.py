"""Simulator behaviour: no numerical diffusion, physical directions, steady state, variability,
determinism and exact state save/restore."""
import numpy as np
import pytest

from sfc_contract.units import M3S_PER_ML_MIN
from sfc_plant.sim import Outlet, PlantInputs, PlantParams, Simulator


def _series(sim, u, n, attr):
    return np.array([getattr(sim.advance(u, sim.params.dt_s), attr) for _ in range(n)])


def _arrival(values, times, lo, hi):
    """Time at which the series leaves lo and the set of distinct values seen."""
    idx = np.flatnonzero(values != lo)
    return times[idx[0]], set(np.unique(values).tolist())


@pytest.mark.parametrize("what", ["c", "t"])
def test_step_arrives_as_a_step(what):
    """A step in the inlet concentration (no crystals) or temperature (no heat exchange) leaves
    the tube as a step one residence time later: each outlet value is either the old or the new
    one, with no intermediate values."""
    if what == "c":
        p = PlantParams()
        u0 = PlantInputs.nominal(w_cryst=0.0, c_in_kgkg=0.19)
        u1 = PlantInputs.nominal(w_cryst=0.0, c_in_kgkg=0.17)
        attr, lo, hi = "c_pm_kgkg", 0.19, 0.17
    else:
        p = PlantParams(u_pm_tm_wm2k=0.0)
        u0 = PlantInputs.nominal(t_pm_in_k=323.15)
        u1 = PlantInputs.nominal(t_pm_in_k=313.15)
        attr, lo, hi = "t_pm_k", 323.15, 313.15
    sim = Simulator(p, seed=0)
    sim.advance(u0, 600.0)
    t_step = sim.time_s
    vals = _series(sim, u1, 120, attr)
    times = t_step + p.dt_s * np.arange(1, 121)
    t_arr, seen = _arrival(vals, times, lo, hi)
    assert seen == {lo, hi}
    first = np.flatnonzero(vals == hi)[0]
    assert np.all(vals[:first] == lo) and np.all(vals[first:] == hi)
    res = sim.hydro(u1).residence_time_s()
    assert abs((t_arr - t_step) - res) <= 2 * p.dt_s


def test_concentration_step_with_crystals_is_sharp():
    sim = Simulator(PlantParams(), seed=0)
    u0 = PlantInputs.nominal()
    sim.advance(u0, 800.0)
    vals = _series(sim, PlantInputs.nominal(c_in_kgkg=0.17), 100, "c_pm_kgkg")
    jumps = np.abs(np.diff(vals))
    k = int(np.argmax(jumps))
    before, after = vals[: k + 1].mean(), vals[k + 1:].mean()
    assert abs(after - before) > 0.005
    assert jumps[k] > 0.8 * abs(after - before)   # the whole change within one step
    others = np.delete(jumps, k)
    assert others.max() < 0.1 * jumps[k]


def _steady(u, seed=0, p=None):
    sim = Simulator(p or PlantParams(), seed=seed)
    out, ok = sim.run_to_steady_state(u)
    assert ok
    ys = np.array([sim.advance(u, 50.0).y() for _ in range(6)])
    return ys.mean(axis=0)


def test_physical_directions():
    M = M3S_PER_ML_MIN
    base = _steady(PlantInputs(20 * M, 20 * M, 600 * M, 0.01))
    hot = _steady(PlantInputs(20 * M, 20 * M, 600 * M, 0.01, t_tm_in_k=328.15))
    more_tm = _steady(PlantInputs(20 * M, 20 * M, 1000 * M, 0.01))
    more_pm = _steady(PlantInputs(40 * M, 20 * M, 600 * M, 0.01))
    more_air = _steady(PlantInputs(20 * M, 40 * M, 600 * M, 0.01))
    # hotter tempering medium -> hotter outlet, less crystal growth (higher c)
    assert hot[0] > base[0] + 1.0 and hot[1] > base[1] + 1.0 and hot[2] > base[2]
    # more tempering flow (inlet 323 K, hotter than the environment) -> warmer outlet
    assert more_tm[0] > base[0] and more_tm[1] > base[1]
    # more process flow -> shorter residence, less growth: higher c, smaller crystals
    assert more_pm[2] > base[2] and more_pm[4] < base[4]
    # more air -> faster slugs, shorter residence: less growth
    assert more_air[2] > base[2]
    # everything cools on the way: outlet below the inlet, above the environment
    assert 293.15 < base[0] < 323.15 and base[2] < 0.19


def test_reaches_steady_state_and_stays():
    sim = Simulator(PlantParams(), seed=0)
    u = PlantInputs.nominal()
    out, ok = sim.run_to_steady_state(u)
    assert ok and sim.time_s < 6000
    later = sim.advance(u, 1000.0)
    assert abs(later.t_pm_k - out.t_pm_k) < 0.01 and abs(later.t_tm_k - out.t_tm_k) < 0.01
    assert abs(later.c_pm_kgkg - out.c_pm_kgkg) < 1e-3
    assert 200e-6 < later.d50_m < 600e-6


def test_variability_larger_at_low_crystal_fraction():
    stds = {}
    for w in (0.001, 0.01):
        vals = []
        for seed in (0, 1):
            sim = Simulator(PlantParams(), seed=seed)
            u = PlantInputs.nominal(w_cryst=w)
            sim.run_to_steady_state(u)
            vals.append(_series(sim, u, 100, "d90_m"))
        stds[w] = np.mean([v.std() for v in vals])
    assert stds[0.001] > 1.5 * stds[0.01], stds


def _trajectory(sim, n=30):
    us = [PlantInputs.nominal(), PlantInputs.nominal(q_pm_m3s=35 * M3S_PER_ML_MIN, w_cryst=0.003)]
    out = []
    for k in range(n):
        o = sim.advance(us[(k // 10) % 2], 50.0)
        out.append(np.concatenate([o.y(), [o.particle_count], o.psd_counts]))
    return np.array(out)


def test_deterministic_with_seed():
    a = _trajectory(Simulator(PlantParams(), seed=7))
    b = _trajectory(Simulator(PlantParams(), seed=7))
    c = _trajectory(Simulator(PlantParams(), seed=8))
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(a[-10:], c[-10:])


def test_state_save_restore_reproduces_continuation(tmp_path):
    sim = Simulator(PlantParams(), seed=3)
    _trajectory(sim, 12)
    f = tmp_path / "state.npz"
    sim.save_state(f)
    mem = sim.get_state()
    cont = _trajectory(sim, 20)
    restored = Simulator.load_state(f)
    assert restored.time_s == mem["time_s"]
    assert np.array_equal(_trajectory(restored, 20), cont, equal_nan=True)
    other = Simulator(PlantParams(), seed=99)
    other.set_state(mem)
    assert np.array_equal(_trajectory(other, 20), cont, equal_nan=True)
    with pytest.raises(ValueError, match="parameters differ"):
        Simulator(PlantParams(dt_s=2.0)).set_state(mem)


def test_state_file_is_plain_data_with_a_schema_version(tmp_path):
    """An .npz archive of plain arrays and one JSON document: it loads with allow_pickle=False,
    every array is numeric, and a state with no outlet yet (NaN quantities) restores too."""
    import json

    fresh = Simulator(PlantParams(), seed=5)
    fresh.outlet()                                    # a measurement cache with NaN quantiles
    f = tmp_path / "fresh"                            # no '.npz' added to the name given
    fresh.save_state(f)
    assert f.read_bytes()[:4] == b"PK\x03\x04"
    with np.load(f, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"][()]))
        assert all(z[k].dtype.kind in "fiu" for k in z.files if k != "meta")
    assert (meta["format"], meta["version"]) == ("sfc-sim-state", 2)
    assert meta["params"] == PlantParams().to_dict() and meta["seed"] == 5
    restored = Simulator.load_state(f)
    assert np.array_equal(_trajectory(restored, 15), _trajectory(fresh, 15), equal_nan=True)


def test_old_pickle_and_foreign_state_files_are_refused_without_running_them(tmp_path):
    import pickle

    marker = tmp_path / "ran"

    class Payload:                # what an old (or a crafted) pickle can do when it is loaded
        def __reduce__(self):
            return (open, (str(marker), "w"))

    old = tmp_path / "old.pkl"
    old.write_bytes(pickle.dumps({"format": "sfc-sim-state", "version": 1, "x": Payload()}))
    with pytest.raises(ValueError) as err:
        Simulator.load_state(old)
    text = str(err.value)
    assert text.startswith(f"{old}: a pickle simulator state") and "\n" not in text
    assert "sfc simulate --save-state" in text
    assert not marker.exists()
    junk = tmp_path / "junk.npz"
    junk.write_text("t_s,x\n")
    with pytest.raises(ValueError, match=f"^{junk}: not an sfc simulator state file"):
        Simulator.load_state(junk)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match=f"^{other}: not a readable sfc simulator state file"):
        Simulator.load_state(other)


def test_outlet_fields_and_histogram():
    sim = Simulator(PlantParams(), seed=0)
    first = sim.advance(PlantInputs.nominal(), 50.0)
    assert first.particle_count == 0 and np.isnan(first.d50_m)   # nothing has left the tube yet
    o = sim.advance(PlantInputs.nominal(), 400.0)
    assert isinstance(o, Outlet) and o.t_s == pytest.approx(450.0)
    assert o.particle_count > 5 and o.d10_m <= o.d50_m <= o.d90_m
    assert o.psd_edges_m.shape == (76,) and o.psd_counts.shape == (75,)
    assert o.psd_counts.sum() == o.particle_count
    assert o.t_tm_k == pytest.approx(sim.tm_temperature_k[-1])
    # holding: no new measurement draw while the same slug is the outlet slug
    assert sim.outlet().d90_m == o.d90_m
