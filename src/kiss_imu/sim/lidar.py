"""Spinning multi-beam LiDAR: each azimuth column is cast from the pose at its own time.

Beams are stored in ring order of the layout's driver: Velodyne numbers rings from the
lowest beam up, Ouster rows from the top down. Column c of sweep k fires at
k * T + floor(c * T / C) ns (T the revolution period), so sweeps carry the motion
distortion and per-point times of a real sensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from kiss_imu.config.sim import LidarParams
from kiss_imu.sim.scenes import Scene
from kiss_imu.sim.trajectory import Trajectory


@dataclass(frozen=True)
class Sweep:
    """One revolution; arrays are (beams, columns) in ring order."""

    index: int
    column_ns: np.ndarray  # (C,) int64 ns from the recording start
    xyz: np.ndarray  # (B, C, 3) float64 in the LiDAR frame at the column's time, NaN on a miss
    range_m: np.ndarray  # (B, C) measured range, NaN on a miss
    intensity: np.ndarray  # (B, C) float, 0 on a miss

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.range_m)


class SpinningLidar:
    def __init__(self, params: LidarParams, T_imu_lidar: list[float]):
        self.p = params
        self.period_ns = int(round(1e9 / params.rate_hz))
        lo, hi = np.deg2rad(params.vfov_deg)
        elev = np.linspace(lo, hi, params.beams) if params.beams > 1 else np.array([(lo + hi) / 2])
        self.elevation = elev if params.layout == "velodyne" else elev[::-1]
        az = -2 * np.pi * np.arange(params.columns) / params.columns  # clockwise seen from above
        ce = np.cos(self.elevation)[:, None]
        self.dirs = np.stack([ce * np.cos(az), ce * np.sin(az), np.broadcast_to(np.sin(self.elevation)[:, None],
                                                                                 (params.beams, params.columns))], -1)
        self.t_il = np.asarray(T_imu_lidar[:3], float)
        self.r_il = Rotation.from_quat(T_imu_lidar[3:])
        self.offset_ns = (np.arange(params.columns, dtype=np.int64) * self.period_ns) // params.columns

    def n_sweeps(self, duration_s: float) -> int:
        return int(np.floor(duration_s * 1e9 / self.period_ns))

    def sweep(self, k: int, traj: Trajectory, scene: Scene, rng: np.random.Generator) -> Sweep:
        p = self.p
        col_ns = k * self.period_ns + self.offset_ns
        st = traj.state(col_ns / 1e9)
        r_wl = st.rot * self.r_il
        origin = st.p + st.rot.apply(self.t_il)  # (C, 3)
        mats = r_wl.as_matrix()  # (C, 3, 3)
        # Rotate every beam of column c by that column's attitude (broadcast: faster than einsum).
        dirs_w = (mats[None] * self.dirs[:, :, None, :]).sum(-1)  # (B, C, 3)
        org = np.broadcast_to(origin[None], dirs_w.shape)
        t_hit, cos = scene.cast(org.reshape(-1, 3), dirs_w.reshape(-1, 3))
        t_hit, cos = t_hit.reshape(p.beams, p.columns), cos.reshape(p.beams, p.columns)
        noise = rng.normal(0.0, p.range_noise_m, t_hit.shape) if p.range_noise_m > 0 else 0.0
        drop = rng.random(t_hit.shape) < p.dropout
        rng_m = t_hit + noise
        hit = np.isfinite(t_hit) & (t_hit <= p.max_range_m) & (rng_m >= p.min_range_m) & ~drop
        rng_m = np.where(hit, rng_m, np.nan)
        xyz = self.dirs * rng_m[..., None]
        # Intensity: Lambertian with range fall-off, like a diffuse target's return strength.
        intensity = np.where(hit, 255.0 * cos * np.exp(-np.nan_to_num(rng_m) / 80.0), 0.0)
        return Sweep(k, col_ns, xyz, rng_m, intensity)
