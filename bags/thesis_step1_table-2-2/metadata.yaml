rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    steer.bag: thesis_step1_table-2-2
    steer.driver: table-2-2
    steer.dt: '0.01'
    steer.duration: '50'
    steer.generator: tools/make_bags.py
    steer.reference_driver: smooth
    steer.scenario: curvy-road
    steer.seed: '0'
    steer.source: identification structure
    steer.summary: 'thesis step 1: identification structure with the Table 2-2 set
      (full model)'
    steer.vehicle: '{"B_w":1.0,"C_alpha_f":30000.0,"C_alpha_r":30000.0,"D_far":20.0,"I_z":3136.0,"J_w":0.2,"K_w":4.2,"S_r":15.0,"T_N":0.1,"default_speed":25.0,"l_f":1.4,"l_p":5.0,"l_r":1.4,"m":1600.0,"name":"thesis-sedan"}'
  duration:
    nanoseconds: 49990000000
  files:
  - duration:
      nanoseconds: 49990000000
    message_count: 20001
    path: thesis_step1_table-2-2.mcap
    starting_time:
      nanoseconds_since_epoch: 1451606400000000000
  message_count: 20001
  relative_file_paths:
  - thesis_step1_table-2-2.mcap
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
  - message_count: 5000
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
  - message_count: 5000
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
  - message_count: 5000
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
  - message_count: 5000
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
  version: 9
