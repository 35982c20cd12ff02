# Parameters of sfc_mpc_node's open_loop_node (node name sfc_open_loop: the paper's open-loop
# controller, solved once over the whole run), every one at its default: the fields of
# sfc_mpc_node.open_loop_config.OpenLoopNodeConfig and sfc_mpc_node.mpc.config.MpcConfig (the same
# MPC parameters as mpc.yaml; tests/test_mpc_open_loop.py checks this file against both). Start:
#   open_loop_node --ros-args --params-file sfc_bringup/config/open_loop.yaml -p plan_steps:=80
sfc_open_loop:
  ros__parameters:
    use_sim_time: true                      # the plant publishes /clock
    # --- the node (OpenLoopNodeConfig, with the controller base's keys and waits: sfc_contract.controller)
    model_kind: nn                          # surrogate: nn | cqr | bll (the paper's open loop: nn)
    model_path: ""                          # artifact JSON; empty: the shipped sfc_mpc_node/models/<model_kind>.json
    w_cryst_source: state                   # w_cryst the plan holds: the NarxState's (state) or /sfc/plant/feed's (feed)
    sample_time_s: 50.0                     # the graph's sample time [s]; the artifact must be trained at it
    plan_steps: 80                          # plan length = horizon of the one solve (sfc run: the scenario's control steps)
    plan_deadline_s: 120.0                  # wall-clock limit of the planning solve [s] (the plant must wait longer)
    authority_key_file: ""                  # command authority key (docs/authority.md); '' = unsigned setpoints
    authority_keyring_file: ""              # the estimator's and plant's keys (docs/authority.md); '' = unverified
    authority_estimator_id: sfc_estimator   # the only producer of the NARX state
    authority_plant_id: sfc_plant           # the only producer of the feed
    state_wait_timeout_s: 8.0               # fallback for a step whose only states were forged (docs/authority.md)
    startup_min_setpoint_subscribers: 0     # subscribe the state once the setpoint has this many matched readers
    startup_min_diagnostics_subscribers: 0  # and the diagnostics this many
    startup_match_timeout_s: 30.0           # longest wall wait for them
    compute_deadline_s: 0.0                 # the controller base's deadline per answer (0: none; the plan's is plan_deadline_s)
    # --- horizon and scenario tree
    horizon: 20                             # not used here: the plan's horizon is plan_steps
    robust_horizon: 1                       # 1: branch once (3 scenarios for cqr / bll); 0: no branching
    branch_continuation: nominal            # after the first step each branch runs the nominal model (| branch)
    uncertain_outputs: [d90_m]              # outputs carrying the branch uncertainty ([all]: all six)
    m_bll: -1.0                             # BLL branches mu -/+ m sigma; -1: the artifact's m
    # --- economic cost: stage -gamma_d50*d50 - gamma_mpm*mdot_PM + gamma_mtm*mdot_TM, terminal -gamma_d50*d50
    objective: economic                     # economic | tracking (d50 term gamma_track_d50*(d50 - d50_target_m)^2)
    gamma_d50: 1.0e+5                       # [1/m]
    gamma_mpm: 1.0e+3                       # [s/kg]
    gamma_mtm: 1.0e+2                       # [s/kg]
    r_mpm: 5.0e+10                          # move penalty on mdot_PM [(s/kg)^2]
    r_mtm: 5.0e+9                           # move penalty on mdot_TM [(s/kg)^2]
    r_qair: 4.0e+16                         # move penalty on Q_air [(s/m^3)^2]
    d50_target_m: 5.0e-4                    # tracking objective: d50 target [m]
    gamma_track_d50: 1.0e+10                # tracking objective: weight [1/m^2] (10 um error = 1 per step)
    rho_pm_kgm3: 1000.0                     # process medium density [kg/m^3] (mdot_PM = rho_pm * Q_PM)
    rho_tm_kgm3: 1000.0                     # tempering medium density [kg/m^3]
    # --- soft constraint d90 <= d90_max_m, L1 penalty slack_penalty * eps [m] per scenario and step
    d90_max_m: 6.0e-4                       # [m]
    slack_penalty: 1.0e+7                   # [1/m]
    # --- input box = the operating window (sfc_contract.window)
    q_pm_min_m3s: 1.6666666666666668e-07    # 10 mL/min
    q_pm_max_m3s: 8.333333333333333e-07     # 50 mL/min
    q_tm_min_m3s: 8.333333333333333e-07     # 50 mL/min
    q_tm_max_m3s: 1.6666666666666667e-05    # 1000 mL/min
    q_air_min_m3s: 1.6666666666666668e-07   # 10 mL/min
    q_air_max_m3s: 8.333333333333333e-07    # 50 mL/min
    # --- safe input when no solve and no previous plan is available (the nominal point)
    safe_q_pm_m3s: 3.3333333333333335e-07   # 20 mL/min
    safe_q_tm_m3s: 1.0e-05                  # 600 mL/min
    safe_q_air_m3s: 3.3333333333333335e-07  # 20 mL/min
    # --- solver (defaults: the fastest robust configuration measured by sfc_bench.mpc)
    solver: sqp                             # sqp (condensed SQP, Ipopt its fallback) | ipopt | sqpmethod | fatrop (needs shooting: chain)
    sqp_max_iter: 30                        # condensed SQP: iterations per solve before the Ipopt fallback
    sqp_tol: 1.0e-4                         # condensed SQP: converged when no scaled flow moves more in a step
    shooting: multiple                      # multiple | lifted | single
    hessian: exact                          # exact | limited-memory
    structured_derivatives: true            # exact Jacobian / Hessian assembled from the network structure
    expand: true                            # expand the NLP to one SX graph (fast evaluation, slower build)
    jit: false                              # gcc-compile the NLP functions
    codegen: false                          # the NLP functions as generated C (gcc, cached by content)
    tol: 1.0e-6                             # solver tolerance
    acceptable_tol: 1.0e-4                  # ipopt acceptable tolerance
    max_iter: 200                           # solver iterations per solve
    mu_strategy: adaptive                   # ipopt barrier update: adaptive | monotone
    warm_start: true                        # start from the shifted previous solution
    warm_start_duals: true                  # also warm-start the multipliers
    deadline_s: 5.0                         # not used here: the planning solve's limit is plan_deadline_s
