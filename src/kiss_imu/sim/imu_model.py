"""IMU error model: what a unit measures given the true body rate and specific force.

    gyro  = sat(T_g omega + G f + b_g(t) + n_g + vib_g)
    accel = sat(T_a f + b_a(t) + n_a + vib_a)

T = (I + diag(scale)) (I + M), M the small off-diagonal axis misalignment; G the gyro
g-sensitivity. The unit's fixed errors (scale, misalignment, G, fixed bias) are drawn from
the unit's own seed, so every sequence recorded with that unit shares them; the turn-on
bias adds a per-sequence part. b(t) is a random walk (density in units/s/sqrt(Hz)); n is
white noise of density sigma, i.e. std sigma / sqrt(dt) per sample. Vibration is a narrow
band oscillation scaled by the gait envelope (zero at rest).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kiss_imu.config.sim import ImuUnitParams


@dataclass(frozen=True)
class UnitErrors:
    gyro_scale: np.ndarray  # (3,)
    accel_scale: np.ndarray
    gyro_misalignment: np.ndarray  # (3, 3), zero diagonal
    accel_misalignment: np.ndarray
    g_sensitivity: np.ndarray  # (3, 3) rad/s per m/s^2
    gyro_bias_fixed: np.ndarray  # (3,)
    accel_bias_fixed: np.ndarray
    gyro_bias_seq: np.ndarray  # (3,) per-sequence turn-on part
    accel_bias_seq: np.ndarray

    @property
    def gyro_T(self) -> np.ndarray:
        return (np.eye(3) + np.diag(self.gyro_scale)) @ (np.eye(3) + self.gyro_misalignment)

    @property
    def accel_T(self) -> np.ndarray:
        return (np.eye(3) + np.diag(self.accel_scale)) @ (np.eye(3) + self.accel_misalignment)

    def as_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}


def _offdiag(rng: np.random.Generator, std: float) -> np.ndarray:
    m = rng.normal(0.0, std, (3, 3))
    np.fill_diagonal(m, 0.0)
    return m


def realise_unit(unit: ImuUnitParams, seq_rng: np.random.Generator) -> UnitErrors:
    """Fixed errors from the unit's seed; the turn-on bias's random part from the sequence."""
    u = np.random.default_rng(unit.seed)
    return UnitErrors(
        gyro_scale=u.normal(0, unit.gyro_scale_std, 3), accel_scale=u.normal(0, unit.accel_scale_std, 3),
        gyro_misalignment=_offdiag(u, unit.misalignment_std), accel_misalignment=_offdiag(u, unit.misalignment_std),
        g_sensitivity=u.normal(0, unit.g_sensitivity_std, (3, 3)),
        gyro_bias_fixed=u.normal(0, unit.gyro_bias_fixed_std, 3),
        accel_bias_fixed=u.normal(0, unit.accel_bias_fixed_std, 3),
        gyro_bias_seq=seq_rng.normal(0, unit.gyro_bias_seq_std, 3),
        accel_bias_seq=seq_rng.normal(0, unit.accel_bias_seq_std, 3))


@dataclass(frozen=True)
class Vibration:
    hz: float
    acc_rms: float
    gyro_rms: float


@dataclass(frozen=True)
class ImuOutput:
    gyro: np.ndarray  # (N, 3) measured
    accel: np.ndarray
    gyro_bias: np.ndarray  # (N, 3) true additive bias b_g(t)
    accel_bias: np.ndarray
    accel_saturated: int  # samples with an axis clipped
    gyro_saturated: int


def _walk(rng: np.random.Generator, b0: np.ndarray, density: float, dt: float, n: int) -> np.ndarray:
    steps = rng.normal(0.0, density * np.sqrt(dt), (n, 3))
    steps[0] = 0.0
    return b0 + np.cumsum(steps, 0)


def _vibration(rng: np.random.Generator, t: np.ndarray, hz: float, rms: float, env: np.ndarray) -> np.ndarray:
    if rms == 0:
        return np.zeros((len(t), 3))
    # Narrow band: the phase wanders slowly (0.5 rad/sqrt(s)), each axis independent.
    dt = np.diff(t, prepend=t[0])
    phase = rng.uniform(0, 2 * np.pi, 3) + np.cumsum(rng.normal(0, 0.5, (len(t), 3)) * np.sqrt(dt)[:, None], 0)
    return np.sqrt(2) * rms * env[:, None] * np.sin(2 * np.pi * hz * t[:, None] + phase)


def measure(unit: ImuUnitParams, err: UnitErrors, t: np.ndarray, omega: np.ndarray, f: np.ndarray,
            envelope: np.ndarray, vib: Vibration, rng: np.random.Generator) -> ImuOutput:
    """Measured gyro and accel at sample times t (seconds, uniform at unit.rate_hz)."""
    n = len(t)
    dt = 1.0 / unit.rate_hz
    bg = _walk(rng, err.gyro_bias_fixed + err.gyro_bias_seq, unit.gyro_bias_walk, dt, n)
    ba = _walk(rng, err.accel_bias_fixed + err.accel_bias_seq, unit.accel_bias_walk, dt, n)
    ng = rng.normal(0.0, unit.gyro_noise_density / np.sqrt(dt), (n, 3))
    na = rng.normal(0.0, unit.accel_noise_density / np.sqrt(dt), (n, 3))
    vg = _vibration(rng, t, vib.hz, vib.gyro_rms, envelope)
    va = _vibration(rng, t, vib.hz, vib.acc_rms, envelope)
    gyro = omega @ err.gyro_T.T + f @ err.g_sensitivity.T + bg + ng + vg
    accel = f @ err.accel_T.T + ba + na + va
    sat_a = int((np.abs(accel) > unit.accel_range).any(1).sum())
    sat_g = int((np.abs(gyro) > unit.gyro_range).any(1).sum())
    return ImuOutput(np.clip(gyro, -unit.gyro_range, unit.gyro_range),
                     np.clip(accel, -unit.accel_range, unit.accel_range), bg, ba, sat_a, sat_g)


def ideal(unit: ImuUnitParams, omega: np.ndarray, f: np.ndarray) -> ImuOutput:
    """The error model switched off: the truth at the sample times (still saturated)."""
    z = np.zeros_like(omega)
    return ImuOutput(np.clip(omega, -unit.gyro_range, unit.gyro_range),
                     np.clip(f, -unit.accel_range, unit.accel_range), z, z.copy(),
                     int((np.abs(f) > unit.accel_range).any(1).sum()),
                     int((np.abs(omega) > unit.gyro_range).any(1).sum()))
