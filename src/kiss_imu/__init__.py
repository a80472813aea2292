"""KISS-IMU: self-supervised inertial odometry from LiDAR pseudo-labels."""

__version__ = "0.1.0"
