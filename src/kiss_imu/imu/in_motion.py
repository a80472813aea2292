"""The IMU's white-noise densities in motion, measured from the recording itself.

A datasheet (or an Allan-variance run) measures a unit at rest. On a moving platform the
specific force and rate also carry vibration and impacts above the band one LiDAR interval
resolves: the ICP edges cannot check that content, and a graph that takes the rest densities
for it trusts the IMU's velocity far beyond what it delivers (on the simulated quadruped the
velocity NEES of the datasheet model is 440-1050, docs/math.md). So the graph's white-noise
densities are the larger of the model's and these in-motion ones (`pgo.imu_noise: recording`).

Measured per axis as the residual of a local quadratic (Savitzky-Golay) fit over one LiDAR
interval: what remains is the content a 0.1 s interval cannot resolve, whatever its cause.
Treated as white noise, sigma = rms(residual) * sqrt(dt) (a sample of white noise of density
sigma has variance sigma^2 / dt). For white noise alone the fit leaves (1 - c0) of the variance,
c0 the fit's centre weight (0.79 at 11 samples): at rest this reads just below the datasheet
value, so the model's densities stay in force there. Samples whose
window spans a gap in the stream are left out. No ground truth, no constant fitted to data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

__all__ = ["InMotionDensities", "in_motion_densities"]


@dataclass(frozen=True)
class InMotionDensities:
    gyro: float  # [rad/s/sqrt(Hz)], largest axis
    accel: float  # [m/s^2/sqrt(Hz)], largest axis
    gyro_axes: tuple[float, float, float]
    accel_axes: tuple[float, float, float]
    window_s: float
    samples: int  # samples the residual was taken over

    def as_dict(self) -> dict:
        return {"gyro_noise_density": self.gyro, "accel_noise_density": self.accel,
                "gyro_axes": list(self.gyro_axes), "accel_axes": list(self.accel_axes),
                "window_s": self.window_s, "samples": self.samples}


def in_motion_densities(t_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray,
                        window_s: float) -> InMotionDensities | None:
    """Per-axis white-noise-equivalent densities of the IMU stream's content above what a
    `window_s` interval resolves (module docstring); None when the stream is too short."""
    t = np.asarray(t_ns, np.int64)
    if len(t) < 8 or not window_s > 0:
        return None
    dts = np.diff(t) * 1e-9
    dt = float(np.median(dts))
    n = int(round(window_s / dt)) // 2 * 2 + 1  # odd, about one interval
    n = max(n, 5)
    if len(t) < 2 * n:
        return None
    # A sample is usable when every step inside its window is regular (no gap, no jitter > 50 %).
    irregular = np.concatenate([[0], (np.abs(dts - dt) > 0.5 * dt).astype(np.int64)])
    bad_in_window = np.convolve(irregular, np.ones(n, np.int64), mode="same") > 0
    use = ~bad_in_window
    use[: n // 2] = use[len(t) - n // 2:] = False  # savgol's edge fit is extrapolation
    if use.sum() < n:
        return None

    def density(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64)
        r = x - savgol_filter(x, n, 2, axis=0, mode="interp")
        return np.sqrt(np.mean(r[use] ** 2, axis=0) * dt)

    g, a = density(gyro), density(acc)
    return InMotionDensities(float(g.max()), float(a.max()), tuple(map(float, g)), tuple(map(float, a)),
                             float(n * dt), int(use.sum()))
