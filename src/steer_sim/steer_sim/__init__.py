"""Closed-loop driving simulator of the steer workspace (ROS 2 node ``simulator``).

``steer_sim.simulation`` is the ROS-free core, ``steer_sim.qos`` the QoS
profiles shared with the estimator, ``steer_sim.simulator_node`` the node.
"""
