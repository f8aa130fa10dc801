"""ROS 2 adapter: the topic table and messages, the node's parameters, the node lifecycle.

Imports rclpy and the core only; the executables are in :mod:`quasirigid_sim.nodes`.
"""
