# Every parameter of the estimator and the controller with its default value: a
# reference to copy from (tests/test_launch_files.py checks that it lists each declared
# parameter with its default). Units are SI; "run time: no" parameters are read at start.
# Meanings: README.md (Parameters), src/steer_estimator/README.md,
# src/steer_controller/README.md; `ros2 param describe /estimator <name>`.
estimator:
  ros__parameters:
    method: closed-loop           # closed-loop or thesis
    model: full                   # full or simplified
    output: both                  # torque, wheel_angle or both
    initial_state: estimate       # thesis method: estimate or zero
    window_s: 30.0                # identification window [s]
    hop_s: 5.0                    # between the ends of consecutive windows [s]
    rate_hz: 100.0                # model rate [Hz] (run time: no)
    population: 0                 # GA of a global fit; 0 = the method's default
    generations: 0
    seed: 0
    min_vaf: 50.0                 # publish only above this VAF [%]
    fit_strategy: auto            # auto, global or warm_start
    refit_vaf_drop: 5.0
    refit_residual_ratio: 10.0
    accumulate: true              # driver_profile: the current driver's accumulated profile (false: each window's fit)
    forgetting_s: 0.0             # its forgetting time constant [s]; 0 = none
    change_alpha: 0.001           # false-alarm probability of one driver-change test
    change_consecutive: 2         # inconsistent windows in a row that announce a change
    change_test: score            # the newest 20 s at the pooled profile, no fit (or window: each window's fit)
    score_alpha: 0.0001           # false-alarm probability of one score test
    score_min_pool_s: 60.0        # pooled seconds before the score test decides (the window test before)
    block_s: 240.0                # pooled windows refitted as blocks of up to this [s]; 0 = off
    engine_options: ''            # further engine settings key=value,...
    tolerance_s: 0.5
    restart_threshold_s: 1.0
    max_interpolate_s: 0.05
    vehicle: ''                   # thesis-sedan, compact-hatchback or a vehicle file; '' = thesis-sedan (run time: no)
    speed: 0.0                    # [m/s] of windows without vehicle/speed; 0 = the vehicle's default
    min_speed: 5.0                # slower samples are left out of the fits [m/s]
    sensors: yaw_rate,heading_error,lateral_acceleration   # fused when published, or none
    lateral_error_std: 0.01       # sensor noise, 1 sigma [m]
    yaw_rate_std: 0.002           # [rad/s]
    heading_error_std: 0.002      # [rad]
    lateral_acceleration_std: 0.05  # [m/s^2]
    yaw_moment_std: 180.0         # yaw moments the car may meet [N m]; 0 = all at the CG
    observer_tuning: likelihood   # or none: the side-force prior chosen per window
    topic_timeout_s: 5.0
    fit_isolation: process        # process or thread (run time: no)
    use_ground_truth: true        # subscribe driver_profile/ground_truth (run time: no)
    diagnostics_period_s: 1.0     # (run time: no)
controller:
  ros__parameters:
    mode: shared                  # shared or automated
    authority: 0.5                # shared mode: share of the controller's torque
    min_damping: 0.04
    blend_s: 2.0
    max_torque: 5.0               # [N m]
    max_torque_rate: 50.0         # [N m/s]
    profile_timeout_s: 60.0       # 0 = a profile never goes stale
    input_timeout_s: 0.2
    fade_s: 0.5
    profile: ''                   # '' = the estimator's driver_profile topic
    rate_hz: 100.0                # (run time: no)
    vehicle: ''                   # as the estimator's (run time: no)
    speed: 0.0                    # [m/s] when vehicle/speed is not published; 0 = the vehicle's (run time: no)
    speed_band: 0.15              # a profile that holds at one speed assists within this share of it
    diagnostics_period_s: 1.0     # (run time: no)
