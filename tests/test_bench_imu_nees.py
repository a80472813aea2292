"""benchmarks/bench_imu_nees.py's windows over seconds: the error it scores is zero for an IMU that
is the true motion (closed-form trajectory), and its NEES reads 1 for white noise at the density
the covariance is built from."""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import bench_imu_nees as bn  # noqa: E402

from kiss_imu.imu import preintegrate_stream  # noqa: E402

G = 9.81
RATE_HZ, DT_NODE_S, DURATION_S = 400, 0.1, 12.0
W = np.array([0.3, -0.2, 0.5])  # body rate, rad/s
A = np.array([0.4, -0.3, 0.1])  # world acceleration, m/s^2
V0 = np.array([1.0, 0.5, 0.0])


def _motion(t_s: np.ndarray):
    """R(t) = Exp(W t), p(t) = V0 t + A t^2 / 2, and what an ideal IMU reads: rate W, specific force R^T (A - g)."""
    R = Rotation.from_rotvec(np.outer(t_s, W)).as_matrix()
    p = np.outer(t_s, V0) + 0.5 * np.outer(t_s ** 2, A)
    v = V0 + np.outer(t_s, A)
    f = np.einsum("nji,j->ni", R, A - np.array([0.0, 0.0, -G]))
    return R, v, p, f


@pytest.fixture(scope="module")
def stream():
    t_imu = np.arange(int(DURATION_S * RATE_HZ) + 1) * (1_000_000_000 // RATE_HZ)
    t_nodes = np.arange(0, int(DURATION_S / DT_NODE_S) + 1) * int(DT_NODE_S * 1e9)
    _, _, _, f = _motion(t_imu * 1e-9)
    R, v, p, _ = _motion(t_nodes * 1e-9)
    return t_imu, np.broadcast_to(W, f.shape).copy(), f, t_nodes, R, v, p


def test_window_starts_cover_every_edge_once_and_stride_longer_windows():
    assert np.array_equal(bn.window_starts(11, 1), np.arange(10))
    a = bn.window_starts(101, 50)  # 50 edges: starts 10 apart, the last window ending at node 100
    assert np.array_equal(a, np.arange(0, 51, 10)) and a[-1] + 50 <= 100


@pytest.mark.parametrize("H", [1, 10, 50])
def test_an_ideal_imu_has_no_error_over_any_window(stream, H):
    t_imu, gyro, acc, t_nodes, R, v, p = stream
    a = bn.window_starts(len(t_nodes), H)
    # zero-order hold is exact here: the body rate is constant and dR(t) f(t) = R_a^T (A - g) is too
    pre = preintegrate_stream(t_imu, gyro, acc, t_nodes[a], t_nodes[a + H], integration="zoh", jacobians=False)
    e = bn.window_errors(R, v, p, a, a + H, pre, G)
    assert e.shape == (len(a), 9)
    # up to 5 s of motion: metres travelled, radians turned, and the error at round-off
    assert np.abs(e).max() < 1e-9
    # and the same windows scored with the gravity's sign wrong are off by 2 g T (the check can fail)
    wrong = bn.window_errors(R, v, p, a, a + H, pre, -G)
    assert np.allclose(np.linalg.norm(wrong[:, 3:6], axis=1), 2 * G * H * DT_NODE_S, rtol=1e-6)


@pytest.mark.parametrize("integration", ["zoh", "midpoint"])
def test_white_noise_reads_nees_one_over_seconds(stream, integration):
    t_imu, gyro, acc, t_nodes, R, v, p = stream
    sigma_g, sigma_a = 2e-3, 2e-2  # densities, unit / sqrt(Hz)
    eta = np.repeat([sigma_g ** 2, sigma_a ** 2], 3)
    H = 10
    a = bn.window_starts(len(t_nodes), 1)[: len(t_nodes) - H]
    nees = {k: [] for k in ("rot", "vel", "pos")}
    for seed in range(8):
        white = np.random.default_rng(seed).standard_normal((len(t_imu), 6)) * np.sqrt(RATE_HZ)
        g_n, a_n = gyro + sigma_g * white[:, :3], acc + sigma_a * white[:, 3:]
        # windows that do not share samples, so that their errors are independent draws
        starts = a[::H]
        pre = preintegrate_stream(t_imu, g_n, a_n, t_nodes[starts], t_nodes[starts + H], eta=eta,
                                  integration=integration, jacobians=False)
        n = bn.block_nees(bn.window_errors(R, v, p, starts, starts + H, pre, G), pre.cov)
        for k in nees:
            nees[k].append(n[k])
    for k, x in nees.items():
        x = np.concatenate(x)  # about 900 windows x 3 dof: the mean's standard error is about 3 %
        assert 0.85 < x.mean() < 1.15, (k, x.mean())
