"""Window descriptors against closed forms on constructed IMU signals."""

import numpy as np
import pytest

from kiss_imu.errors import InputError
from kiss_imu.motion.descriptors import FEATURE_NAMES, window_descriptors

G = 9.81


def stream(duration_s, rate_hz=100.0, t0_ns=1_000_000_000):
    n = int(round(duration_s * rate_hz))
    return t0_ns + np.arange(n, dtype=np.int64) * int(round(1e9 / rate_hz))


def test_windows_are_back_to_back_full_windows_in_integer_ns():
    t = stream(1.0)  # samples 0 .. 0.99 s: exactly five 0.2 s windows
    d = window_descriptors(t, np.zeros((len(t), 3)) + [0, 0, 0.3], np.tile([0, 0, G], (len(t), 1)), 0.2)
    assert len(d) == 5 and d.n_skipped == 0
    np.testing.assert_array_equal(d.t_start_ns, t[0] + np.arange(5) * 200_000_000)
    np.testing.assert_array_equal(d.t_end_ns - d.t_start_ns, 200_000_000)
    t2 = stream(1.09)  # the 0.09 s tail is not a full window
    d2 = window_descriptors(t2, np.zeros((len(t2), 3)) + [0, 0, 0.3], np.tile([0, 0, G], (len(t2), 1)), 0.2)
    assert len(d2) == 5


def test_constant_turn_on_level_ground():
    t = stream(4.0)
    w = np.array([0.01, -0.02, 0.7])
    d = window_descriptors(t, np.tile(w, (len(t), 1)), np.tile([0, 0, G], (len(t), 1)), 0.2,
                           names=FEATURE_NAMES)
    col = {n: d.values[:, i] for i, n in enumerate(d.names)}
    np.testing.assert_allclose(col["gyro_mean_x"], 0.01, atol=1e-12)
    np.testing.assert_allclose(col["gyro_mean_y"], -0.02, atol=1e-12)
    np.testing.assert_allclose(col["gyro_mean_z"], 0.7, atol=1e-12)
    np.testing.assert_allclose(col["gyro_norm_mean"], np.linalg.norm(w), atol=1e-12)
    np.testing.assert_allclose(col["gyro_norm_max"], np.linalg.norm(w), atol=1e-12)
    for n in ("gyro_std_z", "gyro_norm_std", "gyro_norm_slope", "acc_lin_norm_mean", "acc_lin_norm_std"):
        np.testing.assert_allclose(col[n], 0.0, atol=1e-9)


def test_ramp_slope_and_std_closed_form():
    t = stream(2.0)
    ts = (t - t[0]) * 1e-9
    wz = 0.5 + 1.5 * ts  # angular acceleration 1.5 rad/s^2, positive so |w| = wz
    gyro = np.stack([0 * ts, 0 * ts, wz], axis=1)
    d = window_descriptors(t, gyro, np.tile([0, 0, G], (len(t), 1)), 0.2, names=FEATURE_NAMES)
    col = {n: d.values[:, i] for i, n in enumerate(d.names)}
    np.testing.assert_allclose(col["gyro_norm_slope"], 1.5, rtol=1e-9)
    # 20 equally spaced samples with step 0.015 rad/s: std = step * sqrt((n^2 - 1) / 12)
    np.testing.assert_allclose(col["gyro_std_z"], 1.5 * 0.01 * np.sqrt((20**2 - 1) / 12), rtol=1e-9)
    np.testing.assert_allclose(col["gyro_norm_max"], 0.5 + 1.5 * (np.arange(10) * 0.2 + 0.19), rtol=1e-12)


def test_gravity_removed_from_tilted_vibrating_accelerometer():
    # Constant tilt (gravity not on z) plus a 5 Hz vibration of amplitude A along body x.
    # The 2 s moving average spans whole periods, so g_hat is the tilted gravity and
    # |a_lin| = A |sin|, whose mean over one 0.2 s period is 2A/pi and rms A/sqrt(2).
    t = stream(8.0, rate_hz=1000.0)
    ts = (t - t[0]) * 1e-9
    tilt = np.array([np.sin(0.3), 0.0, np.cos(0.3)]) * G
    a_amp = 2.0
    acc = tilt + np.outer(a_amp * np.sin(2 * np.pi * 5.0 * ts), [1.0, 0.0, 0.0])
    d = window_descriptors(t, np.zeros((len(t), 3)), acc, 0.2, names=("acc_lin_norm_mean", "acc_lin_norm_std"))
    inner = slice(10, -10)  # away from the ends, where the centred average is truncated
    np.testing.assert_allclose(d.values[inner, 0], 2 * a_amp / np.pi, rtol=2e-3)
    rms = np.sqrt(d.values[inner, 0] ** 2 + d.values[inner, 1] ** 2)
    np.testing.assert_allclose(rms, a_amp / np.sqrt(2), rtol=2e-3)


def test_windows_in_a_gap_are_skipped_and_counted():
    t = stream(2.0)
    keep = ((t - t[0]) < 600_000_000) | ((t - t[0]) >= 1_000_000_000)  # 0.4 s gap: windows 3, 4 empty
    t = t[keep]
    d = window_descriptors(t, np.zeros((len(t), 3)), np.tile([0, 0, G], (len(t), 1)), 0.2)
    assert d.n_skipped == 2 and len(d) == 8
    np.testing.assert_array_equal((d.t_start_ns - t[0]) // 200_000_000, [0, 1, 2, 5, 6, 7, 8, 9])


def test_sequence_shorter_than_one_window_is_a_clear_error():
    t = stream(0.15)
    with pytest.raises(InputError, match=r"seqA/imu.parquet: IMU spans 0\.1500 s \(15 samples\), shorter than "
                                         r"one motion window of 0\.2 s"):
        window_descriptors(t, np.zeros((len(t), 3)), np.tile([0, 0, G], (len(t), 1)), 0.2,
                           source="seqA/imu.parquet")


def test_malformed_streams_are_clear_errors():
    t = stream(1.0)
    gyro, acc = np.zeros((len(t), 3)), np.tile([0, 0, G], (len(t), 1))
    t_bad = t.copy()
    t_bad[10] = t_bad[9]
    with pytest.raises(InputError, match="not strictly increasing at row 10"):
        window_descriptors(t_bad, gyro, acc, 0.2)
    gyro_nan = gyro.copy()
    gyro_nan[5, 1] = np.nan
    with pytest.raises(InputError, match=f"1 non-finite rows, first at t_ns = {t[5]}"):
        window_descriptors(t, gyro_nan, acc, 0.2)
    with pytest.raises(InputError, match="low-passed specific force vanishes"):
        window_descriptors(t, gyro, np.zeros_like(acc), 0.2)
    with pytest.raises(ValueError, match="unknown feature"):
        window_descriptors(t, gyro, acc, 0.2, names=("gyro_mean_w",))


def loop_reference(t, gyro, acc, window_s, lowpass_s, min_samples):
    """Independent per-window implementation (explicit loops, np.polyfit, np.mean of a slice)."""
    w_ns = int(round(window_s * 1e9))
    g = np.empty_like(acc)
    for i in range(len(t)):  # centred moving average, by explicit masking
        m = np.abs(t - t[i]) <= int(round(lowpass_s * 0.5e9))
        g[i] = acc[m].mean(axis=0)
    norms = np.linalg.norm(g, axis=1)
    g *= (np.median(norms) / norms)[:, None]
    lin = np.linalg.norm(acc - g, axis=1)
    wn = np.linalg.norm(gyro, axis=1)
    n_win = (t[-1] - t[0] + int(np.median(np.diff(t)))) // w_ns
    rows, starts = [], []
    for n in range(n_win):
        s = t[0] + n * w_ns
        m = (t >= s) & (t < s + w_ns)
        if m.sum() < min_samples:
            continue
        tau = (t[m] - s) * 1e-9
        row = {}
        for k, a in enumerate("xyz"):
            row[f"gyro_mean_{a}"] = gyro[m, k].mean()
            row[f"gyro_std_{a}"] = gyro[m, k].std()
        for p, x in (("gyro_norm", wn[m]), ("acc_lin_norm", lin[m])):
            row.update({f"{p}_mean": x.mean(), f"{p}_std": x.std(), f"{p}_max": x.max(),
                        f"{p}_slope": np.polyfit(tau, x, 1)[0]})
        rows.append([row[f] for f in FEATURE_NAMES])
        starts.append(s)
    return np.array(starts), np.array(rows)


def test_vectorised_descriptors_match_a_per_window_loop_on_noisy_irregular_data():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.integers(4_000_000, 6_000_000, 1500)).astype(np.int64)  # ~200 Hz, jittered
    t = t[(t < 2_000_000_000) | (t > 2_500_000_000)]  # and a gap
    gyro = rng.normal(0, 0.3, (len(t), 3)) + [0.1, -0.2, 0.5]
    acc = rng.normal(0, 0.8, (len(t), 3)) + [0.5, 0.2, G]
    d = window_descriptors(t, gyro, acc, 0.2, names=FEATURE_NAMES, gravity_lowpass_s=1.0, min_samples=5)
    starts, ref = loop_reference(t, gyro, acc, 0.2, 1.0, 5)
    np.testing.assert_array_equal(d.t_start_ns, starts)
    assert d.n_skipped >= 2
    np.testing.assert_allclose(d.values, ref, rtol=1e-9, atol=1e-12)
