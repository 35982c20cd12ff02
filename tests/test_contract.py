"""sfc_contract: the ROS-free contract every package imports (names, window, units, NARX state,
scenarios, config fields) -- and that it is the only place these are defined."""
import dataclasses
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sfc_contract import config, narx, units, window
from sfc_contract.scenario import load_scenario
from sfc_contract.yamlio import load_yaml

ROOT = Path(__file__).resolve().parents[1]


def test_units_round_trip():
    assert units.ml_min_to_m3s(60.0) == pytest.approx(1e-6)
    assert units.m3s_to_ml_min(units.ml_min_to_m3s(20.0)) == pytest.approx(20.0)


def test_window_arrays_follow_the_narx_input_order():
    assert narx.INPUT_NAMES == ("q_pm_m3s", "q_tm_m3s", "q_air_m3s", "w_cryst")
    assert window.INPUT_LO[1] == pytest.approx(50 * units.M3S_PER_ML_MIN)
    assert window.INPUT_HI[1] == pytest.approx(1000 * units.M3S_PER_ML_MIN)
    assert tuple(window.INPUT_LO[[0, 2, 3]]) == pytest.approx((10 * units.M3S_PER_ML_MIN,
                                                                10 * units.M3S_PER_ML_MIN, 0.001))
    for name, (lo, hi) in window.FLOW_WINDOW_M3S.items():
        assert lo < window.NOMINAL_FLOWS_M3S[name] < hi


def test_regressor_layout_and_state_reordering():
    y = np.arange(24, dtype=float).reshape(4, 6)
    u = 100 + np.arange(16, dtype=float).reshape(4, 4)
    u_k = np.array([-1.0, -2.0, -3.0, -4.0])
    x = narx.regressor(y, u_k, u)
    assert x.shape == (narx.N_X,)
    assert np.array_equal(x[:24], y.ravel()) and np.array_equal(x[24:28], u_k)
    assert np.array_equal(x[28:], u[:3].ravel())
    # a message naming its outputs in another order is re-ordered by name
    order = [5, 4, 3, 2, 1, 0]
    names = [narx.OUTPUT_NAMES[i] for i in order]
    s = narx.NarxState.from_flat(y[:, order].ravel(), u.ravel(), 0.01, output_names=names)
    assert np.array_equal(s.y_history, y) and s.problem() is None
    assert np.array_equal(s.regressor(u_k), x)
    bad = narx.NarxState(y_history=np.where(y == 7, np.nan, y), u_history=u, w_cryst=0.01)
    assert "non-finite y_history[1] t_tm_k" in bad.problem()
    with pytest.raises(ValueError, match="y_history has 23 values"):
        narx.NarxState.from_flat(y.ravel()[:-1], u.ravel(), 0.01)


def test_case_study_1_scenario():
    s = load_scenario("case_study_1")
    assert (s.seed, s.warmup_steps, s.control_steps) == (1, 4, 150)
    p = s.plant_parameters()
    assert p["feed_schedule_times_s"] == [1950.0] and p["feed_schedule_w_cryst"] == [0.001]
    assert p["max_steps"] == 153 and p["seed"] == 1 and p["w_cryst"] == 0.01
    assert s.mpc_parameters()["d90_max_m"] == pytest.approx(6e-4)
    t = s.with_overrides(seed=5, control_steps=10, warmup_steps=None)
    assert (t.seed, t.control_steps, t.warmup_steps, t.max_steps) == (5, 10, 4, 13)


def test_every_shipped_scenario_loads():
    files = sorted((ROOT / "sfc_bringup" / "scenarios").glob("*.yaml"))
    assert files
    for f in files:
        assert load_scenario(f).name == f.stem


@pytest.mark.parametrize("text, message", [
    ("[[[", "malformed YAML at line"),
    ("", "empty document"),
    ("name: a\nseed: 1\nseed: 2\n", "duplicate key 'seed'"),
    ("name: a\nstepz: 3\n", "unknown key"),
    ("name: a\nw_cryst: 0.5\n", "outside the window"),
    ("name: a\ninitial_flows: {q_pm_m3s: 1.0, q_air_m3s: 3.3e-7, q_tm_m3s: 1.0e-5}\n", "outside the operating window"),
    ("name: a\nw_cryst_schedule: [{after_control_steps: 5, w_cryst: 0.001}, {after_control_steps: 3, w_cryst: 0.01}]\n",
     "increasing"),
    ("name: a\nwarmup_steps: 2\n", "NARX lag"),
])
def test_bad_scenario_files_are_refused_naming_the_file(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ValueError, match=message) as exc:
        load_scenario(f)
    assert str(f) in str(exc.value)


def test_unknown_scenario_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="known scenarios: .*case_study_1"):
        load_scenario("no_such_experiment")


def test_yaml_loader_names_missing_file(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        load_yaml(tmp_path / "missing.yaml")


@dataclasses.dataclass
class _Demo:
    gain: float = config.param(2.0, "a gain", lo=0.0, hi=10.0)
    mode: str = config.param("a", "a mode", choices=("a", "b"))
    steps: int = config.param(3, "steps", lo=1, hi=5)
    times: list = config.param([], "times [s]")
    m: float = config.param(None, "optional multiple (-1 = default)", ros_default=-1.0)
    hidden: int = config.param(0, "not a parameter", ros=False)


def test_config_fields_give_specs_and_checks():
    specs = {s.name: s for s in config.param_specs(_Demo)}
    assert set(specs) == {"gain", "mode", "steps", "times", "m"}
    assert specs["times"].kind == "float[]" and specs["m"].default == -1.0
    assert config.check_value(specs["gain"], 3) is None            # an integer for a double is fine
    assert "outside" in config.check_value(specs["gain"], 11.0)
    assert "not one of" in config.check_value(specs["mode"], "c")
    assert "expected int" in config.check_value(specs["steps"], 2.5)
    assert config.check_mapping(_Demo, {"gain": 1.0, "use_sim_time": True}) == []
    assert config.check_mapping(_Demo, {"gainz": 1.0}) == ["gainz: not a parameter of _Demo (did you mean 'gain'?)"]
    built = config.from_parameters(_Demo, {"gain": 4, "m": -1.0, "times": [1.0]})
    assert built.gain == 4.0 and isinstance(built.gain, float) and built.m is None and built.times == [1.0]


def _tracked_python_sources():
    out = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / p for p in out.stdout.split() if not p.startswith("tests/")]


@pytest.mark.parametrize("what, pattern, home", [
    ("the mL/min conversion", r"1e-6\s*/\s*60|/\s*6e7|1\.6666+e-08", "sfc_contract/sfc_contract/units.py"),
    ("the operating window", r"\b1000(\.0)?\s*\*\s*(ML|M3S)", "sfc_contract/sfc_contract/window.py"),
    ("the NARX output names", r"\"t_pm_k\",\s*\"t_tm_k\",\s*\"c_pm_kgkg\"", "sfc_contract/sfc_contract/narx.py"),
    ("the NARX input names", r"\"q_pm_m3s\",\s*\"q_tm_m3s\",\s*\"q_air_m3s\"", "sfc_contract/sfc_contract/narx.py"),
])
def test_defined_once(what, pattern, home):
    rx = re.compile(pattern)
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in _tracked_python_sources()
            for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if rx.search(line)]
    assert [h.rsplit(":", 1)[0] for h in hits] == [home], f"{what} defined in {hits}"
