"""Closed-loop driving simulator of the steer workspace (ROS 2 node ``simulator``).

``steer_sim.simulation`` is the ROS-free core, ``steer_sim.simulator_node`` the
node, ``steer_sim.replay_node`` plays bags, ``steer_sim.record`` writes them
(``steer-record``).  The QoS profiles and bag I/O it shares with the other
packages are in ``steer_common``.
"""
