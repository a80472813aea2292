"""Rigid transforms the LiDAR code needs: pose rows, frame changes, constant-velocity deskew.

Float64 4x4 homogeneous matrices throughout; quaternions are (qx, qy, qz, qw) as in every
artifact. SE(3) exp/log come from kiss_imu.lie; quaternion/matrix conversions from scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def pose_to_matrix(xyz_q: np.ndarray) -> np.ndarray:
    """(..., 7) rows x y z qx qy qz qw -> (..., 4, 4) matrices (quaternions are normalised)."""
    xyz_q = np.asarray(xyz_q, dtype=np.float64)
    flat = xyz_q.reshape(-1, 7)
    T = np.tile(np.eye(4), (len(flat), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(flat[:, 3:]).as_matrix()
    T[:, :3, 3] = flat[:, :3]
    return T.reshape(xyz_q.shape[:-1] + (4, 4))


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 7) x y z qx qy qz qw with qw >= 0 (one sign, so outputs are unique)."""
    T = np.asarray(T, dtype=np.float64)
    flat = T.reshape(-1, 4, 4)
    q = Rotation.from_matrix(flat[:, :3, :3]).as_quat()
    q[q[:, 3] < 0] *= -1.0
    out = np.concatenate([flat[:, :3, 3], q], axis=1)
    return out.reshape(T.shape[:-2] + (7,))


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) (..., 4, 4), exact for orthonormal rotations."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def apply(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Map (N, 3) points with one 4x4 transform."""
    return xyz @ T[:3, :3].T + T[:3, 3]


def lidar_to_imu(T_lidar: np.ndarray, T_imu_lidar: np.ndarray) -> np.ndarray:
    """Relative pose of the LiDAR (frame j in frame i) -> the same motion of the IMU frame.

    T_ij^imu = T_il T_ij^lidar T_il^-1, with T_il = T_imu_lidar the LiDAR's pose in the IMU frame.
    Works on (..., 4, 4) stacks.
    """
    return T_imu_lidar @ T_lidar @ invert(T_imu_lidar)


def imu_to_lidar(T_imu: np.ndarray, T_imu_lidar: np.ndarray) -> np.ndarray:
    """Inverse of `lidar_to_imu`: an IMU-frame relative pose (PGO, labels) -> the LiDAR's, for overlap()."""
    return invert(T_imu_lidar) @ T_imu @ T_imu_lidar


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotation matrices (..., 3, 3), via the rotation vector (accurate near 0 and pi)."""
    R = np.asarray(R, dtype=np.float64)
    return np.linalg.norm(Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec(), axis=1).reshape(R.shape[:-2])


def deskew(xyz: np.ndarray, s: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Motion-compensate a sweep into the frame of its last point under constant velocity.

    `s` in [0, 1] is each point's normalised time (1 = the last point); `delta` is the sensor's
    motion over one sweep (previous scan end -> this scan end). A point taken at s is mapped with
    the pose at s relative to the end, exp((s - 1) log(delta)) (constant body twist, the model
    KISS-ICP's deskewing uses).

    Every point shares the twist direction, so exp(tau xi) is applied in closed form (Rodrigues
    and the SE(3) left Jacobian as scalar functions of tau) instead of one 4x4 exponential per
    point: about 10x faster on a 14k-point sweep, same result to rounding.
    """
    from kiss_imu import lie  # here, not at the top: the icp stage's default path then never imports torch

    xyz = np.asarray(xyz, dtype=np.float64)
    xi = np.asarray(lie.se3_log(np.asarray(delta, dtype=np.float64)), dtype=np.float64)
    tau = (np.asarray(s, dtype=np.float64) - 1.0)[:, None]
    K = np.array(lie.hat(xi[:3]))
    KK = K @ K
    # The coefficients are even in tau's sign; the odd powers of tau below carry it.
    a, b, c = (x[:, None] for x in lie.exp_coefficients(tau * xi[:3]))
    rho = xi[3:]
    rotated = xyz + a * tau * (xyz @ K.T) + b * tau * tau * (xyz @ KK.T)   # R(tau) x
    t = tau * rho + b * tau * tau * (K @ rho) + c * tau ** 3 * (KK @ rho)  # V(tau) tau rho
    return rotated + t

