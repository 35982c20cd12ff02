"""The plant node's configuration and what it builds, without ROS.

:class:`PlantNodeConfig` holds every parameter of the node (name, default, range, description:
``sfc_contract.config.param`` fields). The node declares them with ``sfc_ros.params.declare_config``;
``sfc_bringup/config/plant.yaml`` lists each one and the tests check that file, the realtime file
and the scenarios' plant parameters against this class. :func:`build_runner` turns a configuration
into the :class:`sfc_plant.plant_core.PlantRunner` the node steps.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

from sfc_contract.authority import MAX_ID_CHARS
from sfc_contract.config import check_value, param, param_specs
from sfc_contract.graph import MAX_RUN_STEPS
from sfc_contract.narx import OUTPUT_NAMES, SAMPLE_TIME_S
from sfc_contract.window import (
    FEED_C_IN_KGKG,
    FEED_T_PM_IN_K,
    FEED_T_TM_IN_K,
    FLOW_WINDOW_M3S,
    NOMINAL_FLOWS_M3S,
    NOMINAL_W_CRYST,
    W_CRYST_WINDOW,
)
from sfc_plant.plant_core import Feed, FeedSchedule, Flows, PlantRunner, load_simulator, steady_state_simulator

#: the plant node's modes
MODES = ("lockstep", "realtime")
#: who commands the plant (parameter command_mode)
COMMAND_MODES = ("controller", "manual")

_WIN = FLOW_WINDOW_M3S


@dataclass(frozen=True)
class PlantNodeConfig:
    """Every parameter of the plant node (name, default, range, description). SI units.

    ``sfc_bringup/config/plant.yaml`` lists each one; construction validates every value (ValueError
    naming the parameter).
    """

    model_params_file: str = param(
        "", "model parameters YAML for sfc_plant.sim.PlantParams.from_yaml ('' = defaults)")
    initial_state: str = param(
        "steady", "'steady' (run at the initial inputs to a steady state) or the path of a state saved "
        "with Simulator.save_state")
    seed: int = param(0, "random seed of the simulator (and noise)", lo=0, hi=2**31 - 1)
    sample_time_s: float = param(
        SAMPLE_TIME_S, "sample time [s] (a multiple of the simulator's 5 s step)", lo=5.0, hi=3600.0)
    mode: str = param(
        "lockstep", "lockstep: wait for the setpoint answering each step; realtime: advance on a wall "
        "timer with the latest valid setpoint", choices=MODES)
    real_time_factor: float = param(
        100.0, "realtime mode: simulated seconds per wall second", lo=0.01, hi=1e6)
    lockstep_timeout_s: float = param(
        5.0, "lockstep: wall seconds to wait for the setpoint of a step", lo=0.001, hi=3600.0)
    realtime_clock_period_s: float = param(
        0.05, "realtime mode: also publish /clock every this many wall seconds between samples "
        "(interpolated sim time, never beyond the next sample; 0 = only at samples)", lo=0.0, hi=60.0)
    realtime_max_setpoint_age_steps: int = param(
        1, "realtime: refuse setpoints answering a step older than this many samples", lo=0, hi=1000)
    initial_q_pm_m3s: float = param(
        NOMINAL_FLOWS_M3S["q_pm_m3s"], "initial process medium flow [m^3/s]", lo=_WIN["q_pm_m3s"][0],
        hi=_WIN["q_pm_m3s"][1])
    initial_q_air_m3s: float = param(
        NOMINAL_FLOWS_M3S["q_air_m3s"], "initial air flow [m^3/s]", lo=_WIN["q_air_m3s"][0],
        hi=_WIN["q_air_m3s"][1])
    initial_q_tm_m3s: float = param(
        NOMINAL_FLOWS_M3S["q_tm_m3s"], "initial tempering medium flow [m^3/s]", lo=_WIN["q_tm_m3s"][0],
        hi=_WIN["q_tm_m3s"][1])
    w_cryst: float = param(
        NOMINAL_W_CRYST, "initial feed seed crystal mass fraction [kg/kg] (window "
        f"{W_CRYST_WINDOW[0]}-{W_CRYST_WINDOW[1]})", lo=1e-6, hi=0.5)
    c_in_kgkg: float = param(FEED_C_IN_KGKG, "feed concentration [kg/kg]", lo=0.0, hi=0.5)
    t_pm_in_k: float = param(FEED_T_PM_IN_K, "process medium inlet temperature [K]", lo=273.15, hi=373.15)
    t_tm_in_k: float = param(FEED_T_TM_IN_K, "tempering medium inlet temperature [K]", lo=273.15, hi=373.15)
    feed_schedule_times_s: tuple = param(
        (), "times after step 0 [s] at which w_cryst changes (pairs with feed_schedule_w_cryst)")
    feed_schedule_w_cryst: tuple = param(
        (), "w_cryst from the matching time on, e.g. [0.001] with times [1750.0]")
    measurement_noise_std: tuple = param(
        (0.0,) * len(OUTPUT_NAMES), "std of additive Gaussian noise per output " + ", ".join(OUTPUT_NAMES)
        + " (SI units; seeded; 0 = off)", lo=0.0)
    max_steps: int = param(0, "advance this many samples then exit cleanly (0 = unlimited)", lo=0,
                           hi=MAX_RUN_STEPS)
    startup_min_outlet_subscribers: int = param(
        0, "wait (up to startup_timeout_s) for this many outlet subscribers before publishing step 0",
        lo=0, hi=1000)
    startup_min_setpoint_publishers: int = param(
        0, "wait (up to startup_timeout_s) for this many setpoint publishers before publishing step 0",
        lo=0, hi=1000)
    startup_min_diagnostics_subscribers: int = param(
        0, "wait (up to startup_timeout_s) for this many /sfc/mpc/diagnostics subscribers before "
        "publishing step 0 (a recorder subscribes to the topic once the controller created it)",
        lo=0, hi=1000)
    startup_outlet_subscriber_nodes: str = param(
        "", "comma-separated node names that must each have a subscription on /sfc/plant/outlet "
        "before step 0 (e.g. 'sfc_estimator,sfc_recorder'; a leading '/' compares the fully "
        "qualified name). A count alone is also met by any other subscriber (a ros2 topic echo, a "
        "rogue), which let step 0 out before the recorder was there. '' = counts only")
    startup_diagnostics_subscriber_nodes: str = param(
        "", "comma-separated node names that must each have a subscription on /sfc/mpc/diagnostics "
        "before step 0 (the recorder, the bridge). '' = counts only")
    startup_state_subscriber_nodes: str = param(
        "", "comma-separated node names that must each have a subscription on /sfc/estimator/narx_state "
        "before step 0 (the recorder, the bridge: they subscribe once they discovered the estimator, "
        "across a lossy link to another host seconds after it started). '' = none")
    startup_min_input_subscribers: int = param(
        0, "wait (up to startup_timeout_s) until /sfc/plant/applied_setpoint and /sfc/plant/feed (the "
        "estimator's inputs besides the outlet) each have this many matched subscribers before "
        "publishing step 0 (across a lossy link endpoints match seconds apart)", lo=0, hi=1000)
    startup_timeout_s: float = param(
        30.0, "longest wall wait for the startup_min_* conditions", lo=0.0, hi=3600.0)
    startup_settle_s: float = param(
        0.5, "wall delay after the startup conditions hold (lets the rest of the graph discover "
        "itself) before step 0", lo=0.0, hi=60.0)
    exit_linger_s: float = param(
        0.5, "after max_steps: keep the node alive this long so the last messages are delivered",
        lo=0.0, hi=60.0)
    exit_wait_for_readers_s: float = param(
        0.0, "after the linger: wait at most this long (wall) until the outlet has the readers the "
        "start-up waited for and they have acknowledged every sample (a restarted recorder takes "
        "what it missed from this node's history; sfc run sets 30); 0 = exit after the linger", lo=0.0, hi=3600.0)
    controller_lost_timeout_s: float = param(
        60.0, "lockstep: end the run with exit code 4 once the commanding controller, seen on "
        "/sfc/setpoint before, has been gone from it this many wall seconds (it died, or its host "
        "is unreachable for longer than the DDS lease); the plant holds its last setpoint meanwhile. "
        "0 = never", lo=0.0, hi=86400.0)
    steady_max_duration_s: float = param(
        20000.0, "initial_state=steady: simulate at most this long", lo=0.0, hi=1e6)
    checkpoint_file: str = param(
        "", "the plant's whole state is saved here before each step's outlet is published "
        "(sfc_plant.checkpoint); a plant restarted by its supervisor (SFC_RESTART_INCARNATION set) "
        "resumes from it. '' = no checkpoint")
    authority_key_file: str = param(
        "", "the deployment's command authority key file (hex, mode 0600; docs/authority.md): only "
        "setpoints signed with it by authority_controller (or, in manual command_mode, by "
        "authority_operator) are applied. '' = authority OFF, every valid setpoint from anyone is "
        "applied: development only, logged as a warning and reported on /diagnostics")
    authority_keyring_file: str = param(
        "", "the plant's key ring (sfc_contract.loop_auth, mode 0600; docs/authority.md): its own key "
        "'sfc_plant' signs every outlet, feed and applied setpoint it publishes. '' = unsigned "
        "(development: consumers with a key ring refuse them)")
    authority_controller: str = param(
        "sfc_mpc_node", "the controller that commands the plant: the controller_id its setpoints are "
        "signed with and the name of the node that publishes /sfc/setpoint (any other publisher is an "
        "alarm; a leading '/' compares the fully qualified name)")
    authority_operator: str = param(
        "sfc_operator", "the operator's id (controller_id of manual setpoints and its node name) in "
        "command_mode manual")
    authority_operator_key_file: str = param(
        "", "key file of the operator's manual setpoints ('' = authority_key_file)")
    command_mode: str = param(
        "controller", "who commands: controller (authority_controller's mpc / fallback setpoints) or "
        "manual (authority_operator's manual setpoints); settable at run time, every change is logged "
        "and published on /diagnostics", choices=COMMAND_MODES, read_only=False)
    authority_report_period_s: float = param(
        1.0, "wall seconds between the command authority reports on /diagnostics (refusals counted per "
        "reason over the period, the /sfc/setpoint publishers, the command mode)", lo=0.05, hi=60.0)

    def __post_init__(self) -> None:
        for spec in param_specs(type(self)):
            value = getattr(self, spec.name)
            reason = check_value(spec, value)
            if reason:
                raise ValueError(f"parameter {reason}")
            if spec.kind == "float":
                object.__setattr__(self, spec.name, float(value))
            elif spec.kind == "float[]":
                object.__setattr__(self, spec.name, tuple(float(v) for v in value))
        for name in ("authority_controller", "authority_operator"):
            value = getattr(self, name)
            if not value.lstrip("/") or len(value) > MAX_ID_CHARS:
                raise ValueError(f"parameter {name}: {value[:MAX_ID_CHARS]!r} must be 1 to {MAX_ID_CHARS} "
                                 "characters")
        if authority_id(self.authority_controller) == authority_id(self.authority_operator):
            raise ValueError("parameters authority_controller and authority_operator must differ "
                             f"(both {self.authority_controller!r})")

    @property
    def lockstep(self) -> bool:
        return self.mode == "lockstep"

    @property
    def initial_flows(self) -> Flows:
        return Flows(self.initial_q_pm_m3s, self.initial_q_air_m3s, self.initial_q_tm_m3s,
                     source="manual", step=-1)

    @property
    def feed(self) -> Feed:
        return Feed(self.w_cryst, self.c_in_kgkg, self.t_pm_in_k, self.t_tm_in_k)

    def replace(self, **changes) -> "PlantNodeConfig":
        """A copy with some parameters changed (validated)."""
        return dataclasses.replace(self, **changes)


def authority_id(name: str) -> str:
    """The controller_id of an authority_controller / authority_operator value (its node name
    without namespace)."""
    return name.rstrip("/").rsplit("/", 1)[-1]


def _no_log(level: str, text: str) -> None:
    pass


def build_verifier(config: PlantNodeConfig, log: Callable[[str, str], None] = _no_log):
    """The :class:`sfc_contract.authority.Verifier` of the configuration's key files (controller
    and operator), or None when authority_key_file is '' (authority off). Raises
    sfc_contract.authority.KeyFileError naming a key file that cannot be used."""
    from sfc_contract.authority import Verifier, load_key

    if not config.authority_key_file:
        if config.authority_operator_key_file:
            raise ValueError("parameter authority_operator_key_file is set but authority_key_file is '' "
                             "(authority off): set both or neither")
        return None

    def warn(text):
        log("warn", text)

    key = load_key(config.authority_key_file, warn)
    op_key = load_key(config.authority_operator_key_file, warn) if config.authority_operator_key_file else key
    return Verifier({authority_id(config.authority_controller): key,
                     authority_id(config.authority_operator): op_key})


def resume_runner(config: PlantNodeConfig, log: Callable[[str, str], None] = _no_log):
    """(runner, loop counters) of the checkpoint in ``config.checkpoint_file`` (its newest snapshot
    and the step records after it replayed: sfc_plant.checkpoint.resume_state), or None when there
    is none yet (the plant died before its first step). Raises
    sfc_plant.checkpoint.CheckpointError (a ValueError) naming a file that holds no checkpoint."""
    import os

    from sfc_plant.checkpoint import resume_state

    path = config.checkpoint_file
    if not path or not os.path.exists(path):
        return None
    schedule = FeedSchedule(config.w_cryst, config.feed_schedule_times_s, config.feed_schedule_w_cryst)
    runner, counters = resume_state(path, config.feed, schedule, config.measurement_noise_std)
    log("info", f"checkpoint {path}: step {runner.step} at t={runner.t_s:.1f} s")
    return runner, counters


def build_runner(config: PlantNodeConfig, log: Callable[[str, str], None] = _no_log) -> PlantRunner:
    """The PlantRunner a node with this configuration runs: model parameters (strict YAML), initial
    state (steady state at the initial inputs, or a saved state), feed schedule, noise.

    ``log(level, text)`` (level "info" or "warn") reports what happened. Raises ValueError /
    FileNotFoundError / TypeError naming the parameter or file that is wrong.
    """
    from sfc_plant.sim import PlantInputs, PlantParams

    params_file = config.model_params_file
    params = PlantParams.from_yaml(params_file) if params_file else PlantParams()
    flows0 = config.initial_flows
    feed0 = config.feed
    schedule = FeedSchedule(config.w_cryst, config.feed_schedule_times_s, config.feed_schedule_w_cryst)
    off = schedule.outside_window()
    if off:
        log("warn", f"w_cryst values {off} are outside the operating window {W_CRYST_WINDOW}")
    if config.initial_state == "steady":
        u0 = PlantInputs(q_pm_m3s=flows0.q_pm_m3s, q_air_m3s=flows0.q_air_m3s,
                         q_tm_m3s=flows0.q_tm_m3s, w_cryst=feed0.w_cryst,
                         c_in_kgkg=feed0.c_in_kgkg, t_pm_in_k=feed0.t_pm_in_k,
                         t_tm_in_k=feed0.t_tm_in_k)
        w0 = time.monotonic()
        sim, converged = steady_state_simulator(params, int(config.seed), u0, config.steady_max_duration_s)
        log("info" if converged else "warn",
            f"steady state {'reached' if converged else 'NOT reached'} after "
            f"{sim.time_s:.0f} s simulated ({time.monotonic() - w0:.2f} s wall)")
    else:
        sim = load_simulator(config.initial_state)
        if params_file and sim.params.to_dict() != params.to_dict():
            log("warn", f"the saved state {config.initial_state} carries its own model parameters; "
                f"they differ from {params_file}, the saved ones are used")
        log("info", f"initial state loaded from {config.initial_state} (t={sim.time_s:.1f} s)")
    return PlantRunner(sim, flows0, feed0, schedule, config.sample_time_s, config.measurement_noise_std,
                       seed=int(config.seed))
