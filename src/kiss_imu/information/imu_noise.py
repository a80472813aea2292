"""An IMU's noise model (Kalibr's imu.yaml convention) and the information it implies.

Continuous densities: white noise sigma_g [rad/s/sqrt(Hz)], sigma_a [m/s^2/sqrt(Hz)]; bias
random walk sigma_bg [rad/s^2/sqrt(Hz)], sigma_ba [m/s^3/sqrt(Hz)]. Per sample of length dt
the white noise has variance sigma^2 / dt (the preintegration propagates it, eq. 5, as
eta = sigma^2); a bias walks by variance sigma_b^2 dt over an interval dt. The turn-on bias
(gyro_bias_sigma, accel_bias_sigma) is the spread of the bias at power-up: the prior on the
first node's bias where no static start measures it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from kiss_imu.errors import InputError

__all__ = ["ImuNoise"]


@dataclass(frozen=True)
class ImuNoise:
    gyro_noise_density: float
    gyro_random_walk: float
    accel_noise_density: float
    accel_random_walk: float
    gyro_bias_sigma: float
    accel_bias_sigma: float

    def __post_init__(self):
        for k, v in self.__dict__.items():
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"IMU noise model: {k} = {v!r}; expected a finite value > 0")

    @classmethod
    def from_params(cls, p) -> "ImuNoise":
        return cls(p.gyro_noise_density, p.gyro_random_walk, p.accel_noise_density, p.accel_random_walk,
                   p.gyro_bias_sigma, p.accel_bias_sigma)

    def at_least(self, gyro_noise_density: float, accel_noise_density: float) -> "ImuNoise":
        """This model with each white-noise density raised to the given one where that is larger
        (the in-motion densities of a recording, information/in_motion.py); bias terms kept."""
        return replace(self, gyro_noise_density=max(self.gyro_noise_density, float(gyro_noise_density)),
                       accel_noise_density=max(self.accel_noise_density, float(accel_noise_density)))

    @property
    def eta(self) -> np.ndarray:
        """(6,) white-noise densities [gyro x3, acc x3] in unit^2 s (what eq. 5 propagates)."""
        return np.repeat([self.gyro_noise_density ** 2, self.accel_noise_density ** 2], 3)

    def bias_walk_information(self, dt: np.ndarray) -> np.ndarray:
        """(E,6,6) information of b_j - b_i over intervals dt (E,) seconds."""
        dt = np.asarray(dt, np.float64)
        if np.any(dt <= 0):
            raise InputError("bias random walk: an interval has dt <= 0; expected positive durations")
        var = np.repeat([self.gyro_random_walk ** 2, self.accel_random_walk ** 2], 3)[None] * dt[:, None]
        return np.einsum("ek,kl->ekl", 1.0 / var, np.eye(6))

    def bias_prior_information(self, gyro_sigma: float | None = None, scale: float = 1.0) -> np.ndarray:
        """6x6 prior information on [b_g, b_a]: turn-on spread (times `scale`), or gyro_sigma where a
        static start measured the gyro bias."""
        g = self.gyro_bias_sigma * scale if gyro_sigma is None else gyro_sigma
        return np.diag(1.0 / np.repeat([g, self.accel_bias_sigma * scale], 3) ** 2)
