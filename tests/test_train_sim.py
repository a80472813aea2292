"""An analytic trajectory and its exact IMU for the training tests, and a check of it.

Rotation R(t) = Rz(yaw) Ry(pitch) Rx(roll) with sinusoidal angles, position a sum of
sinusoids. Body rate and specific force follow in closed form. A sample held over
[t_k, t_k+1) carries the true rate at the step's midpoint and the midpoint specific force
expressed in the body frame at t_k (the frame the shared preintegration rotates it
with), so zero-order-hold preintegration matches the truth to second order in the step.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch

from kiss_imu import imu as imu_math
from kiss_imu.lie import so3_log
from kiss_imu.train.dataset import EdgeStates, SequenceSamples

G = 9.81


def _angles(t):
    roll = 0.15 * np.sin(0.9 * t) + 0.05 * np.sin(2.3 * t + 0.4)
    pitch = 0.10 * np.sin(0.7 * t + 1.0)
    yaw = 0.8 * np.sin(0.35 * t) + 0.3 * t
    d_roll = 0.15 * 0.9 * np.cos(0.9 * t) + 0.05 * 2.3 * np.cos(2.3 * t + 0.4)
    d_pitch = 0.10 * 0.7 * np.cos(0.7 * t + 1.0)
    d_yaw = 0.8 * 0.35 * np.cos(0.35 * t) + 0.3
    return roll, pitch, yaw, d_roll, d_pitch, d_yaw


def rotation(t):
    r, p, y, *_ = _angles(np.asarray(t, float))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty(np.shape(t) + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sp, cp * sr, cp * cr
    return R


def body_rate(t):
    r, p, _, dr, dp, dy = _angles(np.asarray(t, float))
    return np.stack([dr - dy * np.sin(p), dp * np.cos(r) + dy * np.cos(p) * np.sin(r),
                     dy * np.cos(p) * np.cos(r) - dp * np.sin(r)], -1)


_A = np.array([[3.0, 0.21, 0.0], [2.0, 0.33, 1.2], [0.3, 0.8, 0.5]])  # amplitude, rate, phase per axis


def position(t):
    t = np.asarray(t, float)[..., None]
    return _A[:, 0] * np.sin(_A[:, 1] * t + _A[:, 2]) + np.array([0.8, 0.0, 0.0]) * t


def velocity(t):
    t = np.asarray(t, float)[..., None]
    return _A[:, 0] * _A[:, 1] * np.cos(_A[:, 1] * t + _A[:, 2]) + np.array([0.8, 0.0, 0.0])


def acceleration(t):
    t = np.asarray(t, float)[..., None]
    return -_A[:, 0] * _A[:, 1] ** 2 * np.sin(_A[:, 1] * t + _A[:, 2])


def specific_force(t):
    R = rotation(t)
    f_w = acceleration(t) - np.array([0.0, 0.0, -G])
    return np.einsum("...ji,...j->...i", R, f_w)


def simulate(duration_s=40.0, rate_hz=200.0, scan_hz=10.0, gyro_bias=(0, 0, 0), gyro_scale=0.0,
             acc_bias=(0, 0, 0), acc_scale=0.0, name="sim", t0_ns=1_000_000_000):
    """-> (SequenceSamples with exact states at scan times, true (N, 6) IMU)."""
    n = int(duration_s * rate_hz) + 1
    t_ns = t0_ns + np.round(np.arange(n) * 1e9 / rate_hz).astype(np.int64)
    ts = (t_ns - t0_ns) * 1e-9
    mid = ts + 0.5 / rate_hz
    f_start = np.einsum("nji,njk,nk->ni", rotation(ts), rotation(mid), specific_force(mid))
    true = np.hstack([body_rate(mid), f_start])
    meas = true.copy()
    meas[:, :3] = (1 + gyro_scale) * true[:, :3] + np.asarray(gyro_bias)
    meas[:, 3:] = (1 + acc_scale) * true[:, 3:] + np.asarray(acc_bias)
    scan_ns = t0_ns + np.round(np.arange(0.5, duration_s - 0.5, 1 / scan_hz) * 1e9).astype(np.int64)
    ti, tj = scan_ns[:-1], scan_ns[1:]
    si, sj = (ti - t0_ns) * 1e-9, (tj - t0_ns) * 1e-9
    states = EdgeStates(ti, tj, rotation(si), velocity(si), position(si), rotation(sj), velocity(sj),
                        position(sj), np.ones(len(ti), bool))
    return SequenceSamples(name, t_ns, meas, states, np.ones(len(ti))), true


def imu_frame(seq: SequenceSamples) -> pd.DataFrame:
    return pd.DataFrame({"t_ns": seq.t_ns, **{c: seq.imu[:, k] for k, c in enumerate(
        ("gx", "gy", "gz", "ax", "ay", "az"))}})


def test_simulated_imu_integrates_to_the_analytic_trajectory():
    """The helper's IMU, preintegrated with the shared module, lands on the analytic states:
    errors shrink ~4x when the rate doubles (second order), so the truth is self-consistent."""
    errs = []
    for rate in (100.0, 200.0):
        seq, _ = simulate(duration_s=6.0, rate_hz=rate)
        st = seq.states
        cut = imu_math.cut_intervals(seq.t_ns, st.t_i_ns, st.t_j_ns)
        m = torch.from_numpy(cut.gather(seq.imu))
        pre = imu_math.preintegrate(m[..., :3], m[..., 3:], cut.dt, cut.mask)
        R, v, p = imu_math.propagate(st.R_i, st.v_i, st.p_i, pre, (0, 0, -G))
        rot = np.linalg.norm(so3_log(np.swapaxes(R.numpy(), 1, 2) @ st.R_j), axis=1).max()
        pos = np.linalg.norm(p.numpy() - st.p_j, axis=1).max()
        vel = np.linalg.norm(v.numpy() - st.v_j, axis=1).max()
        errs.append((rot, vel, pos))
    (r1, v1, p1), (r2, v2, p2) = errs
    assert r2 < 2e-6 and v2 < 1e-4 and p2 < 5e-6
    assert r2 < r1 / 3 and v2 < v1 / 3


def test_analytic_rates_match_finite_differences():
    t = np.linspace(0.5, 9.5, 50)
    h = 1e-5
    R = rotation(t)
    dR = (rotation(t + h) - rotation(t - h)) / (2 * h)
    w = np.einsum("nji,njk->nik", R, dR)  # R^T dR/dt = hat(omega)
    omega_fd = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], 1)
    np.testing.assert_allclose(body_rate(t), omega_fd, atol=1e-8)
    np.testing.assert_allclose(velocity(t), (position(t + h) - position(t - h)) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(acceleration(t), (velocity(t + h) - velocity(t - h)) / (2 * h), atol=1e-7)
