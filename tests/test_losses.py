"""Losses: residual frames, the Gaussian NLL against scipy, eq. 10/14 weighting, and the
NLL's pull on eta through the shared covariance propagation."""

from __future__ import annotations

import numpy as np
import torch
from scipy.stats import multivariate_normal

from kiss_imu import imu as imu_math
from kiss_imu.lie import so3_exp
from kiss_imu.train.losses import (Residuals, gaussian_nll, interval_losses, safe_norm,
                                   state_residuals)


def _rand_rot(rng, n):
    return so3_exp(torch.from_numpy(rng.normal(0, 1.0, (n, 3))))


def test_residuals_are_in_the_covariance_frames():
    """R_label = R_hat Exp(d) gives rot residual d; velocity/position residuals are the
    world differences rotated into frame i (same norms as the paper's world-frame eq. 8)."""
    rng = np.random.default_rng(0)
    R_i, R_hat = _rand_rot(rng, 4), _rand_rot(rng, 4)
    d = torch.from_numpy(rng.normal(0, 0.05, (4, 3)))
    v_hat, p_hat = torch.randn(4, 3, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64)
    dv, dp = torch.from_numpy(rng.normal(0, 1, (4, 3))), torch.from_numpy(rng.normal(0, 1, (4, 3)))
    res = state_residuals(R_i, R_hat, v_hat, p_hat, R_hat @ so3_exp(d), v_hat + dv, p_hat + dp)
    torch.testing.assert_close(res.rot, d, atol=1e-12, rtol=0)
    torch.testing.assert_close(res.vel, (R_i.transpose(1, 2) @ dv[..., None])[..., 0])
    torch.testing.assert_close(res.pos, (R_i.transpose(1, 2) @ dp[..., None])[..., 0])
    torch.testing.assert_close(safe_norm(res.vel), dv.norm(dim=1))


def test_gaussian_nll_matches_scipy():
    rng = np.random.default_rng(1)
    for _ in range(3):
        A = rng.normal(size=(3, 3))
        cov = A @ A.T + 0.1 * np.eye(3)
        e = rng.normal(size=3)
        ref = -multivariate_normal(np.zeros(3), cov).logpdf(e) - 1.5 * np.log(2 * np.pi)
        got = gaussian_nll(torch.from_numpy(e)[None], torch.from_numpy(cov)[None])
        assert abs(float(got[0]) - ref) < 1e-10


def test_gaussian_nll_is_nan_for_a_non_positive_definite_block():
    cov = torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64))[None]
    assert torch.isnan(gaussian_nll(torch.zeros(1, 3, dtype=torch.float64), cov)).all()


def test_safe_norm_has_a_finite_gradient_at_zero():
    x = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    safe_norm(x).sum().backward()
    assert torch.isfinite(x.grad).all() and float(x.grad.abs().max()) == 0.0


def test_interval_losses_combine_as_eq_10_and_weight_as_eq_14():
    rng = np.random.default_rng(2)
    res = Residuals(*(torch.from_numpy(rng.normal(0, 0.1, (5, 3))) for _ in range(3)))
    A = torch.from_numpy(rng.normal(size=(5, 9, 9)))
    cov = A @ A.transpose(1, 2) + 0.5 * torch.eye(9, dtype=torch.float64)
    w = torch.from_numpy(rng.uniform(0.2, 3.0, 5))
    eps = 0.37
    total, parts = interval_losses(res, cov, w, eps)
    for n in range(5):
        pose = sum(np.linalg.norm(getattr(res, k)[n].numpy()) for k in ("rot", "vel", "pos"))
        nll = 0.0
        for k, sl in (("rot", slice(0, 3)), ("vel", slice(3, 6)), ("pos", slice(6, 9))):
            C = cov[n, sl, sl].numpy()
            nll += -multivariate_normal(np.zeros(3), C).logpdf(getattr(res, k)[n].numpy()) - 1.5 * np.log(2 * np.pi)
        assert abs(float(total[n]) - float(w[n]) * (pose + eps * nll)) < 1e-9
    unweighted, _ = interval_losses(res, cov, torch.ones(5, dtype=torch.float64), eps)
    torch.testing.assert_close(total, w * unweighted)


def test_nll_pushes_eta_up_where_residuals_are_large_and_down_where_small():
    """Two identical intervals, one labelled 10 sigma off, one exactly: the NLL gradient
    on the learned densities is negative (raise eta) for the first, positive for the second,
    and one gradient step moves eta that way."""
    K, dt = 20, 0.005
    gyro = torch.zeros(2, K, 3, dtype=torch.float64)
    acc = torch.zeros(2, K, 3, dtype=torch.float64)
    acc[..., 2] = 9.81
    dts = torch.full((2, K), dt, dtype=torch.float64)
    mask = torch.ones(2, K, dtype=torch.bool)
    log_eta = torch.log(torch.tensor([1e-4] * 3 + [1e-3] * 3, dtype=torch.float64)).repeat(2, K, 1)
    log_eta.requires_grad_(True)

    def predict(log_eta):
        var = imu_math.density_to_variance(log_eta.exp(), dts)
        pre = imu_math.preintegrate(gyro, acc, dts, mask, var[..., :3], var[..., 3:])
        R_i = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
        z = torch.zeros(2, 3, dtype=torch.float64)
        return (R_i,) + imu_math.propagate(R_i, z, z, pre, (0.0, 0.0, -9.81)) + (pre,)

    with torch.no_grad():
        sd = predict(log_eta)[-1].cov.diagonal(dim1=1, dim2=2).sqrt()
    off = torch.stack([10 * sd[0], 0 * sd[1]])  # interval 0: 10 sigma residual; 1: none

    def nll(log_eta):
        R_i, R_hat, v_hat, p_hat, pre = predict(log_eta)
        R_lab = R_hat.detach() @ so3_exp(off[:, 0:3])
        res = state_residuals(R_i, R_hat, v_hat, p_hat, R_lab, v_hat.detach() + off[:, 3:6],
                              p_hat.detach() + off[:, 6:9])
        _, parts = interval_losses(res, pre.cov, torch.ones(2, dtype=torch.float64), 1.0)
        return parts["nll_r"] + parts["nll_v"] + parts["nll_p"]

    loss = nll(log_eta)
    loss.sum().backward()
    g = log_eta.grad
    assert (g[0] < 0).all() and (g[1] > 0).all()
    with torch.no_grad():  # a small step against the gradient lowers both intervals' loss
        stepped = log_eta - 0.01 * g / g.abs().max()
    after = nll(stepped.detach())
    assert (after < loss.detach()).all()
