"""In-motion IMU densities (imu/in_motion.py) against closed forms of the quadratic
Savitzky-Golay residual, and their use in the graph (pgo.imu_noise)."""

import numpy as np
import pytest
from scipy.signal import freqz, savgol_coeffs

from kiss_imu.imu import in_motion_densities
from kiss_imu.information import ImuNoise

DT_NS = 10_000_000  # 100 Hz
WINDOW = 0.1  # one LiDAR interval: 11 samples


def _stream(n, rng, sigma_g, sigma_a):
    t = np.arange(n, dtype=np.int64) * DT_NS
    dt = DT_NS * 1e-9
    g = rng.normal(0, sigma_g / np.sqrt(dt), (n, 3))
    a = rng.normal(0, sigma_a / np.sqrt(dt), (n, 3))
    return t, g, a


def _residual_gain(n_taps: int, hz: float, dt: float) -> float:
    """|1 - H(f)| of the centred quadratic Savitzky-Golay smoother at frequency hz."""
    c = savgol_coeffs(n_taps, 2)
    _, h = freqz(c, worN=[2 * np.pi * hz * dt])
    # freqz measures from the first tap; the smoother is centred: shift the phase back.
    h = h[0] * np.exp(1j * 2 * np.pi * hz * dt * (n_taps // 2))
    return float(abs(1 - h))


def test_white_noise_reads_its_density_times_the_fits_leftover_share():
    rng = np.random.default_rng(0)
    t, g, a = _stream(200_000, rng, 3e-4, 2e-3)
    m = in_motion_densities(t, g, a, WINDOW)
    # The residual of a linear smoother with centre weight c0 keeps (1 - c0) of white variance.
    c0 = savgol_coeffs(11, 2)[5]
    for got, sigma in ((m.gyro_axes, 3e-4), (m.accel_axes, 2e-3)):
        np.testing.assert_allclose(got, sigma * np.sqrt(1 - c0), rtol=0.01)
    assert m.gyro == max(m.gyro_axes) and m.accel == max(m.accel_axes)
    assert m.window_s == pytest.approx(0.11) and m.samples == 200_000 - 10
    # At rest the model's densities stay in force: the measurement reads below them.
    noise = ImuNoise(3e-4, 1e-5, 2e-3, 1e-4, 1e-2, 1e-1)
    kept = noise.at_least(m.gyro, m.accel)
    assert kept == noise


def test_slow_motion_is_not_noise_and_vibration_is_measured_through_the_filters_response():
    rng = np.random.default_rng(1)
    n, dt = 60_000, DT_NS * 1e-9
    t, g, a = _stream(n, rng, 3e-4, 2e-3)
    ts = t * 1e-9
    slow = 5.0 * np.sin(2 * np.pi * 0.3 * ts)  # body motion a LiDAR interval resolves
    quiet = in_motion_densities(t, g, a + slow[:, None], WINDOW)
    base = in_motion_densities(t, g, a, WINDOW)
    np.testing.assert_allclose(quiet.accel_axes, base.accel_axes, rtol=0.01)
    # A 13 Hz vibration of rms 0.8 m/s^2 on z: residual power = white part + rms^2 |1 - H(13 Hz)|^2.
    rms = 0.8
    vib = np.sqrt(2) * rms * np.sin(2 * np.pi * 13.0 * ts + 0.3)
    a_v = a.copy()
    a_v[:, 2] += vib
    m = in_motion_densities(t, g, a_v, WINDOW)
    expected = np.sqrt(base.accel_axes[2] ** 2 + rms ** 2 * _residual_gain(11, 13.0, dt) ** 2 * dt)
    assert m.accel_axes[2] == pytest.approx(expected, rel=0.01)
    assert m.accel == m.accel_axes[2] and m.accel > 20 * 2e-3  # 13 Hz survives the fit almost whole
    np.testing.assert_allclose(m.accel_axes[:2], base.accel_axes[:2], rtol=1e-12)


def test_windows_across_a_gap_are_left_out_and_short_streams_give_none():
    rng = np.random.default_rng(2)
    t, g, a = _stream(20_000, rng, 3e-4, 2e-3)
    ref = in_motion_densities(t, g, a, WINDOW)
    # A 0.5 s gap after sample 10 000, with a jump the fit would read as huge noise.
    t_gap = t.copy()
    t_gap[10_000:] += 500_000_000
    a_gap = a.copy()
    a_gap[10_000:] += 50.0
    m = in_motion_densities(t_gap, g, a_gap, WINDOW)
    assert m.samples == ref.samples - 11  # the 11 windows that straddle the gap
    np.testing.assert_allclose(m.accel_axes, ref.accel_axes, rtol=0.02)
    assert in_motion_densities(t[:15], g[:15], a[:15], WINDOW) is None
    assert in_motion_densities(t, g, a, 0.0) is None
