"""ROS 2 adapter: the ``sim_node`` node, its parameters and its messages.

Imports rclpy; the physics core (:mod:`quasirigid_sim.core`) does not.
"""
