"""Per-sweep deskewing sources for the odometry loop (icp.deskew = imu, and the refinement pass).

`run_odometry` asks its deskewer for each sweep's points moved to the sweep's reference time
(its last point). A deskewer answers None where it cannot (the IMU does not cover the sweep,
or the graph has no state there); the loop then falls back to the backend's constant-velocity
deskew and counts the repair.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from kiss_imu.errors import InputError
from kiss_imu.lidar.deskew import gyro_motion, trajectory_motion

log = logging.getLogger(__name__)

FALLBACK_REPAIR = "sweeps_deskewed_constant_velocity"  # counted in the icp summary's repairs


def first_pass_deskewer(icp, imu: pd.DataFrame, t_start_ns, t_end_ns, T_imu_lidar, source: str = "IMU"):
    """The icp stage's deskewer for `icp.deskew` (IcpParams): a GyroDeskew for 'imu', else None
    (the backend deskews at constant velocity, or not at all)."""
    if icp.deskew != "imu":
        return None
    return GyroDeskew(imu, t_start_ns, t_end_ns, T_imu_lidar, icp.imu_max_gap, icp.static_speed, icp.static_rate,
                      source=source)


class _ImuStream:
    """The IMU table as seconds relative to one reference, with coverage checks."""

    def __init__(self, imu: pd.DataFrame, max_gap_s: float, source: str):
        t = imu["t_ns"].to_numpy(np.int64)
        if len(t) < 2 or np.any(np.diff(t) <= 0):
            raise InputError(f"{source}: IMU table t_ns must increase with at least 2 samples to deskew with it")
        self.t_ns = t
        self.gyro = imu[["gx", "gy", "gz"]].to_numpy(np.float64)
        self.acc = imu[["ax", "ay", "az"]].to_numpy(np.float64)
        self.max_gap_ns = int(round(max_gap_s * 1e9))

    def window(self, t0_ns: int, t1_ns: int, t_ref_ns: int):
        """Samples around [t0, t1] (one either side) as (t_s relative to t_ref, gyro, acc); None
        if the stream does not cover the window or has a gap over max_gap inside it."""
        # A sweep may start or end up to one max gap outside the stream (the rate is held there).
        if t0_ns < self.t_ns[0] - self.max_gap_ns or t1_ns > self.t_ns[-1] + self.max_gap_ns:
            return None
        a = max(int(np.searchsorted(self.t_ns, t0_ns, side="right")) - 1, 0)
        b = min(int(np.searchsorted(self.t_ns, t1_ns, side="left")) + 1, len(self.t_ns))
        t = self.t_ns[a:b]
        if len(t) < 2 or np.max(np.diff(t)) > self.max_gap_ns:
            return None
        return (t - t_ref_ns) * 1e-9, self.gyro[a:b], self.acc[a:b]


class GyroDeskew:
    """First pass: rotation from the gyro, translation from the previous relative pose's velocity.

    The gyro bias is the mean rate since the first scan for as long as every edge so far has been
    still (translation under static_speed * dt, rotation under static_rate * dt), then held: the
    static start. Until the first edge refutes it the recording is taken to start still, so the
    first sweeps are already deskewed with that running mean; with no static start it is 0 (logged).
    """

    def __init__(self, imu: pd.DataFrame, t_start_ns: np.ndarray, t_end_ns: np.ndarray, T_imu_lidar: np.ndarray,
                 max_gap_s: float, static_speed: float, static_rate: float, source: str = "IMU"):
        self.imu = _ImuStream(imu, max_gap_s, source)
        self.t_start_ns = np.asarray(t_start_ns, np.int64)
        self.t_end_ns = np.asarray(t_end_ns, np.int64)
        self.T_imu_lidar = np.asarray(T_imu_lidar, np.float64)
        self.static_speed, self.static_rate = static_speed, static_rate
        self._still = True
        self._still_end_ns: int | None = None
        self.bias = self._mean_rate(self.t_end_ns[0])

    def observe(self, i: int, T_imu: np.ndarray | None) -> None:
        """Scan i was registered; T_imu is edge i - 1 -> i (IMU frame), None for the first scan."""
        if not self._still:
            return
        if T_imu is not None:
            dt = (self.t_end_ns[i] - self.t_end_ns[i - 1]) * 1e-9
            still = (np.linalg.norm(T_imu[:3, 3]) < self.static_speed * dt
                     and np.linalg.norm(Rotation.from_matrix(T_imu[:3, :3]).as_rotvec()) < self.static_rate * dt)
            if not still:
                self._still = False
                self.bias = np.zeros(3) if self._still_end_ns is None else self._mean_rate(self._still_end_ns)
                if self._still_end_ns is None:
                    log.warning("no static start: the gyro bias used for deskewing is 0 until the refinement pass")
                else:
                    log.info("static start %.2f s: gyro bias for deskewing %s rad/s",
                             (self._still_end_ns - self.t_end_ns[0]) * 1e-9, np.array2string(self.bias, precision=5))
                return
            self._still_end_ns = int(self.t_end_ns[i])
        # Still so far (or nothing refutes it yet): the mean rate up to the next sweep's end.
        self.bias = self._mean_rate(self.t_end_ns[min(i + 1, len(self.t_end_ns) - 1)])

    def _mean_rate(self, t_ns) -> np.ndarray:
        m = (self.imu.t_ns >= self.t_start_ns[0]) & (self.imu.t_ns <= t_ns)
        return self.imu.gyro[m].mean(axis=0) if m.any() else np.zeros(3)

    def __call__(self, i: int, xyz: np.ndarray, dt_s: np.ndarray, T_prev_imu: np.ndarray | None) -> np.ndarray | None:
        t_ref = int(self.t_end_ns[i])
        t0 = int(self.t_start_ns[i]) + int(np.floor(dt_s.min() * 1e9))
        win = self.imu.window(t0, t_ref, t_ref)
        if win is None:
            return None
        t_s, gyro, _ = win
        v = np.zeros(3)
        if T_prev_imu is not None and i > 1:
            # The previous edge (scan i - 2 -> i - 1, what the odometry passes): its mean velocity in
            # its end frame, carried over unrotated (a constant body-frame velocity, KISS-ICP's own
            # model). Over that edge's own time: scan gaps (a dropped scan) make the periods differ.
            dt = (self.t_end_ns[i - 1] - self.t_end_ns[i - 2]) * 1e-9
            v = T_prev_imu[:3, :3].T @ T_prev_imu[:3, 3] / dt
        tau = (self.t_start_ns[i] - t_ref) * 1e-9 + dt_s
        return gyro_motion(t_s, gyro, self.bias, float(tau.min()), v).apply(xyz, tau, self.T_imu_lidar)


class TrajectoryDeskew:
    """Refinement pass: each sweep from the pose graph's states at the previous and this scan's time."""

    def __init__(self, imu: pd.DataFrame, nodes: pd.DataFrame, t_start_ns: np.ndarray, t_end_ns: np.ndarray,
                 T_imu_lidar: np.ndarray, max_gap_s: float, gravity: float = 9.81, source: str = "IMU"):
        self.imu = _ImuStream(imu, max_gap_s, source)
        self.gravity = np.array([0.0, 0.0, -gravity])  # the graph's world frame: z up
        self.t_start_ns = np.asarray(t_start_ns, np.int64)
        self.t_end_ns = np.asarray(t_end_ns, np.int64)
        self.T_imu_lidar = np.asarray(T_imu_lidar, np.float64)
        t = nodes["t_ns"].to_numpy(np.int64)
        R = Rotation.from_quat(nodes[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)).as_matrix()
        cols = {k: nodes[[f"{k}{a}" for a in ("x", "y", "z")]].to_numpy(np.float64) for k in ("", "v", "bg", "ba")}
        self._states = {int(tn): {"R": R[n], "p": cols[""][n], "v": cols["v"][n], "bg": cols["bg"][n],
                                  "ba": cols["ba"][n]} for n, tn in enumerate(t)}

    def observe(self, i: int, T_imu: np.ndarray | None) -> None:
        """Nothing to learn online: the graph's biases are used."""

    def __call__(self, i: int, xyz: np.ndarray, dt_s: np.ndarray, T_prev_imu: np.ndarray | None) -> np.ndarray | None:
        t_ref = int(self.t_end_ns[i])
        ref = self._states.get(t_ref)
        if ref is None:
            return None
        # Without a state at the previous scan (the first scan, an edge the graph trimmed) the IMU
        # is integrated backwards from this scan's state alone.
        t_prev = int(self.t_end_ns[i - 1]) if i > 0 else t_ref
        prev = self._states.get(t_prev)
        if prev is None:
            t_prev, prev = t_ref, ref
        t0 = min(int(self.t_start_ns[i]) + int(np.floor(dt_s.min() * 1e9)), t_prev)
        win = self.imu.window(t0, t_ref, t_ref)
        if win is None:
            return None
        t_s, gyro, acc = win
        tau = (self.t_start_ns[i] - t_ref) * 1e-9 + dt_s
        motion = trajectory_motion(t_s, gyro, acc, float(tau.min()), {**prev, "tau": (t_prev - t_ref) * 1e-9}, ref,
                                   self.gravity)
        return motion.apply(xyz, tau, self.T_imu_lidar)
