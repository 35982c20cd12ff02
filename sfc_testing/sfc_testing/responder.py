"""An instant responder: answers every outlet measurement (or NARX state) with a fixed setpoint.

Used by the lockstep benchmark (sfc_bench.graph) and the topic-level tests as the fastest
possible "controller"; also handy for a manual open-loop run:

    responder --ros-args -p trigger:=narx_state -p q_tm_m3s:=1e-5

A :class:`sfc_ros.controller.ControllerNode` like the project's controllers, without the feed and
without diagnostics. Parameters: trigger ('outlet' -> /sfc/plant/outlet, 'narx_state' ->
/sfc/estimator/narx_state), q_pm_m3s / q_air_m3s / q_tm_m3s (the fixed answer, SI), source
('manual' | 'mpc' | 'fallback'), change_at_step (-1 = never) with change_q_pm_m3s /
change_q_air_m3s / change_q_tm_m3s (the answer from that step on; NaN keeps the fixed value), and
the base's: authority_key_file (every answer signed under the node's name, ``sfc_responder``
unless remapped; '' = unsigned), authority_keyring_file (the trigger is verified before it is
answered, a forged one is not answered; '' = unverified).  The answer to step k carries step = k
and the trigger's header stamp, published reliable + transient local on /sfc/setpoint. Its answers
are not checked against the operating window: tests send what they want.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    from sfc_contract.config import param
    from sfc_contract.controller import ControllerNodeConfig, ControllerState
    from sfc_contract.units import M3S_PER_ML_MIN as ML_MIN
    from sfc_ros import controller
    from sfc_ros.params import dynamic
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()


@dataclass
class ResponderConfig(ControllerNodeConfig):
    trigger: str = param("outlet", "what is answered: 'outlet' (/sfc/plant/outlet) or 'narx_state'")


class Responder(controller.ControllerNode):
    uses_feed = False
    publishes_diagnostics = False
    checks_window = False
    handles_invalid_state = True
    node_name = "sfc_responder"

    def __init__(self, **kwargs):
        super().__init__(self.node_name, config=ResponderConfig, **kwargs)
        d = dynamic()
        self.q = [float(self.declare_parameter(n, v, d).value) for n, v in (
            ("q_pm_m3s", 20 * ML_MIN), ("q_air_m3s", 20 * ML_MIN), ("q_tm_m3s", 600 * ML_MIN))]
        self.answer_source = self.declare_parameter("source", "manual").value
        self.change_at = int(self.declare_parameter("change_at_step", -1).value)
        self.q_change = [float(self.declare_parameter(n, math.nan, d).value) for n in (
            "change_q_pm_m3s", "change_q_air_m3s", "change_q_tm_m3s")]

    def state_of(self, msg):
        return ControllerState.from_outputs(msg.step, 0.0, {}, message=msg)

    def compute(self, state):
        q = list(self.q)
        if 0 <= self.change_at <= state.step:
            q = [c if math.isfinite(c) else v for c, v in zip(self.q_change, q)]
        return q


def main(args=None):
    return controller.main(Responder, args, sim_time=False)


if __name__ == "__main__":
    sys.exit(main())
