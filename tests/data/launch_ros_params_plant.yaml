/**:
  ros__parameters:
    authority_controller: sfc_mpc_node
    authority_key_file: /tmp/sfc-authority-38xzhq3_/authority.key
    exit_linger_s: 1.0
    feed_schedule_times_s: !!python/tuple
    - 1950.0
    feed_schedule_w_cryst: !!python/tuple
    - 0.001
    initial_q_air_m3s: 3.3333333333333335e-07
    initial_q_pm_m3s: 3.3333333333333335e-07
    initial_q_tm_m3s: 1.0e-05
    initial_state: steady
    lockstep_timeout_s: 10.0
    max_steps: 153
    mode: lockstep
    sample_time_s: 50.0
    seed: 1
    startup_min_diagnostics_subscribers: 1
    startup_min_outlet_subscribers: 2
    startup_min_setpoint_publishers: 1
    startup_settle_s: 1.0
    startup_timeout_s: 120.0
    w_cryst: 0.01
