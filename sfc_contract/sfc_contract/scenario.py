"""Experiment scenarios: one YAML file per experiment in sfc_bringup/scenarios, read by the launch
file and by ``sfc run`` alike, so both run the same experiment.

A scenario says how the plant starts, how long the run is, how the feed (w_cryst, the measured
disturbance) changes and which constraint the controller keeps. Times are counted in samples:
``warmup_steps`` samples with the plant held at its initial flows while the estimator fills its
lag-4 history, then ``control_steps`` controller answers. A w_cryst change "after n control
steps" takes effect at plant time (warmup_steps + n) * sample_time_s after step 0.

File format (SI units; every key but ``name`` optional, unknown keys refused)::

    name: case_study_1
    description: ...
    seed: 1                       # plant seed
    warmup_steps: 4
    control_steps: 150
    sample_time_s: 50.0
    lockstep_timeout_s: 10.0
    initial_flows: {q_pm_m3s: 3.33e-07, q_air_m3s: 3.33e-07, q_tm_m3s: 1.0e-05}
    w_cryst: 0.01                 # at the start
    w_cryst_schedule:             # later changes
      - {after_control_steps: 35, w_cryst: 0.001}
    d90_max_m: 6.0e-4
    mpc: {}                       # further sfc_mpc_node parameters of this experiment
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Mapping, Tuple

from . import paths
from .names import unknown_names
from .narx import LAG, SAMPLE_TIME_S
from .window import D90_MAX_M, FLOW_WINDOW_M3S, NOMINAL_FLOWS_M3S, NOMINAL_W_CRYST, W_CRYST_WINDOW
from .yamlio import load_yaml

#: the scenario ``sfc run`` and the launch file use when none is named
DEFAULT_SCENARIO = "case_study_1"


@dataclass(frozen=True)
class WCrystChange:
    after_control_steps: int
    w_cryst: float


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    seed: int = 1
    warmup_steps: int = LAG
    control_steps: int = 150
    sample_time_s: float = SAMPLE_TIME_S
    lockstep_timeout_s: float = 10.0
    initial_flows: Mapping[str, float] = field(default_factory=lambda: dict(NOMINAL_FLOWS_M3S))
    w_cryst: float = NOMINAL_W_CRYST
    w_cryst_schedule: Tuple[WCrystChange, ...] = ()
    d90_max_m: float = D90_MAX_M
    mpc: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        where = f"scenario {self.source or self.name}"
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"{where}: 'name' must be a non-empty string")
        for key in ("seed", "warmup_steps", "control_steps"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{where}: {key} = {v!r} must be a non-negative integer")
        if self.control_steps < 1:
            raise ValueError(f"{where}: control_steps must be >= 1")
        if self.warmup_steps < LAG:
            raise ValueError(f"{where}: warmup_steps = {self.warmup_steps} < {LAG} (the NARX lag)")
        for key in ("sample_time_s", "lockstep_timeout_s", "d90_max_m"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{where}: {key} = {v!r} must be a positive number")
        flows = dict(self.initial_flows)
        if set(flows) != set(FLOW_WINDOW_M3S):
            extra = sorted(set(flows) - set(FLOW_WINDOW_M3S))
            hint = f" ({unknown_names('key', extra, FLOW_WINDOW_M3S)})" if extra else ""
            raise ValueError(f"{where}: initial_flows must name exactly {sorted(FLOW_WINDOW_M3S)}, "
                             f"got {sorted(flows)}{hint}")
        for name, v in flows.items():
            lo, hi = FLOW_WINDOW_M3S[name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ValueError(f"{where}: initial_flows.{name} = {v!r} outside the operating "
                                 f"window [{lo:.6g}, {hi:.6g}] m^3/s")
        object.__setattr__(self, "initial_flows", {k: float(flows[k]) for k in FLOW_WINDOW_M3S})
        _check_w(where, "w_cryst", self.w_cryst)
        last = -1
        for change in self.w_cryst_schedule:
            _check_w(where, "w_cryst_schedule.w_cryst", change.w_cryst)
            n = change.after_control_steps
            if isinstance(n, bool) or not isinstance(n, int) or n <= last or n < 0:
                raise ValueError(f"{where}: w_cryst_schedule after_control_steps must be "
                                 f"increasing non-negative integers, got {n!r}")
            last = n
        if not isinstance(self.mpc, Mapping):
            raise ValueError(f"{where}: 'mpc' must be a mapping of sfc_mpc_node parameters")

    # -- derived -------------------------------------------------------------------------------
    @property
    def max_steps(self) -> int:
        """The plant's last published step: outlets 0 .. max_steps are warm-up plus one per
        controller answer."""
        return self.warmup_steps + self.control_steps - 1

    def feed_schedule(self) -> Tuple[list, list]:
        """(times after step 0 [s], w_cryst from then on), as the plant node takes them."""
        times = [float((self.warmup_steps + c.after_control_steps) * self.sample_time_s)
                 for c in self.w_cryst_schedule]
        return times, [float(c.w_cryst) for c in self.w_cryst_schedule]

    def with_overrides(self, **changes) -> "Scenario":
        """A copy with some fields changed (None values are ignored)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    # -- node parameters -----------------------------------------------------------------------
    def plant_parameters(self) -> Dict[str, Any]:
        """The sfc_plant parameters this scenario sets (on top of the node's parameter file)."""
        times, ws = self.feed_schedule()
        return {
            "seed": int(self.seed),
            "mode": "lockstep",
            "sample_time_s": float(self.sample_time_s),
            "lockstep_timeout_s": float(self.lockstep_timeout_s),
            "initial_state": "steady",
            "initial_q_pm_m3s": self.initial_flows["q_pm_m3s"],
            "initial_q_air_m3s": self.initial_flows["q_air_m3s"],
            "initial_q_tm_m3s": self.initial_flows["q_tm_m3s"],
            "w_cryst": float(self.w_cryst),
            "feed_schedule_times_s": times,
            "feed_schedule_w_cryst": ws,
            "max_steps": self.max_steps,
        }

    def mpc_parameters(self) -> Dict[str, Any]:
        """The sfc_mpc_node parameters this scenario sets."""
        return {"d90_max_m": float(self.d90_max_m), **dict(self.mpc)}


def _check_w(where: str, key: str, v: Any) -> None:
    lo, hi = W_CRYST_WINDOW
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise ValueError(f"{where}: {key} = {v!r} outside the window [{lo}, {hi}]")


_FIELDS = {f.name for f in dataclasses.fields(Scenario)} - {"source"}


def scenario_from_dict(doc: Any, source: str = "") -> Scenario:
    """A validated Scenario from a parsed YAML document."""
    where = f"scenario {source}" if source else "scenario"
    if not isinstance(doc, Mapping):
        raise ValueError(f"{where}: expected a mapping at the top level, got {type(doc).__name__}")
    unknown = sorted(set(doc) - _FIELDS)
    if unknown:
        raise ValueError(f"{where}: {unknown_names('key', unknown, _FIELDS)}; known: {sorted(_FIELDS)}")
    data = dict(doc)
    changes = data.get("w_cryst_schedule") or []
    if not isinstance(changes, list):
        raise ValueError(f"{where}: w_cryst_schedule must be a list")
    schedule = []
    for i, c in enumerate(changes):
        if not isinstance(c, Mapping) or set(c) != {"after_control_steps", "w_cryst"}:
            extra = sorted(set(c) - {"after_control_steps", "w_cryst"}) if isinstance(c, Mapping) else []
            hint = f" ({unknown_names('key', extra, ('after_control_steps', 'w_cryst'))})" if extra else ""
            raise ValueError(f"{where}: w_cryst_schedule[{i}] must be "
                             "{after_control_steps: N, w_cryst: W}" + hint)
        schedule.append(WCrystChange(c["after_control_steps"], c["w_cryst"]))
    data["w_cryst_schedule"] = tuple(schedule)
    if "initial_flows" in data and not isinstance(data["initial_flows"], Mapping):
        raise ValueError(f"{where}: initial_flows must be a mapping")
    if "mpc" in data and data["mpc"] is None:
        data["mpc"] = {}
    if "name" not in data:
        raise ValueError(f"{where}: 'name' is required")
    return Scenario(**data, source=source)


def scenario_path(name_or_path: str | Path) -> Path:
    """A scenario file: a path to a YAML file, or the name of one in sfc_bringup/scenarios."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        return p
    return paths.bringup_file("scenarios", f"{name_or_path}.yaml")


def load_scenario(name_or_path: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Read and validate a scenario (by name or path); ValueError names the file and the problem."""
    path = scenario_path(name_or_path)
    if not path.is_file():
        try:
            known = sorted(q.stem for q in paths.bringup_file("scenarios").glob("*.yaml"))
        except FileNotFoundError:
            known = []
        raise ValueError(f"scenario {name_or_path}: no file {path} (known scenarios: {known})")
    return scenario_from_dict(load_yaml(path, what="scenario"), source=str(path))
