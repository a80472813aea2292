"""A backend-independent degeneracy indicator of a registered scan.

The point-to-plane information of a scan, with the rotation columns scaled by the RMS range r
so that both blocks are dimensionless:

    H = (1/N) sum_k J_k^T J_k,   J_k = [ n_k^T, (p_k x n_k)^T / r ]

`degeneracy` is the smallest eigenvalue of its translational block H_tt = (1/N) sum n_k n_k^T,
in [0, 1/3]: 0 when some translation leaves every point on its plane (a corridor along its
axis, an open field along the ground), 1/3 for normals spread evenly over all directions.
Translation is what slides on the open stretches (the ground fixes z, roll and pitch; a few far
objects fix yaw), and there the full 6x6 lambda_min did not separate (docs/icp.md: 0.07 against
0.11 elsewhere, with the rotation block setting the minimum on every scan), while H_tt reads
0.13 against 0.26. Point-to-point normal equations cannot show degeneracy: their translation
block is N*I for every scene. small_gicp's own Hessian mixes units and scales with the inlier
count, so the same indicator serves both backends, which makes them comparable.
Normals come from PCA of each point's k nearest neighbours in the voxelised scan (small_gicp's
C++ estimator; `normals` below is the numpy reference it is tested against).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from kiss_imu.lidar.overlap import voxel_set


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


@dataclass(frozen=True)
class PlaneCloud:
    """A scan voxelised (LiDAR frame, float64), its unit PCA normals and KD-tree (small_gicp.KdTree).

    `has_normal` marks the rows whose normal small_gicp could estimate (it writes zeros otherwise);
    `tree` is None with k or fewer points (no normals then). The icp stage builds one per scan and
    uses it twice: for the scan's degeneracy indicator and, at the next edge, as the planes of the
    point-to-plane information (kiss_imu.lidar.information).
    """

    points: np.ndarray
    normals: np.ndarray
    has_normal: np.ndarray
    tree: object

    @property
    def n(self) -> int:
        return len(self.points)


def plane_cloud(xyz: np.ndarray, voxel_size: float, k: int) -> PlaneCloud:
    """Voxelise (first point per voxel) and estimate normals from k neighbours, with one KD-tree for both
    (the same normals as `fast_normals` of the voxel set, bit for bit)."""
    import small_gicp

    pts = voxel_set(np.asarray(xyz, dtype=np.float64), voxel_size)
    if len(pts) <= k:
        return PlaneCloud(pts, np.zeros_like(pts), np.zeros(len(pts), bool), None)
    cloud = small_gicp.PointCloud(pts)
    tree = small_gicp.KdTree(cloud, num_threads=1)
    small_gicp.estimate_normals(cloud, tree, num_neighbors=k, num_threads=1)
    nrm = np.array(cloud.normals()[:, :3])
    return PlaneCloud(pts, nrm, np.einsum("ij,ij->i", nrm, nrm) > 0.5, tree)


def degeneracy(xyz: np.ndarray, voxel_size: float, k: int) -> float:
    """lambda_min(H_tt) of a scan (LiDAR frame) voxelised at `voxel_size`; NaN if k + 1 voxels with normals do not remain."""
    return cloud_degeneracy(plane_cloud(xyz, voxel_size, k), k)


def cloud_degeneracy(cloud: PlaneCloud, k: int) -> float:
    """`degeneracy` of a PlaneCloud built with k neighbours."""
    n = cloud.normals[cloud.has_normal]
    if cloud.n <= k or len(n) <= k:
        return float("nan")
    return float(np.linalg.eigvalsh(n.T @ n / len(n))[0])  # H_tt of the docstring
