"""Ground truth and IMU agree: integrating the ideal IMU reproduces the true motion.

The integrator here is independent of the project's preintegration: midpoint rotation
update and trapezoidal velocity/position with gravity (0, 0, -9.81), scipy rotations.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kiss_imu.config.sim import MotionOverrides, PlatformParams
from kiss_imu.sim.terrain import Terrain
from kiss_imu.sim.trajectory import GRAVITY, Motion, Trajectory

G = np.array([0.0, 0.0, -9.81])


def make(kind: str, seed: int = 3, duration: float = 12.0, tpm: float = 6.0, **over) -> Trajectory:
    rng = np.random.default_rng(seed)
    plat = PlatformParams(kind=kind, turns_per_min=tpm)
    return Trajectory(Motion.resolve(plat, MotionOverrides(**over)), duration, 2.0,
                      Terrain.random(rng, 0.6, 30.0, 0.05), rng)


def integrate(st, i0: int, n: int, dt: float):
    """Strapdown integration from the true state at sample i0 over n steps of the ideal IMU."""
    R = st.rot[i0]
    v, p = st.v[i0].copy(), st.p[i0].copy()
    for k in range(i0, i0 + n):
        a0 = R.apply(st.f[k]) + G
        R1 = R * Rotation.from_rotvec(0.5 * (st.omega[k] + st.omega[k + 1]) * dt)
        a1 = R1.apply(st.f[k + 1]) + G
        p = p + v * dt + (2 * a0 + a1) / 6 * dt**2
        v = v + 0.5 * (a0 + a1) * dt
        R = R1
    return R, v, p


@pytest.mark.parametrize("kind, rate", [("wheeled", 400.0), ("quadruped", 1000.0)])
def test_ideal_imu_integrates_to_ground_truth_over_5s(kind, rate):
    tr = make(kind)
    dt = 1.0 / rate
    t = np.arange(0.0, 12.0, dt)
    st = tr.state(t)
    assert np.abs(st.omega).max() > 0.3  # the window below contains real motion (turns / gait)
    i0, n = int(round(4.0 / dt)), int(round(5.0 / dt))
    R, v, p = integrate(st, i0, n, dt)
    j = i0 + n
    assert np.linalg.norm(p - st.p[j]) < 0.02, (p, st.p[j])
    assert np.linalg.norm(v - st.v[j]) < 0.01
    assert np.rad2deg((R.inv() * st.rot[j]).magnitude()) < 0.05


def test_derivatives_match_finite_differences():
    tr = make("quadruped", seed=5)
    h = 1e-5
    t = np.linspace(2.5, 11.5, 400)
    sp, sm, s = tr.state(t + h), tr.state(t - h), tr.state(t)
    np.testing.assert_allclose((sp.p - sm.p) / (2 * h), s.v, atol=1e-5)
    np.testing.assert_allclose((sp.v - sm.v) / (2 * h), s.a, atol=2e-3)
    w_fd = (sm.rot.inv() * sp.rot).as_rotvec() / (2 * h)
    np.testing.assert_allclose(w_fd, s.omega, atol=1e-5)
    np.testing.assert_allclose(s.f, s.rot.inv().apply(s.a - GRAVITY), atol=1e-12)


@pytest.mark.parametrize("kind", ["wheeled", "quadruped"])
def test_starts_at_rest(kind):
    tr = make(kind)
    st = tr.state(np.linspace(0.0, 1.99, 200))
    assert np.abs(st.v).max() < 1e-12 and np.abs(st.omega).max() < 1e-12
    # At rest the accelerometer feels +g along the body's up axis: |f| = 9.81.
    np.testing.assert_allclose(np.linalg.norm(st.f, axis=1), 9.81, atol=1e-12)


def test_quadruped_gait_band_matches_its_parameters():
    tr = make("quadruped", seed=7, duration=40.0)
    rate = 200.0
    t = np.arange(6.0, 38.0, 1 / rate)
    st = tr.state(t)
    # Touchdown impacts: vertical acceleration peaks near bounce_peak at twice the stride rate.
    az = st.a[:, 2] - np.convolve(st.a[:, 2], np.ones(201) / 201, "same")
    spec = np.abs(np.fft.rfft(az[200:-200])) ** 2
    freq = np.fft.rfftfreq(len(az) - 400, 1 / rate)
    assert abs(freq[np.argmax(spec)] - 2 * tr.m.gait_hz) < 0.1
    assert 0.7 * tr.m.bounce_peak < np.percentile(az, 99.9) < 1.3 * tr.m.bounce_peak
    # Sway: gait-band roll of the configured std (about 0.2 deg), not several degrees.
    roll = st.rot.as_euler("ZYX")[:, 2]
    band = roll - np.convolve(roll, np.ones(101) / 101, "same")
    assert 0.1 < np.rad2deg(band[200:-200].std()) < 0.35


def test_turn_knob_makes_sharper_motion():
    calm = make("wheeled", seed=9, duration=60.0, tpm=2.0)
    sharp = make("wheeled", seed=9, duration=60.0, tpm=2.0, turns_per_min=8.0, turn_angle_deg=(90, 130))
    t = np.arange(0.0, 60.0, 0.01)
    wz_calm, wz_sharp = np.abs(calm.state(t).omega[:, 2]), np.abs(sharp.state(t).omega[:, 2])
    assert len(sharp.turn_t0) > len(calm.turn_t0)
    assert (wz_sharp > 0.3).mean() > 2 * (wz_calm > 0.3).mean()
