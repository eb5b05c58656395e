"""What the steer nodes and tools share: QoS profiles, parameter ranges, bag I/O.

``steer_common.qos`` -- the QoS profiles of every steer topic (the simulator,
the replay node, the estimator and the controller use the same objects, so
publishers and subscriptions always match); ``steer_common.parameter_ranges``
-- ParameterDescriptor ranges and a node's parameters declared from a table;
``steer_common.spin`` -- the nodes' ``main`` (:func:`~steer_common.spin.run_node`);
``steer_common.bags`` -- rosbag2 (MCAP) bags of
the steering signals, written and read without ROS; ``steer_common.domains``
-- a free ROS domain id in turn, for tests and bench runs.  No package depends on
the simulator package (``steer_sim``) for these.
"""
