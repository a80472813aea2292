"""LiDAR odometry over a sequence: one edge per consecutive scan pair, with per-edge diagnostics.

Edges are relative poses of the IMU frame at scan j's time in the IMU frame at scan i's time,
both at the convention KISS-ICP deskews to: the scan's last point (`t_end_ns`). Every failure
(too few points, a non-finite or non-converged registration, a motion faster than the platform
can move, a degenerate scene) is flagged on its edge (`ok`, `fail_reason`) and counted per edge;
a scan that could not be registered flags both edges it belongs to; a flagged edge keeps the
backend's estimate (or, for a scan not registered, the constant-velocity prediction) so the
chain stays complete, and downstream stages decide what to do with it.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from kiss_imu.config.icp import IcpParams, OverlapParams
from kiss_imu.errors import InputError
from kiss_imu.lidar.backend import Backend
from kiss_imu.lidar.edge_extras import EdgeExtras, ExtrasProcess, WorkerError
from kiss_imu.lidar.imu_deskew import FALLBACK_REPAIR
from kiss_imu.lidar.information import INFO_COLUMNS, INLIERS_COLUMN, SIGMA_COLUMN, info_lidar_to_imu, info_upper
from kiss_imu.lidar.transforms import invert, lidar_to_imu, matrix_to_pose, rotation_angle

log = logging.getLogger(__name__)

EDGE_SCHEMA = pa.schema([
    ("edge", pa.int32()), ("t_i_ns", pa.int64()), ("t_j_ns", pa.int64()),
    ("x", pa.float64()), ("y", pa.float64()), ("z", pa.float64()),
    ("qx", pa.float64()), ("qy", pa.float64()), ("qz", pa.float64()), ("qw", pa.float64()),
    ("overlap", pa.float64()), ("n_points", pa.int32()), ("iterations", pa.int32()),
    ("degeneracy", pa.float64()), ("ok", pa.bool_()), ("fail_reason", pa.string()),
    # 6x6 point-to-plane information of the pose, IMU frame, [rot, trans], upper triangle row-major
    # (kiss_imu.lidar.information: information_from_table rebuilds the matrices); NaN if not determined
    *((c, pa.float64()) for c in INFO_COLUMNS),
    (SIGMA_COLUMN, pa.float64()), (INLIERS_COLUMN, pa.int32()),
])

# fail_reason values (joined with ';' when several apply)
TOO_FEW_POINTS = "too_few_points"
DIVERGED = "diverged"
NOT_CONVERGED = "not_converged"
TOO_FAST = "implausible_translation"
TOO_FAST_ROT = "implausible_rotation"
DEGENERATE = "degenerate"


def make_backend(params: IcpParams) -> Backend:
    if params.backend == "kiss_icp":
        from kiss_imu.lidar.kiss_backend import KissIcpBackend
        return KissIcpBackend(params)
    from kiss_imu.lidar.gicp_backend import SmallGicpBackend
    return SmallGicpBackend(params)


@dataclass
class OdometryResult:
    edges: pa.Table
    failures: Counter = field(default_factory=Counter)
    repairs: Counter = field(default_factory=Counter)
    reg_time_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    no_information: int = 0  # edges whose information is NaN (< 7 inliers or a rank-deficient H)

    def summary(self) -> dict:
        n = self.edges.num_rows
        t = self.reg_time_s
        return {"edges": n, "failed": int(n - sum(self.edges.column("ok").to_pylist())),
                "failures": dict(sorted(self.failures.items())), "repairs": dict(sorted(self.repairs.items())),
                "edges_without_information": int(self.no_information),
                "reg_time_s": {"median": float(np.median(t)) if len(t) else None,
                               "p95": float(np.percentile(t, 95)) if len(t) else None,
                               "total": float(t.sum())}}


def run_odometry(scans: Iterable[tuple[int, np.ndarray, np.ndarray]], t_ns: np.ndarray, T_imu_lidar: np.ndarray,
                 icp: IcpParams, ov: OverlapParams, backend: Backend | None = None,
                 source: str = "scans", workers: int = 1, deskewer=None) -> OdometryResult:
    """Register scans in order; `t_ns[i]` is scan i's time (its last point), `T_imu_lidar` the extrinsic.

    `scans` yields (i, xyz (N, 3) LiDAR frame, dt_s (N,) seconds from the scan start), as
    kiss_imu.io.scans.ScanReader does. `source` names the input in error messages. `workers`:
    1 computes overlap, degeneracy and information in one worker process beside the registration,
    0 in-process (same edges, bit for bit). `deskewer` (kiss_imu.lidar.imu_deskew: GyroDeskew,
    TrajectoryDeskew) moves each sweep's points to its last point's time before registration (the
    backend's own deskew off); where it cannot (None), the backend deskews at constant velocity
    and the repair is counted.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if np.any(np.diff(t_ns) <= 0):
        k = int(np.argmax(np.diff(t_ns) <= 0))
        raise InputError(f"{source}: scan times must increase; scan {k + 1} at {t_ns[k + 1]} ns "
                         f"follows scan {k} at {t_ns[k]} ns")
    if workers not in (0, 1):
        raise InputError(f"run_odometry workers = {workers}: expected 0 (in-process) or 1 (one worker process)")
    T_imu_lidar = np.asarray(T_imu_lidar, dtype=np.float64)
    backend = backend if backend is not None else make_backend(icp)
    out = _Edges(source)
    # Overlap, degeneracy and information of scan i run in a worker process while this one
    # registers scan i + 1 (edge_extras.py: threads do not overlap here, the GIL). Results are
    # collected in scan order and are the in-process bits (workers=0).
    extras = ExtrasProcess(icp, ov) if workers else EdgeExtras(icp, ov)
    pending: deque = deque()  # (edge fields, scan index of its result) in scan order
    prev_pose = None
    prev_T_imu = None  # the previous edge in the IMU frame: the deskewer's velocity
    prev_scan_reasons: list[str] = []  # a scan not registered taints both of its edges
    expected = 0
    failed = True
    try:
        for i, xyz, dt_s in scans:
            if i != expected:
                raise InputError(f"{source}: expected scan {expected}, got scan {i} (scans must come in order)")
            expected += 1
            if i >= len(t_ns):
                raise InputError(f"{source}: scan {i} has no time (index has {len(t_ns)} scans)")
            xyz, dt_s = clean_scan(xyz, dt_s, i, out.repairs, source)
            scan_reasons: list[str] = []
            n_in_range = points_in_range(xyz, icp)
            start = time.perf_counter()
            edge_reasons: list[str] = []
            if n_in_range < icp.min_points:
                scan_reasons.append(TOO_FEW_POINTS)
                pose = backend.predict() if prev_pose is not None else np.eye(4)
                backend.skip(pose)
                points, n_used, iterations = np.empty((0, 3)), n_in_range, 0
            else:
                pts, times = xyz, dt_s
                if deskewer is not None and dt_s is not None:
                    moved = deskewer(i, xyz, dt_s, prev_T_imu)
                    if moved is None:
                        out.repairs[FALLBACK_REPAIR] += 1
                        log.log(logging.WARNING if out.repairs[FALLBACK_REPAIR] <= 5 else logging.DEBUG,
                                "%s: scan %d: no IMU/trajectory over the sweep; deskewed at constant velocity",
                                source, i)
                    else:
                        pts, times = moved, None
                reg = backend.register(pts, times)
                pose, points, n_used, iterations = reg.pose, reg.points, reg.n_points, reg.iterations
                if not reg.converged:
                    edge_reasons.append(NOT_CONVERGED)
                if not np.isfinite(pose).all():
                    scan_reasons.append(DIVERGED)
                    pose = backend.predict() if prev_pose is not None else np.eye(4)
                    if not np.isfinite(pose).all():
                        pose = prev_pose if prev_pose is not None else np.eye(4)
                    backend.skip(pose)
            out.times.append(time.perf_counter() - start)  # registration only (extras run beside it)
            T_l = None if prev_pose is None else invert(prev_pose) @ pose
            prev_T_imu = None if T_l is None else lidar_to_imu(T_l, T_imu_lidar)
            if deskewer is not None:
                deskewer.observe(i, prev_T_imu)
            if workers:
                extras.submit(points, T_l)
                task = i
            else:
                task = extras.step(points, T_l)
            if prev_pose is not None:
                reasons = list(dict.fromkeys(prev_scan_reasons + scan_reasons + edge_reasons))
                dt = (t_ns[i] - t_ns[i - 1]) * 1e-9
                if np.linalg.norm(T_l[:3, 3]) > icp.max_speed * dt:
                    reasons.append(TOO_FAST)
                if rotation_angle(T_l[:3, :3]) > icp.max_rotation_rate * dt:
                    reasons.append(TOO_FAST_ROT)
                pose7 = matrix_to_pose(lidar_to_imu(T_l, T_imu_lidar))
                pending.append(((i - 1, t_ns[i - 1], t_ns[i], pose7, n_used, iterations, reasons, icp, T_imu_lidar),
                                task))
            while pending and (len(pending) > _MAX_PENDING or not workers or extras.ready(pending[0][1])):
                out.add(*pending.popleft(), extras)
            prev_pose, prev_scan_reasons = pose, scan_reasons
        while pending:
            out.add(*pending.popleft(), extras)
        failed = False
    finally:
        if workers:
            extras.close(timeout=2.0 if failed else 60.0)  # the child is always reaped
    if expected < len(t_ns):
        raise InputError(f"{source}: index has {len(t_ns)} scans but only {expected} were read")
    return out.result()


_MAX_PENDING = 64  # edges kept waiting for their worker result before the main loop waits for the oldest


class _Edges:
    """Edge rows in order, with failure counts and the flagged-edge log."""

    def __init__(self, source: str):
        self.source = source
        self.failures, self.repairs = Counter(), Counter()
        self.rows: dict[str, list] = {f.name: [] for f in EDGE_SCHEMA}
        self.times: list[float] = []
        self.n_warned = 0
        self.n_no_information = 0

    def add(self, fields, task, extras) -> None:
        edge, t_i, t_j, pose7, n_used, iterations, reasons, icp, T_imu_lidar = fields
        if isinstance(task, tuple):
            score, deg, info = task
        else:
            try:
                score, deg, info = extras.result(task)
            except WorkerError as e:  # name the edge and the input; the worker's traceback follows
                raise WorkerError(f"{self.source}: overlap/degeneracy/information of edge {edge} "
                                  f"(scans {edge}-{edge + 1}): {e}") from None
        if deg < icp.min_degeneracy:  # NaN (too few points) is already flagged as such
            reasons = reasons + [DEGENERATE]
        for r in reasons:
            self.failures[r] += 1
        _append(self.rows, edge, t_i, t_j, pose7, score, n_used, iterations, deg, reasons)
        # The information does not flag the edge: too few inliers or a rank-deficient H leave it NaN
        # (counted) and `ok` as the other checks set it.
        if not info.valid:
            self.n_no_information += 1
        for c, v in zip(INFO_COLUMNS, info_upper(info_lidar_to_imu(info.info, T_imu_lidar))):
            self.rows[c].append(float(v))
        self.rows[SIGMA_COLUMN].append(float(info.sigma))
        self.rows[INLIERS_COLUMN].append(int(info.inliers))
        if reasons:
            self.n_warned += 1
            level = logging.WARNING if self.n_warned <= 10 else logging.DEBUG  # the total is logged below
            log.log(level, "%s: edge %d (scans %d-%d) flagged: %s", self.source, edge, edge, edge + 1,
                    ";".join(reasons))

    def result(self) -> OdometryResult:
        table = pa.table(self.rows, schema=EDGE_SCHEMA)
        log.info("%s: %d edges, %d flagged %s, %d without information", self.source, table.num_rows,
                 sum(1 for ok in self.rows["ok"] if not ok), dict(self.failures), self.n_no_information)
        return OdometryResult(edges=table, failures=self.failures, repairs=self.repairs,
                              reg_time_s=np.asarray(self.times[1:]), no_information=self.n_no_information)


def points_in_range(xyz: np.ndarray, icp: IcpParams) -> int:
    """Points inside [min_range, max_range]: a scan with fewer than icp.min_points is not registered."""
    r2 = np.einsum("ij,ij->i", xyz, xyz)
    return int(np.count_nonzero((r2 <= icp.max_range**2) & (r2 >= icp.min_range**2)))


def clean_scan(xyz: np.ndarray, dt_s: np.ndarray, i: int, repairs: Counter, source: str):
    """Drop non-finite points (counted); per-point times that cannot deskew become None (counted)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    dt_s = np.asarray(dt_s, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or dt_s.shape != (len(xyz),):
        raise InputError(f"{source}: scan {i}: expected xyz (N, 3) and dt_s (N,), got {xyz.shape} and {dt_s.shape}")
    good = np.isfinite(xyz).all(axis=1) & np.isfinite(dt_s)
    if not good.all():
        repairs["non_finite_points_dropped"] += int((~good).sum())
        xyz, dt_s = xyz[good], dt_s[good]
    if len(dt_s) and np.ptp(dt_s) <= 0.0:
        repairs["scans_without_point_times_not_deskewed"] += 1
        log.warning("%s: scan %d: all %d points share one time; registered without deskewing", source, i, len(dt_s))
        return xyz, None
    return xyz, dt_s


def _append(rows, edge, t_i, t_j, pose7, score, n_used, iterations, deg, reasons) -> None:
    for k, v in zip(("x", "y", "z", "qx", "qy", "qz", "qw"), pose7):
        rows[k].append(float(v))
    rows["edge"].append(int(edge))
    rows["t_i_ns"].append(int(t_i))
    rows["t_j_ns"].append(int(t_j))
    rows["overlap"].append(float(score))
    rows["n_points"].append(int(n_used))
    rows["iterations"].append(int(iterations))
    rows["degeneracy"].append(float(deg))
    rows["ok"].append(not reasons)
    rows["fail_reason"].append(";".join(reasons))
