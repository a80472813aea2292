"""The IMU error model's statistics match its parameters (Allan deviation, bias, scale, walk)."""

import numpy as np

from kiss_imu.config.sim import ImuUnitParams
from kiss_imu.sim import imu_model
from kiss_imu.sim.imu_model import Vibration

NO_VIB = Vibration(13.0, 0.0, 0.0)
QUIET = dict(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_walk=0.0, accel_bias_walk=0.0,
             gyro_bias_fixed_std=0.0, accel_bias_fixed_std=0.0, gyro_bias_seq_std=0.0, accel_bias_seq_std=0.0,
             gyro_scale_std=0.0, accel_scale_std=0.0, misalignment_std=0.0, g_sensitivity_std=0.0)


def unit(**kw) -> ImuUnitParams:
    return ImuUnitParams(**{**QUIET, "rate_hz": 100.0, **kw})


def allan(x: np.ndarray, m: int) -> np.ndarray:
    """Non-overlapping Allan deviation per column for clusters of m samples."""
    k = len(x) // m
    means = x[: k * m].reshape(k, m, -1).mean(1)
    return np.sqrt(0.5 * np.mean(np.diff(means, axis=0) ** 2, axis=0))


def run(u: ImuUnitParams, n: int, omega=None, f=None, seed=0, env=None, vib=NO_VIB):
    err = imu_model.realise_unit(u, np.random.default_rng(1))  # one sequence: same turn-on bias
    t = np.arange(n) / u.rate_hz
    omega = np.zeros((n, 3)) if omega is None else np.broadcast_to(omega, (n, 3))
    f = np.zeros((n, 3)) if f is None else np.broadcast_to(f, (n, 3))
    env = np.ones(n) if env is None else env
    return err, imu_model.measure(u, err, t, omega, f, env, vib, np.random.default_rng(seed))


def test_white_noise_density_from_allan_deviation():
    u = unit(gyro_noise_density=3e-4, accel_noise_density=2e-3)
    _, out = run(u, 60_000)
    for tau in (0.1, 1.0):
        m = int(tau * u.rate_hz)
        np.testing.assert_allclose(allan(out.gyro, m).mean() * np.sqrt(tau), 3e-4, rtol=0.08)
        np.testing.assert_allclose(allan(out.accel, m).mean() * np.sqrt(tau), 2e-3, rtol=0.08)


def test_bias_random_walk_density():
    u = unit(gyro_bias_walk=1e-4, accel_bias_walk=1e-3)
    _, out = run(u, 60_000, seed=3)
    dt = 1 / u.rate_hz
    np.testing.assert_allclose(np.diff(out.gyro_bias, axis=0).std(), 1e-4 * np.sqrt(dt), rtol=0.02)
    # Rate random walk on the Allan plot: sigma(tau) = K sqrt(tau / 3).
    tau = 5.0
    np.testing.assert_allclose(allan(out.accel, int(tau * u.rate_hz)).mean(), 1e-3 * np.sqrt(tau / 3), rtol=0.15)


def test_bias_scale_and_misalignment_reproduce_the_mean_reading():
    u = unit(gyro_noise_density=2e-4, gyro_bias_fixed_std=1e-2, gyro_bias_seq_std=2e-3, gyro_scale_std=5e-3,
             misalignment_std=2e-3, g_sensitivity_std=1e-4, seed=7)
    w, f = np.array([0.5, -0.3, 0.2]), np.array([0.3, -0.2, 9.81])
    err, out = run(u, 20_000, omega=w, f=f)
    expected = err.gyro_T @ w + err.g_sensitivity @ f + err.gyro_bias_fixed + err.gyro_bias_seq
    np.testing.assert_allclose(out.gyro.mean(0), expected, atol=5e-5)
    assert np.abs(out.gyro.mean(0) - w).max() > 5e-3  # the errors are really there
    # Scale factor from two rates (bias and g-sensitivity cancel in the difference).
    _, out2 = run(u, 20_000, omega=2 * w, f=f)
    for axis in range(3):
        wi = np.zeros(3)
        wi[axis] = 1.0
        _, a = run(u, 4000, omega=wi, f=f, seed=11)
        _, b = run(u, 4000, omega=2 * wi, f=f, seed=12)
        np.testing.assert_allclose((b.gyro.mean(0) - a.gyro.mean(0))[axis], 1 + err.gyro_scale[axis], atol=2e-4)
    np.testing.assert_allclose(out2.gyro.mean(0) - out.gyro.mean(0), err.gyro_T @ w, atol=5e-5)


def test_fixed_errors_belong_to_the_unit_turn_on_bias_to_the_sequence():
    u = ImuUnitParams(seed=5, gyro_bias_seq_std=2e-3)
    errs = [imu_model.realise_unit(u, np.random.default_rng(s)) for s in range(400)]
    for name in ("gyro_bias_fixed", "gyro_scale", "g_sensitivity", "accel_misalignment"):
        assert all(np.array_equal(getattr(e, name), getattr(errs[0], name)) for e in errs)
    seq = np.array([e.gyro_bias_seq for e in errs])
    np.testing.assert_allclose(seq.std(), 2e-3, rtol=0.1)
    other = imu_model.realise_unit(ImuUnitParams(seed=6), np.random.default_rng(0))
    assert not np.array_equal(other.gyro_bias_fixed, errs[0].gyro_bias_fixed)


def test_accelerometer_saturates_at_its_range():
    u = unit(accel_range=39.2)
    f = np.zeros((100, 3))
    f[::10, 2] = 50.0
    err = imu_model.realise_unit(u, np.random.default_rng(0))
    out = imu_model.measure(u, err, np.arange(100) / 100.0, np.zeros((100, 3)), f, np.ones(100), NO_VIB,
                            np.random.default_rng(0))
    assert out.accel_saturated == 10
    assert out.accel[:, 2].max() == 39.2 and np.array_equal(out.accel[1:10, 2], np.zeros(9))


def test_gait_vibration_has_its_rms_and_stops_at_rest():
    u = unit()
    n = 20_000
    env = np.r_[np.zeros(n // 2), np.ones(n // 2)]
    _, out = run(u, n, env=env, vib=Vibration(13.0, 0.8, 0.02))
    assert np.abs(out.accel[: n // 2]).max() == 0.0
    np.testing.assert_allclose(np.sqrt((out.accel[n // 2:] ** 2).mean(0)), 0.8, rtol=0.1)
    spec = np.abs(np.fft.rfft(out.gyro[n // 2:, 0]))
    assert abs(np.fft.rfftfreq(n // 2, 1 / u.rate_hz)[np.argmax(spec)] - 13.0) < 0.5
