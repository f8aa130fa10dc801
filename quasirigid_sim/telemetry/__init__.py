"""Telemetry: MCAP recording (ROS 2 profile, CDR), rerun logging and replay."""
