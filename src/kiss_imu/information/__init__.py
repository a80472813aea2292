"""Information (inverse covariance) of every factor of the pose graph, from sensor models.

Below both the graph (graph/sequence.py) and the evaluation (eval/): the IMU's noise model
(`ImuNoise`: a Kalibr-style imu.yaml), the information of IMU factors from a propagated
covariance, of ICP factors from each edge's registration information (eq. 11's overlap and
kappa as dimensionless multipliers on it), and of the bias random walk.
"""

from kiss_imu.information.builders import (Repairs, adaptive_icp_information, floor_covariance, icp_information,
                                           imu_information, positive_definite)
from kiss_imu.information.imu_noise import ImuNoise

__all__ = ["ImuNoise", "Repairs", "imu_information", "icp_information", "adaptive_icp_information",
           "floor_covariance", "positive_definite"]
