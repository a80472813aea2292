"""Symmetric overlap score between two scans under a candidate relative pose (paper eq. 7).

    s_overlap(T_a_b) = 0.5 [ O(A, T_a_b B) + O(B, T_a_b^-1 A) ]

where O(X, Y') is the fraction of the points of Y' whose nearest neighbour in X lies within
`distance`, after both clouds are voxelised (HeLiOS's overlap ratio). Each direction is
normalised by the size of the cloud being mapped, so the score uses both cloud sizes and is
symmetric: overlap(a, b, T) == overlap(b, a, T^-1). Both scans are in their own LiDAR frame;
an IMU-frame relative pose must first go through `transforms.imu_to_lidar` (or
`lidar_pose_from_imu`).

Each scan is voxelised and gets one KD-tree once (`prepare`); that tree is reused for every
pose scored against the scan, so one evaluation costs two exact nearest-neighbour queries
(small_gicp's KD-tree: about twice as fast as scipy's bounded query here, same neighbours).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from kiss_imu.errors import InputError
from kiss_imu.lidar.transforms import apply, imu_to_lidar, invert

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PreparedScan:
    """A voxelised scan (LiDAR frame, float64) and its KD-tree (small_gicp.KdTree)."""

    points: np.ndarray
    tree: object
    voxel_size: float

    @property
    def n(self) -> int:
        return len(self.points)


def voxel_downsample(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """Keep the first point (in input order) of every occupied voxel of edge `voxel_size`.

    First-point (not centroid) keeps measured points and is deterministic for a given input
    order; the output is in order of first occurrence.
    """
    if voxel_size <= 0:
        raise InputError(f"voxel_size = {voxel_size}: expected > 0 (m)")
    if len(xyz) == 0:
        return np.empty((0, 3))
    keys = np.floor(xyz / voxel_size).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    if np.prod(span.astype(np.float64)) < 2.0**62:
        # One int64 per voxel: a 1-D unique is several times faster than unique(axis=0).
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        _, first = np.unique(flat, return_index=True)
    else:
        _, first = np.unique(keys, axis=0, return_index=True)
    return xyz[np.sort(first)]


# kiss_icp's C++ voxeliser keys voxels by int32; beyond this many voxels from the origin use numpy.
_MAX_C_VOXEL = 2.0**30


def voxel_set(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """The same points as `voxel_downsample` (first point per voxel), in an unspecified but
    deterministic order: KISS-ICP's C++ voxeliser, about twice as fast. For uses the order does not
    change (overlap; the degeneracy indicator up to rounding)."""
    if voxel_size <= 0:
        raise InputError(f"voxel_size = {voxel_size}: expected > 0 (m)")
    if len(xyz) == 0 or np.abs(xyz).max() / voxel_size >= _MAX_C_VOXEL:
        return voxel_downsample(xyz, voxel_size)
    from kiss_icp.voxelization import voxel_down_sample
    return np.asarray(voxel_down_sample(np.ascontiguousarray(xyz, dtype=np.float64), float(voxel_size)))


def prepare(xyz: np.ndarray, voxel_size: float, max_range: float = np.inf) -> PreparedScan:
    """Voxelise a scan (N, 3, LiDAR frame) and build its KD-tree; non-finite points are dropped."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"scan points: expected shape (N, 3), got {xyz.shape}")
    keep = np.isfinite(xyz).all(axis=1)
    if np.isfinite(max_range):
        keep &= np.einsum("ij,ij->i", xyz, xyz) <= max_range * max_range
    if not keep.all():
        log.debug("overlap: dropped %d non-finite or out-of-range points", int((~keep).sum()))
    return _with_tree(voxel_set(xyz[keep], voxel_size), voxel_size)


def _with_tree(pts: np.ndarray, voxel_size: float) -> PreparedScan:
    import small_gicp

    tree = small_gicp.KdTree(pts, num_threads=1) if len(pts) else None
    return PreparedScan(points=pts, tree=tree, voxel_size=float(voxel_size))


def overlap_ratio(target: PreparedScan, source_in_target: np.ndarray, distance: float) -> float:
    """O(X, Y'): fraction of the points `source_in_target` (already in X's frame) with a neighbour in X within `distance`."""
    if len(source_in_target) == 0 or target.n == 0:
        return 0.0
    # Exact nearest neighbour (squared distance); compared as a distance so that '<= d' holds
    # exactly as in the definition (and as scipy / the brute-force reference compute it).
    _, sq = target.tree.batch_knn_search(np.ascontiguousarray(source_in_target, dtype=np.float64), 1, num_threads=1)
    return float(np.count_nonzero(np.sqrt(sq[:, 0]) <= distance)) / len(source_in_target)


def overlap(a: PreparedScan, b: PreparedScan, T_a_b: np.ndarray, distance: float) -> float:
    """Symmetric overlap s_overlap in [0, 1]; `T_a_b` (4x4) maps b's points into a's frame."""
    if distance <= 0:
        raise InputError(f"overlap distance = {distance}: expected > 0 (m)")
    T_a_b = np.asarray(T_a_b, dtype=np.float64)
    if T_a_b.shape != (4, 4) or not np.isfinite(T_a_b).all():
        raise InputError(f"overlap pose T_a_b: expected a finite 4x4 matrix, got shape {T_a_b.shape}")
    o_ab = overlap_ratio(a, apply(T_a_b, b.points), distance)
    o_ba = overlap_ratio(b, apply(invert(T_a_b), a.points), distance)
    return 0.5 * (o_ab + o_ba)


# An IMU-frame relative pose (PGO node i -> j) -> the T_a_b that `overlap` takes for scans i (a), j (b).
lidar_pose_from_imu = imu_to_lidar
