"""A controller that misbehaves on purpose: the tests of sfc_ros.controller's fallbacks.

From step ``fault_from_step`` on, each step's ``compute`` does the next of ``faults`` in turn:
``raise`` (an exception), ``nan`` (a NaN flow), ``outside`` (a flow of 1 m^3/s, outside the operating
window), ``not_flows`` (a string), ``slow`` (sleeps ``slow_s`` before a good answer: past a
``compute_deadline_s`` below it), ``ok`` (the safe input, a good answer). Before that step every
answer is good. The base must answer each bad step with its marked fallback and go on.

    faulty_controller --ros-args -p faults:=raise,ok -p fault_from_step:=6
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()
try:
    from sfc_contract.config import param
    from sfc_contract.controller import ControllerConfig, Flows
    from sfc_ros import controller
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

MODES = ("raise", "nan", "outside", "not_flows", "slow", "ok")


@dataclass
class FaultyConfig(ControllerConfig):
    faults: str = param("raise,nan,outside,not_flows,slow,ok", "comma-separated misbehaviours, one per step in turn "
                        f"(of {', '.join(MODES)})")
    fault_from_step: int = param(6, "the first step that misbehaves", lo=0, hi=10**9)
    slow_s: float = param(1.0, "how long a 'slow' compute sleeps [s]", lo=0.0, hi=600.0)

    def check(self) -> None:
        super().check()
        bad = [m for m in self.modes() if m not in MODES]
        if bad:
            raise ValueError(f"parameter faults: {', '.join(bad)} not of {', '.join(MODES)}")

    def modes(self):
        return [m.strip() for m in self.faults.split(",") if m.strip()]


class FaultyController(controller.ControllerNode):
    kind = "faulty"
    node_name = "faulty_controller"

    def __init__(self, **kwargs):
        super().__init__(self.node_name, config=FaultyConfig, **kwargs)
        self.modes = self.config.modes()

    def mode(self, step: int) -> str:
        if step < self.config.fault_from_step or not self.modes:
            return "ok"
        return self.modes[(step - self.config.fault_from_step) % len(self.modes)]

    def compute(self, state):
        good = self.config.safe_flows()
        mode = self.mode(state.step)
        if mode == "raise":
            raise RuntimeError(f"a bug in compute at step {state.step}")
        if mode == "nan":
            return Flows(math.nan, good.q_air_m3s, good.q_tm_m3s)
        if mode == "outside":
            return Flows(good.q_pm_m3s, good.q_air_m3s, 1.0)
        if mode == "not_flows":
            return "twenty mL/min"
        if mode == "slow":
            time.sleep(self.config.slow_s)
        return good


def main(args=None):
    return controller.main(FaultyController, args)


if __name__ == "__main__":
    sys.exit(main())
