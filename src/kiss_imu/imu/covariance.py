"""Error-state covariance propagation of the preintegrated [rot, vel, pos] (paper eq. 5).

Error state: dR_true = dR Exp(d_phi), dv_true = dv + d_v, dp_true = dp + d_p
(Forster et al. 2015, the right-perturbation form). One zero-order-hold step with
held gyro w, specific force a, length dt, and rotation R = dR_{i,k} at the step's start:

    A = [[Exp(w dt)^T,         0,      0],
         [-R [a]x dt,          I,      0],
         [-R [a]x dt^2 / 2,    I dt,   I]]
    B_w = [Jr(w dt) dt; 0; 0]      B_a = [0; R dt; R dt^2 / 2]
    Sigma' = A Sigma A^T + B_w diag(var_w) B_w^T + B_a diag(var_a) B_a^T

var_w, var_a are DISCRETE per-sample variances of the held measurement. A learned
noise density eta (continuous, unit^2 * s) converts with ``density_to_variance``.
"""

from __future__ import annotations

import torch

from kiss_imu import lie

__all__ = ["density_to_variance", "step_matrices"]


def density_to_variance(eta, dt):
    """Per-step discrete variance of a noise density: eta / dt (0 where dt <= 0, e.g. padding)."""
    eta = torch.as_tensor(eta, dtype=torch.float64)
    dt = torch.as_tensor(dt, dtype=torch.float64)
    pos = dt > 0
    safe = torch.where(pos, dt, torch.ones_like(dt))
    if eta.dim() == dt.dim() + 1:
        return eta / safe[..., None] * pos[..., None]
    return eta / safe * pos


def step_matrices(R: torch.Tensor, gyro: torch.Tensor, acc: torch.Tensor, dt: torch.Tensor):
    """A (B,9,9), B_w (B,9,3), B_a (B,9,3) of one step (see the module docstring)."""
    n = R.shape[0]
    eye = torch.eye(3, dtype=R.dtype).expand(n, 3, 3)
    zero = torch.zeros_like(R)
    phi = gyro * dt[:, None]
    dtm = dt[:, None, None]
    Ra = R @ lie.hat(acc)
    A = torch.cat([
        torch.cat([lie.so3_exp(phi).transpose(-1, -2), zero, zero], -1),
        torch.cat([-Ra * dtm, eye, zero], -1),
        torch.cat([-0.5 * Ra * dtm * dtm, eye * dtm, eye], -1),
    ], -2)
    Bw = torch.cat([lie.so3_jr(phi) * dtm, zero, zero], -2)
    Ba = torch.cat([zero, R * dtm, 0.5 * R * dtm * dtm], -2)
    return A, Bw, Ba

