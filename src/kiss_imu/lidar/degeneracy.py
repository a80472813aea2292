"""A backend-independent degeneracy indicator of a registered scan.

The point-to-plane information of a scan, with the rotation columns scaled by the RMS range r
so that both blocks are dimensionless:

    H = (1/N) sum_k J_k^T J_k,   J_k = [ n_k^T, (p_k x n_k)^T / r ]

`degeneracy` is the smallest eigenvalue of H (0 = some motion leaves every point on its plane:
a corridor along its axis, an open field along the ground; larger = better constrained).
Point-to-point normal equations cannot show this: their translation block is N*I for every
scene. small_gicp's own Hessian mixes rotation and translation units and scales with the
inlier count, so the same indicator is used for both backends, which makes them comparable.
Normals come from PCA of each point's k nearest neighbours in the voxelised scan (small_gicp's
C++ estimator; `normals` below is the numpy reference it is tested against).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from kiss_imu.lidar.overlap import voxel_downsample


def normals(xyz: np.ndarray, k: int) -> np.ndarray:
    """Unit normals (N, 3) by PCA of each point's k nearest neighbours (the least-variance axis)."""
    k = min(k, len(xyz))
    _, idx = cKDTree(xyz).query(xyz, k=k)
    nb = xyz[idx]
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def fast_normals(xyz: np.ndarray, k: int) -> np.ndarray:
    """Same as `normals` through small_gicp (C++); rows with too few neighbours are zero."""
    import small_gicp

    cloud = small_gicp.PointCloud(xyz)
    small_gicp.estimate_normals(cloud, num_neighbors=k, num_threads=1)
    return np.asarray(cloud.normals())[:, :3]


def point_to_plane_information(xyz: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The 6x6 H above, order [translation, rotation/r]."""
    r = np.sqrt(np.mean(np.einsum("ij,ij->i", xyz, xyz)))
    J = np.concatenate([n, np.cross(xyz, n) / max(r, 1e-9)], axis=1)
    return J.T @ J / len(xyz)


def degeneracy(xyz: np.ndarray, voxel_size: float, k: int) -> float:
    """Smallest eigenvalue of H for a scan (LiDAR frame); NaN if fewer than k + 1 voxels remain."""
    pts = voxel_downsample(np.asarray(xyz, dtype=np.float64), voxel_size)
    if len(pts) <= k:
        return float("nan")
    n = fast_normals(pts, k)
    good = np.einsum("ij,ij->i", n, n) > 0.5
    if good.sum() <= k:
        return float("nan")
    H = point_to_plane_information(pts[good], n[good])
    return float(np.linalg.eigvalsh(H)[0])
