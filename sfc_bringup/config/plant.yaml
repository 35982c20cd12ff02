# Parameters of the sfc_plant node (plant_node), lockstep mode: every parameter of
# sfc_plant.plant_core.PlantNodeConfig, at its default unless the comment says otherwise (tested).
# SI units (flows in m^3/s; 1 mL/min = 1.6667e-8 m^3/s). Start:
#   plant_node --ros-args --params-file sfc_bringup/config/plant.yaml
# An experiment (sfc_bringup/scenarios/*.yaml) sets seed, flows, feed schedule and max_steps on top.
# The model parameters themselves are in plant_model.yaml (sfc_plant.sim.PlantParams).
sfc_plant:
  ros__parameters:
    model_params_file: ""            # '' = PlantParams() defaults (== config/plant_model.yaml)
    initial_state: steady            # 'steady' or a state file saved with Simulator.save_state
    steady_max_duration_s: 20000.0   # initial_state=steady: longest simulated run to steady state
    checkpoint_file: ""              # the whole state saved at each step; a restarted plant resumes from it (sfc run sets it)
    seed: 0                          # simulator seed (seed crystals, outlet reduction) and noise
    sample_time_s: 50.0              # a multiple of the simulator's 5 s step, 5 .. 3600
    mode: lockstep                   # lockstep | realtime
    lockstep_timeout_s: 5.0          # wall seconds to wait for the setpoint of a step (then: miss)
    real_time_factor: 100.0          # realtime mode only: simulated seconds per wall second
    realtime_clock_period_s: 0.05    # realtime: interpolated /clock between samples (0 = off)
    realtime_max_setpoint_age_steps: 1   # realtime: oldest step a setpoint may answer, in samples
    initial_q_pm_m3s: 3.3333333333333335e-07   # 20 mL/min (window 10 .. 50 mL/min)
    initial_q_air_m3s: 3.3333333333333335e-07  # 20 mL/min (window 10 .. 50 mL/min)
    initial_q_tm_m3s: 1.0e-05                  # 600 mL/min (window 50 .. 1000 mL/min)
    w_cryst: 0.01                    # initial feed seed crystal mass fraction (window 0.001 .. 0.01)
    c_in_kgkg: 0.19                  # feed concentration [kg/kg]
    t_pm_in_k: 323.15                # process medium inlet temperature
    t_tm_in_k: 323.15                # tempering medium inlet temperature
    feed_schedule_times_s: []        # seconds after step 0, e.g. [1950.0]
    feed_schedule_w_cryst: []        # w_cryst from then on, e.g. [0.001]
    # std of additive Gaussian noise: t_pm_k, t_tm_k, c_pm_kgkg, d10_m, d50_m, d90_m (0 = off)
    measurement_noise_std: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    max_steps: 0                     # 0 = run until SIGINT
    startup_min_outlet_subscribers: 1   # default 0; a lockstep plant waits for its estimator
    startup_min_setpoint_publishers: 0  # wait for this many setpoint publishers before step 0
    startup_min_diagnostics_subscribers: 0  # and this many /sfc/mpc/diagnostics subscribers (a recorder)
    startup_min_input_subscribers: 0    # and this many matched on applied_setpoint and feed each
    startup_outlet_subscriber_nodes: ""       # and these nodes (comma-separated) subscribed to the outlet
    startup_diagnostics_subscriber_nodes: ""  # and these to /sfc/mpc/diagnostics (sfc run names its own)
    startup_state_subscriber_nodes: ""        # and these to /sfc/estimator/narx_state (sfc run names its own)
    startup_timeout_s: 30.0          # longest wall wait for the two conditions above
    startup_settle_s: 0.5            # wall delay after they hold, before step 0
    exit_linger_s: 0.5               # after max_steps: wall time to deliver the last messages
    exit_wait_for_readers_s: 0.0     # then at most this long for the outlet's readers to be back and acknowledge all (sfc run: 30)
    controller_lost_timeout_s: 60.0  # lockstep: controller gone from /sfc/setpoint this long (wall s) -> exit 4 (0 = never)
    # command authority (docs/authority.md): the deployment's key file (hex, mode 0600); '' = OFF
    # (development: anyone on the domain commands the plant). sfc run and the launch file pass one.
    authority_key_file: ""
    authority_keyring_file: ""            # its own key signs outlet / feed / applied setpoint (loop_auth); '' = unsigned
    authority_controller: sfc_mpc_node    # the only node / controller_id that commands (controller mode)
    authority_operator: sfc_operator      # who commands in manual mode (its manual setpoints)
    authority_operator_key_file: ""       # the operator's key ('' = authority_key_file)
    command_mode: controller              # controller | manual; settable at run time (logged)
    authority_report_period_s: 1.0        # refusals per reason, publishers, mode on /diagnostics
