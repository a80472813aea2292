"""LiDAR odometry (KISS-ICP, small_gicp), the symmetric overlap score (paper eq. 7) and per-edge information."""

from kiss_imu.lidar.accuracy import edge_errors, summarise
from kiss_imu.lidar.information import INFO_COLUMNS, information_from_table
from kiss_imu.lidar.overlap import PreparedScan, lidar_pose_from_imu, overlap, prepare
from kiss_imu.lidar.transforms import imu_to_lidar, lidar_to_imu

__all__ = ["PreparedScan", "prepare", "overlap", "lidar_pose_from_imu", "imu_to_lidar", "lidar_to_imu",
           "edge_errors", "summarise", "INFO_COLUMNS", "information_from_table"]
