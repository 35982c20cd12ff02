"""An instant responder: answers every outlet measurement (or NARX state) with a fixed setpoint.

Used by the lockstep benchmark (sfc_bench.graph) and the topic-level tests as the fastest
possible "controller"; also handy for a manual open-loop run:

    responder --ros-args -p trigger:=narx_state -p q_tm_m3s:=1e-5

Parameters: trigger ('outlet' -> /sfc/plant/outlet, 'narx_state' -> /sfc/estimator/narx_state),
q_pm_m3s / q_air_m3s / q_tm_m3s (the fixed answer, SI), source ('manual' | 'mpc' | 'fallback'),
change_at_step (-1 = never) with change_q_pm_m3s / change_q_air_m3s / change_q_tm_m3s (the answer
from that step on; NaN keeps the fixed value), authority_key_file (the command authority key,
docs/authority.md: every answer is signed with it under the node's name, ``sfc_responder`` unless
remapped; '' = unsigned), authority_keyring_file (a key ring with the trigger's producer's key,
like the MPC's: the trigger is verified before it is answered, a forged one is not answered; '' =
unverified).  The answer to step k carries step = k and the trigger's header stamp,
published reliable + transient local on /sfc/setpoint.
"""
from __future__ import annotations

import math
import sys

from sfc_ros.startup import guard_imports, quiet_exit

guard_imports()   # a SIGINT / SIGTERM during the (slow) imports: exit 0, no traceback
try:
    from rclpy.node import Node

    from sfc_contract import loop_auth as la
    from sfc_contract.units import M3S_PER_ML_MIN as ML_MIN
    from sfc_interfaces.msg import FlowSetpoint, NarxState, OutletMeasurement
    from sfc_ros import topics
    from sfc_ros.authority import setpoint_signer, sign_setpoint
    from sfc_ros.input_auth import NodeAuth
    from sfc_ros.params import dynamic
    from sfc_ros.run import run_node
except KeyboardInterrupt:  # pragma: no cover - timing dependent
    quiet_exit()

QOS_SETPOINT = topics.latched(10)


class Responder(Node):
    def __init__(self):
        super().__init__("sfc_responder")
        d = dynamic()
        self.trigger = self.declare_parameter("trigger", "outlet").value
        self.q = [float(self.declare_parameter(n, v, d).value) for n, v in (
            ("q_pm_m3s", 20 * ML_MIN), ("q_air_m3s", 20 * ML_MIN), ("q_tm_m3s", 600 * ML_MIN))]
        self.source = self.declare_parameter("source", "manual").value
        self.change_at = int(self.declare_parameter("change_at_step", -1).value)
        self.q_change = [float(self.declare_parameter(n, math.nan, d).value) for n in (
            "change_q_pm_m3s", "change_q_air_m3s", "change_q_tm_m3s")]
        if self.trigger not in ("outlet", "narx_state"):
            raise ValueError(f"parameter trigger={self.trigger!r}: expected 'outlet' or "
                             "'narx_state'")
        # like the MPC: with a key ring, the trigger is verified (the plant's outlet or the
        # estimator's state) before it is answered (docs/authority.md)
        self.kind, msg_type, topic, producer = (
            (la.OUTLET, OutletMeasurement, topics.OUTLET, la.PLANT_ID) if self.trigger == "outlet"
            else (la.NARX_STATE, NarxState, topics.NARX_STATE, la.ESTIMATOR_ID))
        self.auth = NodeAuth(self, self.declare_parameter("authority_keyring_file", "").value, None,
                             trusted={self.kind: (topic, producer)}, sign=False)
        self.auth.subscribe(msg_type, topic, self._answer, topics.volatile_keep_all(), kind=self.kind)
        self.signer = setpoint_signer(self, self.declare_parameter("authority_key_file", "").value)
        self.pub = self.create_publisher(FlowSetpoint, topics.SETPOINT, QOS_SETPOINT)
        self.answered = 0

    def _answer(self, msg):
        q = list(self.q)
        if 0 <= self.change_at <= msg.step:
            q = [c if math.isfinite(c) else v for c, v in zip(self.q_change, q)]
        sp = FlowSetpoint()
        sp.header.stamp = msg.header.stamp
        sp.header.frame_id = "sfc_responder"
        sp.step = msg.step
        sp.q_pm_m3s, sp.q_air_m3s, sp.q_tm_m3s = q
        sp.source = self.source
        self.pub.publish(sign_setpoint(sp, self.signer))
        self.answered += 1


def main(args=None):
    return run_node(Responder, "sfc_responder", args, hard_exit=True)


if __name__ == "__main__":
    sys.exit(main())
