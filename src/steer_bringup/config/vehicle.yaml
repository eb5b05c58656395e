# The estimator and the controller on a real car or a driving simulator
# (ros2 launch steer_bringup vehicle.launch.py params_file:=<a copy of this file>).
# What is not set here keeps its default (config/defaults.yaml).
estimator:
  ros__parameters:
    # 60 s windows every 10 s: the errors of 30 s windows shrink by about 1/sqrt(2)
    # (README, Known limitations); the first profile comes a minute after the start.
    window_s: 60.0
    hop_s: 10.0
    # your car: a vehicle file (YAML, see steer_model.vehicles) or a shipped one; the
    # vehicle model must be right (README, Known limitations)
    vehicle: thesis-sedan
    # the sensors the observer fuses when the car publishes them (or none)
    sensors: yaw_rate,heading_error,lateral_acceleration
    # no ground truth on a real car
    use_ground_truth: false
controller:
  ros__parameters:
    mode: shared                  # haptic shared control: assist = authority x its torque
    authority: 0.5
    max_torque: 5.0               # [N m]: the car's limit for an assist, if lower
    vehicle: thesis-sedan         # the same car as the estimator's
