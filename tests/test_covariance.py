"""Covariance propagation (eq. 5) against Monte-Carlo and gtsam."""

import gtsam  # test oracle (requirements-dev.txt)
import numpy as np
import torch

from kiss_imu import lie
from kiss_imu.imu import density_to_variance, preintegrate

PERM = [0, 1, 2, 6, 7, 8, 3, 4, 5]  # gtsam [rot, pos, vel] <-> ours [rot, vel, pos]


def _motion(rng, K):
    t = np.arange(K) * 0.005
    w = np.stack([0.8 * np.sin(2 * t), 0.5 + 0.3 * t, -0.6 * np.cos(3 * t)], 1)
    a = np.stack([1.0 + np.sin(5 * t), 2 * np.cos(t), 9.81 + 0.5 * np.sin(7 * t)], 1)
    return w, a, np.full(K, 0.005)


def test_propagated_covariance_matches_monte_carlo():
    rng = np.random.default_rng(11)
    K, N = 60, 1000
    w, a, dt = _motion(rng, K)
    gv = rng.uniform(0.5e-3, 2e-3, (K, 3))  # discrete variances, varying per sample
    av = rng.uniform(0.5e-3, 2e-3, (K, 3))
    mask = np.ones((1, K), bool)
    nom = preintegrate(w[None], a[None], dt[None], mask, gv[None], av[None]).numpy()
    wn = w + rng.normal(size=(N, K, 3)) * np.sqrt(gv)
    an = a + rng.normal(size=(N, K, 3)) * np.sqrt(av)
    mc = preintegrate(wn, an, np.tile(dt, (N, 1)), np.ones((N, K), bool)).numpy()
    err = np.hstack([lie.so3_log(np.swapaxes(nom.dR, 1, 2) @ mc.dR), mc.dv - nom.dv, mc.dp - nom.dp])
    emp = np.cov(err.T)
    cov = nom.cov[0]
    np.testing.assert_allclose(np.diag(emp), np.diag(cov), rtol=0.10)
    # Off-diagonals, in correlation units (the diagonal alone would miss a wrong A).
    s = np.sqrt(np.diag(cov))
    assert np.abs((emp - cov) / np.outer(s, s)).max() < 0.10
    # The cross terms are large: a covariance without the rotation-velocity coupling fails.
    assert np.abs(cov[0:3, 3:9] / np.outer(s[:3], s[3:])).max() > 0.3


def _gtsam_cov(w, a, dt, gv, av):
    params = gtsam.PreintegrationParams(np.zeros(3))
    params.setIntegrationCovariance(np.zeros((3, 3)))
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    for k in range(len(dt)):  # gtsam takes continuous densities: discrete variance * dt
        params.setGyroscopeCovariance(np.diag(gv[k] * dt[k]))
        params.setAccelerometerCovariance(np.diag(av[k] * dt[k]))
        pim.integrateMeasurement(a[k], w[k], dt[k])
    C = pim.preintMeasCov()[np.ix_(PERM, PERM)]
    # gtsam's rotation block is the covariance of its tangent theta; ours is of the right
    # perturbation d_phi = Jr(theta) d_theta.
    M = np.eye(9)
    M[:3, :3] = lie.so3_jr(pim.preintegrated()[:3])
    return M @ C @ M.T


def test_covariance_agrees_with_gtsam():
    rng = np.random.default_rng(12)
    K = 50
    dt = rng.uniform(0.002, 0.008, K)
    gv, av = rng.uniform(1e-5, 1e-3, (K, 3)), rng.uniform(1e-3, 1e-1, (K, 3))
    a = rng.normal(size=(K, 3)) * 4
    mask = np.ones((1, K), bool)
    # Without rotation both propagations are exact: agreement to 1e-8 (relative).
    w = np.zeros((K, 3))
    ours = preintegrate(w[None], a[None], dt[None], mask, gv[None], av[None]).numpy().cov[0]
    ref = _gtsam_cov(w, a, dt, gv, av)
    assert _gap(ours, ref) < 1e-8
    # With rotation gtsam linearises its tangent-space update to first order
    # (d theta'/d theta ~ I - [w dt]x / 2); the gap is that approximation, small and
    # shrinking with the step: 5e-5 here in correlation units of each block (a transposed
    # Exp(w dt) in the step's rotation block reads 6e-4).
    axis = rng.normal(size=3)
    w = axis / np.linalg.norm(axis) * rng.uniform(-1, 1, (K, 1))
    ours = preintegrate(w[None], a[None], dt[None], mask, gv[None], av[None]).numpy().cov[0]
    ref = _gtsam_cov(w, a, dt, gv, av)
    assert _gap(ours, ref) < 1.5e-4


def _gap(ours, ref):
    """Largest difference in correlation units, |C - C_ref| / sqrt(C_ref_ii C_ref_jj): every block
    on its own scale (normalising by the largest entry would hide the small rotation block)."""
    d = np.sqrt(np.diag(ref))
    return float((np.abs(ours - ref) / np.outer(d, d)).max())


def test_midpoint_covariance_and_bias_jacobians_match_monte_carlo():
    """The second-order step: its propagated covariance against perturbed measurements, and its
    bias Jacobians (the same recursion with the bias as input) against biased measurements."""
    rng = np.random.default_rng(13)
    K, N = 60, 4000
    w, a, dt = _motion(rng, K)
    gv = rng.uniform(0.5e-3, 2e-3, (K, 3))
    av = rng.uniform(0.5e-3, 2e-3, (K, 3))
    mask = np.ones((1, K), bool)
    nom = preintegrate(w[None], a[None], dt[None], mask, gv[None], av[None], jacobians=True,
                       integration="midpoint").numpy()
    wn = w + rng.normal(size=(N, K, 3)) * np.sqrt(gv)
    an = a + rng.normal(size=(N, K, 3)) * np.sqrt(av)
    mc = preintegrate(wn, an, np.tile(dt, (N, 1)), np.ones((N, K), bool), integration="midpoint").numpy()
    err = np.hstack([lie.so3_log(np.swapaxes(nom.dR, 1, 2) @ mc.dR), mc.dv - nom.dv, mc.dp - nom.dp])
    emp, cov = np.cov(err.T), nom.cov[0]
    np.testing.assert_allclose(np.diag(emp), np.diag(cov), rtol=0.10)
    s = np.sqrt(np.diag(cov))
    assert np.abs((emp - cov) / np.outer(s, s)).max() < 0.10
    # A constant bias b in the measurements moves the deltas by J b to first order.
    b = np.r_[2e-3, -1e-3, 3e-3, 0.02, -0.03, 0.01]
    biased = preintegrate((w + b[:3])[None], (a + b[3:])[None], dt[None], mask, integration="midpoint").numpy()
    moved = np.r_[lie.so3_log(nom.dR[0].T @ biased.dR[0]), biased.dv[0] - nom.dv[0], biased.dp[0] - nom.dp[0]]
    np.testing.assert_allclose(moved, -nom.J_bias[0] @ b, rtol=2e-2, atol=1e-7)
    # and subtracting the same bias (b_lin) undoes it exactly
    undone = preintegrate((w + b[:3])[None], (a + b[3:])[None], dt[None], mask, bias=b,
                          integration="midpoint").numpy()
    np.testing.assert_allclose(undone.dv, nom.dv, atol=1e-12)


def test_density_to_variance_and_cov0():
    eta = torch.tensor([[[2e-4, 2e-4, 2e-4], [1e-4, 1e-4, 1e-4]]], dtype=torch.float64)
    dt = torch.tensor([[0.01, 0.0]], dtype=torch.float64)  # second step is padding
    var = density_to_variance(eta, dt)
    np.testing.assert_allclose(var.numpy(), [[[2e-2] * 3, [0.0] * 3]])
    # Pure integration of white gyro noise with zero motion: Sigma_rot = sum var * dt^2
    # = eta * T, the random-walk law that makes eta a density.
    K, h, e = 100, 0.002, 3e-5
    dts = torch.full((1, K), h, dtype=torch.float64)
    var = density_to_variance(torch.full((1, K, 3), e, dtype=torch.float64), dts)
    z = torch.zeros(1, K, 3, dtype=torch.float64)
    cov0 = torch.eye(9, dtype=torch.float64) * 1e-6
    pre = preintegrate(z, z, dts, torch.ones(1, K, dtype=torch.bool), var, var * 0, cov0=cov0)
    np.testing.assert_allclose(pre.cov[0, :3, :3].numpy(), np.eye(3) * (e * K * h + 1e-6), rtol=1e-12)
    # cov0 is transported: with zero acceleration velocity variance stays, position grows.
    np.testing.assert_allclose(pre.cov[0, 3, 3].item(), 1e-6, rtol=1e-12)
    np.testing.assert_allclose(pre.cov[0, 6, 6].item(), 1e-6 * (1 + (K * h) ** 2), rtol=1e-12)
