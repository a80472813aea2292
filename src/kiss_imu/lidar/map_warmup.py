"""A warm local map for scan-to-map odometry: KISS-ICP run backwards over the recording's start.

KISS-ICP's local map is built from its own poses. A fresh map holds the few viewpoints of the
first scans, so the first registrations are poor, and their points stay in the map (a voxel that
is full takes no more points) and hold the next registrations back until the platform has left
them behind. Measured on the simulator's quadruped (docs/icp.md, "Map warm-up"): the edges of the
first 15 s err 2-3 times more than the later ones, and restarting KISS-ICP with a fresh map in the
middle of a recording repeats that for the next 15 s.

The fix uses what an offline tool has: the recording's future. KISS-ICP registers the scans of the
first `2 * warmup_s` backwards, from the last of them to scan 0; by the time it reaches the start,
its map has matured, so the scans of the first `warmup_s` are registered against a map of many
viewpoints. Those scans, at those poses (expressed in scan 0's frame), fill the map the forward
pass starts from. The forward pass is then the same KISS-ICP run as before; only its first map
differs. No IMU is used here beyond the sweeps' deskewing the caller already does.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kiss_imu.config.icp import IcpParams
from kiss_imu.lidar.backend import Backend
from kiss_imu.lidar.odometry import clean_scan, make_backend, points_in_range
from kiss_imu.lidar.transforms import invert

log = logging.getLogger(__name__)

__all__ = ["WarmMap", "backward_warm_map", "warm_span", "warmed_backend"]


@dataclass
class WarmMap:
    """Sweeps (LiDAR frame, deskewed and cropped as registered) and their poses in scan 0's LiDAR
    frame, in the order the backward pass registered them (from the latest kept scan to scan 0)."""

    frames: list[np.ndarray]
    poses: list[np.ndarray]
    backward_scans: int  # scans the backward pass registered
    repairs: Counter = field(default_factory=Counter)

    def summary(self, map_points: int) -> dict:
        return {"backward_scans": self.backward_scans, "kept_scans": len(self.frames), "map_points": int(map_points),
                "repairs": dict(self.repairs)}


def warm_span(t_ns: np.ndarray, warmup_s: float) -> tuple[int, int]:
    """(last, keep): the backward pass runs over scans 0..last, the first 2 warmup_s (the whole
    recording where it is shorter), and scans 0..keep, the first warmup_s but at most the first
    half of that span (the half the backward pass reaches after its own warm-up), fill the map."""
    t = np.asarray(t_ns, np.int64) - int(t_ns[0])  # integer ns: a scan exactly at the bound is in
    last = int(np.searchsorted(t, round(2e9 * warmup_s), side="right")) - 1
    keep = int(np.searchsorted(t, min(round(1e9 * warmup_s), int(t[last]) // 2), side="right")) - 1
    return last, keep


def backward_warm_map(scan: Callable[[int], tuple[np.ndarray, np.ndarray | None]], t_ns: np.ndarray,
                      deskew: Callable[[int, np.ndarray, np.ndarray], np.ndarray | None] | None,
                      backend: Backend, icp: IcpParams, warmup_s: float, source: str = "scans") -> WarmMap | None:
    """Register scans last..0 of `warm_span` backwards with `backend` (a fresh one), keep 0..keep.

    scan(i) gives scan i's (xyz, dt_s) cleaned as the forward pass cleans it (dt_s None: no usable
    per-point times); deskew(i, xyz, dt_s) its points moved to the sweep's last point, or None
    where it cannot. A sweep that is not deskewed is registered as recorded (counted): the
    backend's own constant-velocity deskew would apply the backward motion forwards in time. A
    scan with too few points is left out of the backward pass (counted). None where the span has
    fewer than three scans, scan 0 has too few points (the map is put in scan 0's frame) or the
    backward pass diverged (logged): the forward pass then starts cold.
    """
    last, keep = warm_span(t_ns, warmup_s)
    if last < 2:
        log.info("%s: %d scan(s) in the first %.3g s: no map warm-up", source, last + 1, 2 * warmup_s)
        return None
    repairs: Counter = Counter()
    frames, poses = [], []
    for i in range(last, -1, -1):
        xyz, dt_s = scan(i)
        if points_in_range(xyz, icp) < icp.min_points:
            repairs["warmup_scans_too_few_points"] += 1
            if i == 0:
                log.warning("%s: scan 0 has too few points for the map warm-up; the forward pass starts cold", source)
                return None
            continue
        moved = None if deskew is None or dt_s is None else deskew(i, xyz, dt_s)
        if moved is None:
            repairs["warmup_sweeps_not_deskewed"] += 1
        reg = backend.register(xyz if moved is None else moved, None)
        if not np.isfinite(reg.pose).all():
            log.warning("%s: the backward map warm-up diverged at scan %d; the forward pass starts cold", source, i)
            return None
        if i <= keep:
            frames.append(reg.points)
            poses.append(reg.pose)
    if repairs:
        log.warning("%s: map warm-up: %s", source, dict(repairs))
    to_first = invert(poses[-1])  # scan 0's pose in the backward pass
    return WarmMap(frames, [to_first @ P for P in poses], last + 1, repairs)


def warmed_backend(reader, t_ns: np.ndarray, deskewer, icp: IcpParams, warmup_s: float,
                   source: str = "scans") -> tuple[Backend, dict | None]:
    """A fresh backend for the forward pass, its map warmed by `backward_warm_map` where the backend
    keeps one (KISS-ICP; small_gicp registers scan to scan and has none) and warmup_s > 0; and the
    warm-up's summary (None where there was none). reader.scan(i) gives scan i; deskewer(i, xyz,
    dt_s, None) moves a sweep to its last point (a stateless deskewer: the refinement's)."""
    backend = make_backend(icp)
    if warmup_s <= 0 or not hasattr(backend, "preload_map"):
        if warmup_s > 0:
            log.info("%s: the %s backend keeps no map: no map warm-up", source, icp.backend)
        return backend, None
    repairs: Counter = Counter()
    warm = backward_warm_map(lambda i: clean_scan(*reader.scan(i), i, repairs, source), t_ns,
                             None if deskewer is None else (lambda i, xyz, dt: deskewer(i, xyz, dt, None)),
                             make_backend(icp), icp, warmup_s, source)
    if warm is None:
        return backend, None
    warm.repairs.update(repairs)
    n = backend.preload_map(warm.frames, warm.poses)
    log.info("%s: map warmed by a backward pass over %d scans: %d scans, %d map points", source,
             warm.backward_scans, len(warm.frames), n)
    return backend, warm.summary(n)
