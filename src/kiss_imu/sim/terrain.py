"""Ground height fields with analytic gradient and Hessian.

The ground is a sum of plane waves. The robot rides the long-wavelength part only
(a wheelbase or a legged gait filters short bumps), so its height and attitude have exact
derivatives; the mesh shows the sum including short bumps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Waves:
    """h(x, y) = sum_i a_i sin(k_i . xy + phi_i)."""

    amp: np.ndarray  # (n,)
    k: np.ndarray  # (n, 2) wave vectors, rad/m
    phase: np.ndarray  # (n,)

    @staticmethod
    def random(rng: np.random.Generator, n: int, amplitude: float, wavelength: float) -> "Waves":
        """n waves of total rms `amplitude`, wavelengths within 0.7..1.4 x `wavelength`."""
        lam = wavelength * rng.uniform(0.7, 1.4, n)
        ang = rng.uniform(0, 2 * np.pi, n)
        k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
        amp = np.full(n, amplitude * np.sqrt(2.0 / n)) if n else np.zeros(0)
        return Waves(amp, k, rng.uniform(0, 2 * np.pi, n))

    def _arg(self, xy: np.ndarray) -> np.ndarray:
        return xy @ self.k.T + self.phase  # (N, n)

    def height(self, xy: np.ndarray) -> np.ndarray:
        return np.sin(self._arg(xy)) @ self.amp

    def grad(self, xy: np.ndarray) -> np.ndarray:
        return (np.cos(self._arg(xy)) * self.amp) @ self.k  # (N, 2)

    def hess(self, xy: np.ndarray) -> np.ndarray:
        s = -np.sin(self._arg(xy)) * self.amp  # (N, n)
        return np.einsum("nk,ki,kj->nij", s, self.k, self.k)  # (N, 2, 2)


@dataclass(frozen=True)
class Terrain:
    ride: Waves  # followed by the robot
    bumps: Waves  # mesh only

    @staticmethod
    def random(rng: np.random.Generator, relief: float, wavelength: float, roughness: float) -> "Terrain":
        return Terrain(Waves.random(rng, 4, relief, wavelength),
                       Waves.random(rng, 6, roughness, 4.0))

    def height(self, xy: np.ndarray) -> np.ndarray:
        """Height of the meshed ground."""
        return self.ride.height(xy) + self.bumps.height(xy)
