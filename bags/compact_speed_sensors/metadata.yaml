rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    steer.bag: compact_speed_sensors
    steer.driver: relaxed
    steer.dt: '0.01'
    steer.duration: '90'
    steer.generator: tools/make_bags.py
    steer.remnant_std: '0.1'
    steer.scenario: mixed-road-speed
    steer.seed: '2'
    steer.sensor_noise: realistic
    steer.source: closed loop
    steer.summary: "another car at a speed that changes: the compact hatchback on
      the mixed road at 10 to 30 m/s, with speed, yaw rate, heading error and lateral
      acceleration measured (a real car's sensor noise on every signal) and gusts
      0.3 m ahead of the centre of gravity"
    steer.vehicle: '{"B_w":0.7,"C_alpha_f":38000.0,"C_alpha_r":42000.0,"D_far":20.0,"I_z":1850.0,"J_w":0.12,"K_w":3.5,"S_r":16.0,"T_N":0.1,"default_speed":20.0,"l_f":1.02,"l_p":5.0,"l_r":1.58,"m":1250.0,"name":"compact-hatchback"}'
    steer.wind_lever_arm: '0.3'
  duration:
    nanoseconds: 89990000000
  files:
  - duration:
      nanoseconds: 89990000000
    message_count: 72001
    path: compact_speed_sensors.mcap
    starting_time:
      nanoseconds_since_epoch: 1451606400000000000
  message_count: 72001
  relative_file_paths:
  - compact_speed_sensors.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1451606400000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /driver_profile/ground_truth
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: steer_msgs/msg/DriverProfile
      type_description_hash: 
        RIHS01_370bf65e88a59593285720c5cf3f6d69afa364ab196c8a60981b61e60d54b519
  - message_count: 9000
    topic_metadata:
      name: /road/curvature
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  - message_count: 9000
    topic_metadata:
      name: /vehicle/lateral_error
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  - message_count: 9000
    topic_metadata:
      name: /steering/torque
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  - message_count: 9000
    topic_metadata:
      name: /steering/wheel_angle
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  - message_count: 9000
    topic_metadata:
      name: /vehicle/speed
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  - message_count: 9000
    topic_metadata:
      name: /vehicle/yaw_rate
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  - message_count: 9000
    topic_metadata:
      name: /vehicle/heading_error
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  - message_count: 9000
    topic_metadata:
      name: /vehicle/lateral_acceleration
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: best_effort
      serialization_format: cdr
      type: steer_msgs/msg/ScalarStamped
      type_description_hash: 
        RIHS01_b8041b5f95aa5e0cdfa17637c345909a1e943a9905be120d1dc280c973cbdafb
  version: 9
