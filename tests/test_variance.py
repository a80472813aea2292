"""Variance-component estimation (graph/variance.py): the selected inverse against a dense inverse, and
the per-recording ICP scales recovering a known miscalibration on a simulated chain."""

import numpy as np

from kiss_imu import lie
from kiss_imu.graph.sequence import Edges, Solver, Weights, solve_sequence
from kiss_imu.graph.variance import chain_covariances
from kiss_imu.information import ImuNoise


def test_selected_inverse_matches_the_dense_inverse():
    rng = np.random.default_rng(0)
    n, D = 9, 4
    A = rng.normal(size=(n * D, n * D)) * 0.1
    H = A @ A.T + np.eye(n * D)
    for k in range(n):  # keep it block-tridiagonal
        for m in range(n):
            if abs(k - m) > 1:
                H[k * D:(k + 1) * D, m * D:(m + 1) * D] = 0.0
    diag = np.array([H[k * D:(k + 1) * D, k * D:(k + 1) * D] for k in range(n)])
    upper = np.array([H[k * D:(k + 1) * D, (k + 1) * D:(k + 2) * D] for k in range(n - 1)])
    C, C_up = chain_covariances(diag, upper)
    ref = np.linalg.inv(H)
    for k in range(n):
        np.testing.assert_allclose(C[k], ref[k * D:(k + 1) * D, k * D:(k + 1) * D], rtol=1e-10, atol=1e-12)
    for k in range(n - 1):
        np.testing.assert_allclose(C_up[k], ref[k * D:(k + 1) * D, (k + 1) * D:(k + 2) * D], rtol=1e-10, atol=1e-12)


def _circle_recording(T=30.0, rate=200, w=0.3, r=5.0):
    from scipy.spatial.transform import Rotation
    t = np.arange(int(T * rate) + 1, dtype=np.int64) * (10**9 // rate)
    yaw = w * t * 1e-9
    R = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    p = np.c_[r * np.sin(yaw), r * (1 - np.cos(yaw)), 0 * yaw]
    a_w = np.c_[-r * w * w * np.sin(yaw), r * w * w * np.cos(yaw), 0 * yaw]
    acc = np.einsum("nji,nj->ni", R, a_w - np.array([0, 0, -9.81]))
    gyro = np.tile([0.0, 0.0, w], (len(t), 1))
    k = np.arange(0, len(t) - 1, 20)
    return t, gyro, acc, R[k], p[k], t[k]


def test_icp_variance_factors_recover_a_known_miscalibration():
    """Edges 4x (rotation) and 2x (translation) noisier than their information says: the estimated
    variance factors read about 16 and 4 (no ground truth used), and the IMU keeps its model."""
    rng = np.random.default_rng(1)
    t, gyro, acc, R, p, t_scan = _circle_recording()
    T = np.tile(np.eye(4), (len(t_scan), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    rel = np.linalg.inv(T[:-1]) @ T[1:]
    claimed = np.r_[[1e-3] * 3, [1e-2] * 3]  # what the information says
    actual = claimed * np.r_[[4.0] * 3, [2.0] * 3]
    Z = rel @ lie.se3_exp(rng.normal(size=(len(rel), 6)) * actual)
    info = np.broadcast_to(np.diag(claimed ** -2.0), (len(Z), 6, 6)).copy()
    edges = Edges(t_scan[:-1], t_scan[1:], Z, np.full(len(Z), 0.8), np.ones(len(Z), bool), info)
    exact = ImuNoise(1e-5, 1e-6, 1e-4, 1e-5, 1e-3, 1e-2)
    res = solve_sequence(t, gyro, acc, edges, exact, Weights("fixed"), solver=Solver(robust="none", variance_estimation=6))
    s = res.summary
    assert 16 / 1.3 < s["variance_scale_icp_rot"] < 16 * 1.3
    assert 4 / 1.3 < s["variance_scale_icp_trans"] < 4 * 1.3
    assert "variance_scale_imu_rot" not in s
    # without the estimation the same graph trusts the edges 16x / 4x too much
    plain = solve_sequence(t, gyro, acc, edges, exact, Weights("fixed"), solver=Solver(robust="none", variance_estimation=0))
    assert plain.summary["variance_scale_icp_rot"] == 1.0
