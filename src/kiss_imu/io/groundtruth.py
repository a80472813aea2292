"""Ground-truth trajectories: TUM, KITTI, CSV with named columns, or pose messages in the bag.

Every source becomes (t_ns int64, xyz (N,3), quat xyzw (N,4)) of the IMU frame in the
source's world. A source giving the LiDAR's pose is mapped with T_W_imu = T_W_lidar T_lidar_imu
(right-multiplication only: the world frame stays the source's).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from kiss_imu.errors import InputError
from kiss_imu.io.decimal_time import decimal_to_ns
from kiss_imu.io.tum import read_tum

log = logging.getLogger(__name__)

POSE_COLUMNS = ["t", "x", "y", "z", "qx", "qy", "qz", "qw"]
POSE_MSGTYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry",
                 "geometry_msgs/msg/PoseWithCovarianceStamped")
_UNIT_NS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}


def read_kitti(path: str | Path, times_path: str | Path, time_offset_s: float = 0.0):
    """KITTI poses (12 numbers, 3x4 row-major per line) with times from a separate file."""
    path, times_path = Path(path), Path(times_path)
    for p in (path, times_path):
        if not p.exists():
            raise InputError(f"ground-truth file {p} does not exist")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 12:
            raise InputError(f"{path}:{lineno}: expected 12 numbers (3x4 pose row-major), got {len(parts)}")
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            raise InputError(f"{path}:{lineno}: not a number in {line!r}") from None
    times = [ln.strip() for ln in times_path.read_text().splitlines() if ln.strip()]
    if len(times) != len(rows):
        raise InputError(f"{times_path}: {len(times)} times but {path} has {len(rows)} poses; expected equal")
    try:
        offset = decimal_to_ns(repr(float(time_offset_s)))
        t_ns = np.array([decimal_to_ns(t) for t in times], dtype=np.int64) + offset
    except ValueError:
        raise InputError(f"{times_path}: expected one time in seconds per line") from None
    M = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    quat = _matrix_to_quat(M[:, :, :3], path)
    return t_ns, M[:, :, 3].copy(), quat


def read_csv_poses(path: str | Path, columns: dict[str, str], time_unit: str = "s"):
    """A CSV with a header row; `columns` maps t,x,y,z,qx,qy,qz,qw to its column names."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"ground-truth file {path} does not exist")
    names = {k: columns.get(k, k) for k in POSE_COLUMNS}
    frame = pd.read_csv(path, dtype=str, skipinitialspace=True)
    frame.columns = [c.strip().lstrip("#").strip() for c in frame.columns]
    missing = [f"{k} -> {v!r}" for k, v in names.items() if v not in frame.columns]
    if missing:
        raise InputError(f"{path}: column(s) {missing} not found; the file has {list(frame.columns)}; "
                         f"map them with sequences.<key>.ground_truth.columns")
    cols = [names[k] for k in POSE_COLUMNS]
    empty = frame[cols].isna()
    if empty.to_numpy().any():
        row, col = np.argwhere(empty.to_numpy())[0]
        # +2: the header is line 1 and rows count from 0.
        raise InputError(f"{path}:{int(row) + 2}: column {cols[col]!r} is empty; expected a number in every "
                         f"pose column")
    try:
        values = frame[cols[1:]].astype(np.float64).to_numpy()
        # Exact decimal parsing in every unit: float64 loses the last digits of epoch stamps.
        t_ns = np.array([decimal_to_ns(v, _UNIT_NS[time_unit]) for v in frame[names["t"]]], dtype=np.int64)
    except ValueError as exc:
        raise InputError(f"{path}: non-numeric value: {exc}") from None
    return t_ns, values[:, :3], values[:, 3:]


def pose_from_msg(msg: Any) -> tuple[int, list[float], list[float]]:
    """(t_ns, xyz, quat xyzw) of a PoseStamped, Odometry or PoseWithCovarianceStamped."""
    pose = msg.pose
    while hasattr(pose, "pose"):  # Odometry.pose.pose, PoseWithCovariance.pose
        pose = pose.pose
    st = msg.header.stamp
    p, q = pose.position, pose.orientation
    return int(st.sec) * 1_000_000_000 + int(st.nanosec), [p.x, p.y, p.z], [q.x, q.y, q.z, q.w]


def clean_poses(t_ns, xyz, quat, source: str):
    """Sort by time, drop duplicate times, normalise quaternions (a zero one is an error).

    Returns (t_ns, xyz, quat, late, dup): the cleaned poses, the times of poses that came after a
    later one in the source (sorted into place) and of those dropped for a repeated time."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    quat = np.asarray(quat, dtype=np.float64).reshape(-1, 4)
    if len(t_ns) == 0:
        raise InputError(f"ground truth {source}: no poses")
    norm = np.linalg.norm(quat, axis=1)
    bad = ~np.isfinite(norm) | (norm < 1e-9) | ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"ground truth {source}: pose {i} (t={t_ns[i]} ns) has a zero or non-finite "
                         f"quaternion/position {quat[i].tolist()} {xyz[i].tolist()}")
    late = t_ns[1:][t_ns[1:] < np.maximum.accumulate(t_ns)[:-1]]
    if len(late):
        log.warning("ground truth %s: sorted %d poses that came after a later one", source, len(late))
    order = np.argsort(t_ns, kind="stable")
    t_ns, xyz, quat = t_ns[order], xyz[order], quat[order] / norm[order, None]
    keep = np.ones(len(t_ns), dtype=bool)
    keep[1:] = np.diff(t_ns) > 0
    dup = t_ns[~keep]
    if len(dup):
        log.warning("ground truth %s: dropped %d poses with duplicate times", source, len(dup))
    return t_ns[keep], xyz[keep], quat[keep], late, dup


def to_imu_frame(xyz, quat, frame: str, T_imu_lidar: np.ndarray):
    """Map poses of `frame` ('imu' or 'lidar') in world to poses of the IMU frame in world."""
    if frame == "imu":
        return xyz, quat
    T_lidar_imu = np.linalg.inv(T_imu_lidar)
    R_wl = Rotation.from_quat(quat)
    R_wi = R_wl * Rotation.from_matrix(T_lidar_imu[:3, :3])
    p_wi = xyz + R_wl.apply(T_lidar_imu[:3, 3])
    return p_wi, R_wi.as_quat()


def read_groundtruth_file(gt: Any, root: Path):
    """Read a file source of a GroundTruth params section -> (t_ns, xyz, quat xyzw) in its frame."""
    path = root / gt.path
    if gt.format == "tum":
        t, xyz, q = read_tum(path)
        t = t + decimal_to_ns(repr(float(gt.time_offset_s)))
        return t, xyz, q
    if gt.format == "kitti":
        return read_kitti(path, root / gt.times_path, gt.time_offset_s)
    if gt.format == "csv":
        t, xyz, q = read_csv_poses(path, dict(gt.columns), gt.csv_time_unit)
        return t + decimal_to_ns(repr(float(gt.time_offset_s))), xyz, q
    raise ValueError(f"not a file source: {gt.format}")


def _matrix_to_quat(R: np.ndarray, path: Path) -> np.ndarray:
    err = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    if (err > 1e-4).any():
        i = int(np.argmax(err))
        raise InputError(f"{path}: pose {i} has a rotation that is not orthonormal (error {err[i]:.2e})")
    return Rotation.from_matrix(R).as_quat()


GT_COLUMNS = ["t_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]


def interpolate_poses(gt: pd.DataFrame, t_ns: np.ndarray, what: str = "queries") -> np.ndarray:
    """Ground truth (gt.parquet columns) at times t_ns: position linear, rotation slerp -> (M, 4, 4).

    `what` names the query times in the error raised when they leave the ground truth's span."""
    missing = [c for c in GT_COLUMNS if c not in gt.columns]
    if missing:
        raise InputError(f"ground truth lacks column(s) {missing}; expected {GT_COLUMNS}")
    t = gt["t_ns"].to_numpy(np.int64)
    if np.any(np.diff(t) <= 0):
        raise InputError("ground truth: t_ns must increase strictly")
    q = np.asarray(t_ns, dtype=np.int64)
    if len(q) and (q.min() < t[0] or q.max() > t[-1]):
        raise InputError(f"ground truth spans [{t[0]}, {t[-1]}] ns but {what} need [{q.min()}, {q.max()}] ns")
    ts = (t - t[0]) * 1e-9
    qs = (q - t[0]) * 1e-9
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = Slerp(ts, Rotation.from_quat(gt[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)))(qs).as_matrix()
    for k, c in enumerate("xyz"):
        T[:, k, 3] = np.interp(qs, ts, gt[c].to_numpy(np.float64))
    return T
