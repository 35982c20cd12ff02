"""A PI controller on d90 for the sfc plant: the example of docs/controllers.md.

It keeps the measured d90 at ``d90_max_m - d90_margin_m`` by moving the tempering medium flow
Q_TM (in this plant more Q_TM gives smaller crystals), in velocity form from the flow the plant applied last
(so a fallback or a clamp at the window winds nothing up); Q_PM and Q_air stay at the safe input.
Everything else (topics, keys, lockstep, fallbacks, parameters, shutdown) is the base's:
sfc_ros.controller.ControllerNode.

    ros2 run sfc_pid_controller pid_controller        # or: sfc run --controller pid
"""
import math
import sys
from dataclasses import dataclass

from sfc_contract.config import param
from sfc_contract.controller import ControllerConfig, Flows
from sfc_contract.window import FLOW_WINDOW_M3S
from sfc_ros.controller import ControllerNode
from sfc_ros.controller import main as run_controller


@dataclass
class PidConfig(ControllerConfig):
    d90_margin_m: float = param(40e-6, "keep d90 this far below d90_max_m [m]", lo=0.0, hi=1e-3)
    kp_m3s_per_m: float = param(0.025, "proportional gain: Q_TM change per metre of d90 error change", lo=0.0, hi=10.0)
    ki_m3s_per_m: float = param(0.01, "integral gain: Q_TM change per step per metre of d90 error", lo=0.0, hi=10.0)


def next_q_tm(d90_m, applied_q_tm_m3s, previous_error_m, cfg):
    """(Q_TM for this step, the error): velocity-form PI, clamped into the operating window."""
    error_m = d90_m - (cfg.d90_max_m - cfg.d90_margin_m)          # > 0: crystals too large
    change = cfg.ki_m3s_per_m * error_m
    if previous_error_m is not None:
        change += cfg.kp_m3s_per_m * (error_m - previous_error_m)
    start = applied_q_tm_m3s if math.isfinite(applied_q_tm_m3s) else cfg.safe_q_tm_m3s
    lo, hi = FLOW_WINDOW_M3S["q_tm_m3s"]
    return min(hi, max(lo, start + change)), error_m


class PidController(ControllerNode):
    kind = "pid"
    node_name = "sfc_pid"

    def __init__(self, **kwargs):
        super().__init__(self.node_name, config=PidConfig, **kwargs)
        self.previous_error_m = None

    def compute(self, state):
        q_tm, self.previous_error_m = next_q_tm(state.d90_m, state.applied["q_tm_m3s"], self.previous_error_m,
                                                self.config)
        return Flows(self.config.safe_q_pm_m3s, self.config.safe_q_air_m3s, q_tm)


def main(args=None):
    return run_controller(PidController, args)


if __name__ == "__main__":
    sys.exit(main())
