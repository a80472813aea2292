"""Simulator of LiDAR + IMU recordings: scenes, trajectories, ray casting, IMU errors, bags."""
