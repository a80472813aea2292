"""Motion compensation of a sweep from the IMU (docs/icp.md, "Deskewing").

A sweep's points are taken over its scan period while the body moves; each point is moved to
where it would have been seen from the IMU frame at one reference time, the sweep's last point
(`t_end_ns`, the time of the scan's edges). The motion over the sweep is a `SweepMotion`: knots
at IMU sample times, each with the pose of the IMU frame relative to the reference pose, and
within a knot interval a constant body rate (the gyro's) and a constant velocity. Two sources:

- `gyro_motion` (icp.deskew = imu, first pass): rotation integrated from the bias-corrected gyro,
  translation from the velocity of the previous relative pose (constant velocity);
- `trajectory_motion` (refinement pass): the pose-graph trajectory, i.e. the IMU integrated
  from the graph's state at the previous scan (velocity, biases, gravity), its end-point drift
  spread linearly so that it meets the graph's pose at the reference time.

Rotations here are plain numpy (Rodrigues): the icp stage does not import torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

GRAVITY = np.array([0.0, 0.0, -9.81])  # the graph's world gravity (graph/sequence.py, docs/math.md)


@dataclass(frozen=True)
class SweepMotion:
    """Pose of the IMU frame at time tau (s, relative to the reference time) in the reference frame.

    tau (K,) ascending knot times; R (K, 3, 3) and p (K, 3) the pose at each knot; w (K, 3) the
    body rate (rad/s, body frame) and u (K, 3) the velocity (m/s, reference frame) held from knot
    k to k + 1. A time before the first knot or after the last extrapolates the nearest interval.
    """

    tau: np.ndarray
    R: np.ndarray
    p: np.ndarray
    w: np.ndarray
    u: np.ndarray

    def pose_at(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3, 3) rotations and (N, 3) positions at times tau (N,)."""
        k, h = self._locate(tau)
        return self.R[k] @ _exp(self.w[k] * h[:, None]), self.p[k] + self.u[k] * h[:, None]

    def apply(self, xyz_lidar: np.ndarray, tau: np.ndarray, T_imu_lidar: np.ndarray) -> np.ndarray:
        """Points (N, 3) in the LiDAR frame at their times tau -> the LiDAR frame at the reference time."""
        k, h = self._locate(tau)
        R_il, t_il = T_imu_lidar[:3, :3], T_imu_lidar[:3, 3]
        x = xyz_lidar @ R_il.T + t_il                                  # IMU frame at the point's time
        x = _rotate(self.w[k] * h[:, None], x)                         # ... at knot k
        x = np.einsum("nij,nj->ni", self.R[k], x) + self.p[k] + self.u[k] * h[:, None]  # reference frame
        return (x - t_il) @ R_il                                       # LiDAR frame at the reference time

    def _locate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=np.float64)
        k = np.clip(np.searchsorted(self.tau, tau, side="right") - 1, 0, len(self.tau) - 1)
        return k, tau - self.tau[k]


def knot_times(t_imu_s: np.ndarray, tau0: float, *extra: float) -> np.ndarray:
    """Knots over [tau0, 0]: its ends, the IMU sample times inside and `extra` times (all relative
    to the reference), ascending and distinct."""
    inside = t_imu_s[(t_imu_s > tau0) & (t_imu_s < 0.0)]
    return np.unique(np.concatenate([[tau0], inside, [t for t in extra if tau0 < t < 0.0], [0.0]]))


def midpoint_rates(t_imu_s: np.ndarray, values: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """The signal interpolated linearly at each knot interval's midpoint (K - 1, 3)."""
    mid = 0.5 * (knots[:-1] + knots[1:])
    return np.stack([np.interp(mid, t_imu_s, values[:, c]) for c in range(values.shape[1])], axis=1)


def rotation_increments(t_imu_s: np.ndarray, gyro: np.ndarray, bias: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Rotation vectors (K - 1, 3) of the body over each knot interval, for the bias-corrected rate
    interpolated linearly between samples: (a + b) h / 2 + (a x b) h^2 / 12, a and b the rates at
    the interval's ends (second-order Magnus; the cross term is the coning correction, which
    keeps a 400 Hz gyro on a swaying body within about 1 urad over a sweep instead of 30)."""
    r = np.stack([np.interp(knots, t_imu_s, gyro[:, c]) for c in range(3)], axis=1) - np.asarray(bias, np.float64)
    a, b, h = r[:-1], r[1:], np.diff(knots)[:, None]
    return 0.5 * (a + b) * h + np.cross(a, b) * h * h / 12.0


def gyro_motion(t_imu_s: np.ndarray, gyro: np.ndarray, bias: np.ndarray, tau0: float,
                velocity: np.ndarray) -> SweepMotion:
    """Rotation from the bias-corrected gyro over [tau0, 0]; translation -velocity * (0 - tau)
    (the reference frame's velocity held over the sweep). IMU times t_imu_s are relative to the
    reference; they must cover [tau0, 0] (the caller checks)."""
    knots = knot_times(t_imu_s, tau0)
    phi = rotation_increments(t_imu_s, gyro, bias, knots)
    w = phi / np.diff(knots)[:, None]
    R = _chain_backward(Rotation.from_rotvec(phi))
    v = np.broadcast_to(np.asarray(velocity, dtype=np.float64), (len(knots), 3))
    return SweepMotion(tau=knots, R=R, p=v * knots[:, None], w=np.vstack([w, w[-1:]]), u=np.array(v))


def trajectory_motion(t_imu_s: np.ndarray, gyro: np.ndarray, acc: np.ndarray, tau0: float,
                      prev: dict, ref: dict, gravity: np.ndarray = GRAVITY) -> SweepMotion:
    """The IMU integrated forward from the graph state `prev` (at time prev['tau'] <= 0) with its
    biases, corrected linearly in time so that it ends on the graph pose `ref` (at tau = 0).

    States are dicts of R (3, 3), p (3,), v (3,), bg (3,), ba (3,) in the world frame; `tau` the
    state's time relative to the reference. Knots cover [min(tau0, prev tau), 0].
    """
    start = min(tau0, float(prev["tau"]))
    knots = knot_times(t_imu_s, start, float(prev["tau"]))
    dt = np.diff(knots)
    phi = rotation_increments(t_imu_s, gyro, prev["bg"], knots)
    a = midpoint_rates(t_imu_s, acc, knots) - prev["ba"]
    # Integrate from the previous state's time (a knot time at or after `start`): states before it
    # come out of the same recursion run backwards, which is exact for the held rates.
    Rw = np.empty((len(knots), 3, 3))
    pw = np.empty((len(knots), 3))
    vw = np.empty((len(knots), 3))
    k0 = int(np.argmin(np.abs(knots - float(prev["tau"]))))
    Rw[k0], pw[k0], vw[k0] = prev["R"], prev["p"], prev["v"]
    step = Rotation.from_rotvec(phi).as_matrix()
    half = Rotation.from_rotvec(0.5 * phi).as_matrix()  # the attitude mid-interval
    for k in range(k0, len(knots) - 1):
        Rw[k + 1] = Rw[k] @ step[k]
        acc_w = Rw[k] @ half[k] @ a[k] + gravity
        pw[k + 1] = pw[k] + vw[k] * dt[k] + 0.5 * acc_w * dt[k] ** 2
        vw[k + 1] = vw[k] + acc_w * dt[k]
    for k in range(k0, 0, -1):
        Rw[k - 1] = Rw[k] @ step[k - 1].T
        acc_w = Rw[k - 1] @ half[k - 1] @ a[k - 1] + gravity
        vw[k - 1] = vw[k] - acc_w * dt[k - 1]
        pw[k - 1] = pw[k] - vw[k - 1] * dt[k - 1] - 0.5 * acc_w * dt[k - 1] ** 2
    # Spread the end-point mismatch with the graph's pose linearly from the previous state's time.
    s = np.clip((knots - knots[k0]) / max(-knots[k0], 1e-12), 0.0, 1.0)
    dphi = Rotation.from_matrix(Rw[-1].T @ ref["R"]).as_rotvec()
    Rw = Rw @ Rotation.from_rotvec(s[:, None] * dphi).as_matrix()
    pw = pw + s[:, None] * (ref["p"] - pw[-1])
    # Relative to the reference pose; within an interval, the rate that joins its knots.
    R = np.einsum("ji,njk->nik", ref["R"], Rw)
    p = (pw - ref["p"]) @ ref["R"]
    w_rel = Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:])).as_rotvec() / dt[:, None]
    u = np.diff(p, axis=0) / dt[:, None]
    return SweepMotion(tau=knots, R=R, p=p, w=np.vstack([w_rel, w_rel[-1:]]), u=np.vstack([u, u[-1:]]))


def _chain_backward(dR: Rotation) -> np.ndarray:
    """Knot rotations relative to the last knot from per-interval increments dR_k (knot k to
    k + 1, body frame): R_K = I, R_k = R_{k+1} dR_k^T."""
    n = len(dR) + 1
    R = np.empty((n, 3, 3))
    R[-1] = np.eye(3)
    m = dR.as_matrix()
    for k in range(n - 2, -1, -1):
        R[k] = R[k + 1] @ m[k].T
    return R


def _exp(phi: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(phi).as_matrix()


def _rotate(phi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Exp(phi_n) x_n for every row (Rodrigues; exact as |phi| -> 0)."""
    theta = np.linalg.norm(phi, axis=1, keepdims=True)
    small = theta < 1e-9
    safe = np.where(small, 1.0, theta)
    k = phi / safe
    c, s = np.cos(theta), np.sin(theta)
    kx = np.cross(k, x)
    kdx = np.einsum("ij,ij->i", k, x)[:, None]
    out = x * c + kx * s + k * kdx * (1.0 - c)
    return np.where(small, x + np.cross(phi, x), out)
