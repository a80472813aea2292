"""Per-edge 6x6 information of a registered relative pose, from the registration's own point-to-plane residuals.

For an edge (scan i, scan j) with converged LiDAR relative pose T = T_l (scan j in scan i):

    r_k = n_k . (T p_k - q_k)

over scan j voxelised at `icp.degeneracy_voxel` (p_k: one point per voxel, so the count of
residuals does not grow with point density; points inside one voxel share their errors), q_k the
nearest point of scan i's voxel set (the same voxelisation) within `gate` (the stage passes
`overlap.distance`: an inlier is a point the overlap score counts as overlapping), n_k the PCA
normal at q_k from `icp.degeneracy_neighbors` neighbours. Both voxel sets and their normals are
the ones the degeneracy indicator computes (`degeneracy.PlaneCloud`): each scan's normals are
computed once and serve its own indicator and, at the next edge, as the target's planes.

Jacobian with respect to a RIGHT perturbation T Exp(xi), xi = [rot, trans] (kiss_imu.lie's order
and the graph's between factor Log(Z^-1 T_i^-1 T_j), i.e. T_true = Z Exp(eps)), n_k held fixed:

    J_k = [ (p_k x m_k)^T, m_k^T ],   m_k = R^T n_k   (the normal in scan j's frame)

    H = sum_k J_k^T J_k,  sigma^2 = sum_k r_k^2 / (N - 6),  info_l = H / max(sigma, floor)^2

NaN information with N <= 6 inliers (sigma needs N - 6 > 0) or a numerically rank-deficient H.

Frame change: the artifact's pose is T_imu = X T_l X^-1 (X = T_imu_lidar); T_imu Exp(d) =
X T_l Exp(Ad(X^-1) d) X^-1, so d_l = Ad(X^-1) d_imu and info_imu = Ad(X^-1)^T info_l Ad(X^-1).

No torch here (the icp stage never imports it): `se3_adjoint` is the numpy twin of
`kiss_imu.lie.se3_adjoint` (tests compare them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kiss_imu.lidar.degeneracy import PlaneCloud

from kiss_imu.information.table import (INFO_COLUMNS, INFO_PAIRS, INLIERS_COLUMN, SIGMA_COLUMN,  # noqa: F401
                                        info_from_upper, info_upper, information_from_table)


@dataclass(frozen=True)
class Information:
    """info: 6x6, [rot, trans], of the frame it was computed in (NaN when not determined);
    sigma: residual std before the floor (NaN with fewer than 7 inliers); inliers: residual count."""

    info: np.ndarray
    sigma: float
    inliers: int

    @property
    def valid(self) -> bool:
        return bool(np.isfinite(self.info).all())


def nan_information(inliers: int = 0, sigma: float = float("nan")) -> Information:
    return Information(np.full((6, 6), np.nan), float(sigma), int(inliers))


def point_to_plane_jacobian(T: np.ndarray, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(N, 6) d r_k / d xi of r_k = n_k . (T Exp(xi) p_k - q_k) at xi = 0, xi = [rot, trans]."""
    m = n @ T[:3, :3]  # rows R^T n_k
    return np.concatenate([np.cross(p, m), m], axis=1)


def correspondences(target: PlaneCloud, source_points: np.ndarray, T: np.ndarray, gate: float):
    """Source points mapped by T, their nearest target point within `gate` that has a normal.

    Returns (p, q, n) of the inliers (source point in its own frame, target point, target normal).
    """
    if target.tree is None or len(source_points) == 0:
        e = np.empty((0, 3))
        return e, e, e
    x = source_points @ T[:3, :3].T + T[:3, 3]
    idx, sq = target.tree.batch_knn_search(np.ascontiguousarray(x), 1, num_threads=1)
    idx, d = idx[:, 0].astype(np.int64), np.sqrt(sq[:, 0])
    found = (idx >= 0) & (idx < target.n)
    keep = np.zeros(len(x), bool)
    keep[found] = (d[found] <= gate) & target.has_normal[idx[found]]
    j = idx[keep]
    return source_points[keep], target.points[j], target.normals[j]


def point_to_plane_information(target: PlaneCloud, source_points: np.ndarray, T: np.ndarray, gate: float,
                               sigma_floor: float) -> Information:
    """Point-to-plane information of T (scan j in scan i, LiDAR frame) for its right perturbation
    T Exp(xi), xi = [rot, trans]; `source_points` are scan j's voxel set, `target` scan i's PlaneCloud."""
    T = np.asarray(T, dtype=np.float64)
    if not np.isfinite(T).all():
        return nan_information()
    p, q, n = correspondences(target, source_points, T, gate)
    return information_from_residuals(T, p, q, n, sigma_floor)


def information_from_residuals(T: np.ndarray, p: np.ndarray, q: np.ndarray, n: np.ndarray,
                               sigma_floor: float) -> Information:
    """H / max(sigma, floor)^2 from explicit correspondences (p in the source frame, q, n in the target's)."""
    N = len(p)
    if N <= 6:
        return nan_information(N)
    r = np.einsum("ij,ij->i", n, p @ T[:3, :3].T + T[:3, 3] - q)
    sigma = float(np.sqrt(r @ r / (N - 6)))
    J = point_to_plane_jacobian(T, p, n)
    H = J.T @ J
    if np.linalg.matrix_rank(H) < 6:
        return nan_information(N, sigma)
    s = max(sigma, sigma_floor)
    return Information(H / (s * s), sigma, N)


def se3_adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint in [rot, trans] order, [[R, 0], [t^ R, R]]: T Exp(xi) T^-1 = Exp(Ad(T) xi) (= lie.se3_adjoint)."""
    R, t = T[:3, :3], T[:3, 3]
    th = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = th @ R
    return A


def info_lidar_to_imu(info_l: np.ndarray, T_imu_lidar: np.ndarray) -> np.ndarray:
    """Information of T_l (right perturbation) -> of T_imu = X T_l X^-1: Ad(X^-1)^T info_l Ad(X^-1)."""
    X = np.asarray(T_imu_lidar, dtype=np.float64)
    Xinv = np.eye(4)
    Xinv[:3, :3] = X[:3, :3].T
    Xinv[:3, 3] = -X[:3, :3].T @ X[:3, 3]
    A = se3_adjoint(Xinv)
    out = A.T @ info_l @ A
    return 0.5 * (out + out.T)  # exactly symmetric, so the upper triangle holds it all
