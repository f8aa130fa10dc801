"""The two executables, above every other room: ``sim_node`` and ``recorder_node``.

They tie the core, the ROS adapter (:mod:`..ros`: messages, parameters,
lifecycle) and the telemetry writers (:mod:`..telemetry`); nothing imports them.
"""
