"""Topic names of the node graph (the QoS profiles are in sfc_ros.topics, which needs rclpy)."""
from __future__ import annotations

CLOCK = "/clock"
OUTLET = "/sfc/plant/outlet"
PSD = "/sfc/plant/psd"
FEED = "/sfc/plant/feed"
APPLIED_SETPOINT = "/sfc/plant/applied_setpoint"
SETPOINT = "/sfc/setpoint"
NARX_STATE = "/sfc/estimator/narx_state"
MPC_DIAGNOSTICS = "/sfc/mpc/diagnostics"
DIAGNOSTICS = "/diagnostics"
#: the operator's signed command_mode requests (sfc operator mode; a command channel, not a loop topic:
#: not in ALL, not recorded by a topic list that names the loop's topics)
MODE_REQUEST = "/sfc/operator/mode_request"

#: every topic of the contract
ALL = (CLOCK, OUTLET, PSD, FEED, APPLIED_SETPOINT, SETPOINT, NARX_STATE, MPC_DIAGNOSTICS, DIAGNOSTICS)
