# Parameters of the sfc_estimator node (sfc_estimator.narx.EstimatorConfig), every one at its
# default (tests/test_estimator_config.py checks names, values and ranges). Start:
#   estimator_node --ros-args --params-file sfc_bringup/config/estimator.yaml
sfc_estimator:
  ros__parameters:
    use_sim_time: true               # the plant publishes /clock
    lag: 4                           # NARX lag, samples held (1 .. 64; the surrogates need 4)
    sample_time_s: 50.0              # plant sample time [s] (1 .. 3600)
    psd_smoothing_alpha: 0.0         # EMA of d10/d50/d90, weight of the new sample; 0 = off (the CQR model expects raw data)
    quantile_order_tol_m: 0.0        # tolerated d10 > d50 or d50 > d90 [m] (noisy measurements; 0 .. 1e-3)
    time_tol_s: 0.001                # stamp tolerance [s] (0 .. 10)
    input_wait_timeout_s: 2.0        # wall s to wait for u_{k-1} and the feed of t_k before publishing anyway
    wait_for_feed_each_sample: true  # the plant publishes the feed every sample; false for feeds on change only
    applied_input_topic: /sfc/plant/applied_setpoint   # /sfc/setpoint for a plant that does not report what it applied
    startup_min_state_subscribers: 0  # subscribe the inputs once the state has this many matched readers (sfc run: controller + listeners)
    startup_match_timeout_s: 30.0     # longest wall wait for them
    authority_keyring_file: ""              # own key + the plant's (docs/authority.md); '' = unverified
    authority_plant_id: sfc_plant           # the only producer of outlet, feed, applied setpoint
