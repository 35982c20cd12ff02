# sfc_plant free-running at 100x real time (one 50 s sample every 0.5 s of wall time), applying the
# latest valid setpoint; setpoints answering the current or the previous sample are accepted.
# Start (on top of plant.yaml):
#   plant_node --ros-args --params-file sfc_bringup/config/plant.yaml \
#              --params-file sfc_bringup/config/plant_realtime.yaml
sfc_plant:
  ros__parameters:
    initial_state: steady
    seed: 0
    mode: realtime
    real_time_factor: 100.0
    realtime_max_setpoint_age_steps: 1
    realtime_clock_period_s: 0.05    # interpolated /clock between samples (0 = off)
    max_steps: 0
    startup_min_outlet_subscribers: 0
    startup_min_setpoint_publishers: 0
    startup_min_diagnostics_subscribers: 0
