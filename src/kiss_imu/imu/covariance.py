"""Error-state propagation of the preintegrated [rot, vel, pos] (paper eq. 5) and bias Jacobians.

Error state: dR_true = dR Exp(d_phi), dv_true = dv + d_v, dp_true = dp + d_p
(Forster et al. 2015/2017, the right-perturbation form). One step of length h with gyro w,
specific force a and rotation R = dR_{i,k} at the step's start. The specific force is
rotated by R_a: R itself (zero-order hold, eq. 3) or the midpoint rotation
R_a = R Exp(w h / 2) (second-order step). With M = Exp(w h / 2)^T for the midpoint step
(I for the hold):

    A = [[Exp(w h)^T,             0,      0],
         [-R_a [a]x M h,          I,      0],
         [-R_a [a]x M h^2 / 2,    I h,    I]]
    B_w = [Jr(w h) h; -R_a [a]x Jr(w h/2) h^2/2; -R_a [a]x Jr(w h/2) h^3/4]   (last two: midpoint only)
    B_a = [0; R_a h; R_a h^2 / 2]
    Sigma' = A Sigma A^T + B_w diag(var_w) B_w^T + B_a diag(var_a) B_a^T

var_w, var_a are DISCRETE per-step variances. A noise density eta (continuous, unit^2 s:
a learned one, or sigma^2 of a datasheet's unit/sqrt(Hz)) converts with ``density_to_variance``.
A bias b enters as a - b_a and w - b_g, i.e. as the noise inputs with the opposite sign, so
the first-order bias Jacobian J = d[dR, dv, dp]/d[b_g, b_a] (9x6, Forster 2017 appendix)
follows the same recursion: J' = A J - [B_w, B_a].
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


def step_matrices(R: torch.Tensor, gyro: torch.Tensor, acc: torch.Tensor, dt: torch.Tensor,
                  midpoint: bool = False):
    """A (B,9,9), B_w (B,9,3), B_a (B,9,3) of one step (see the module docstring); R at the step's start."""
    n = R.shape[0]
    eye = torch.eye(3, dtype=R.dtype).expand(n, 3, 3)
    zero = torch.zeros_like(R)
    phi = gyro * dt[:, None]
    dtm = dt[:, None, None]
    Bw_rot = lie.so3_jr(phi) * dtm
    if midpoint:
        half = lie.so3_exp(0.5 * phi)
        Ra = R @ half
        Rax = Ra @ lie.hat(acc)
        Ra_hat = Rax @ half.transpose(-1, -2)
        Jh = Rax @ lie.so3_jr(0.5 * phi)
        Bw = torch.cat([Bw_rot, -0.5 * Jh * dtm * dtm, -0.25 * Jh * dtm * dtm * dtm], -2)
    else:
        Ra = R
        Ra_hat = R @ lie.hat(acc)
        Bw = torch.cat([Bw_rot, zero, zero], -2)
    A = torch.cat([
        torch.cat([lie.so3_exp(phi).transpose(-1, -2), zero, zero], -1),
        torch.cat([-Ra_hat * dtm, eye, zero], -1),
        torch.cat([-0.5 * Ra_hat * dtm * dtm, eye * dtm, eye], -1),
    ], -2)
    Ba = torch.cat([zero, Ra * dtm, 0.5 * Ra * dtm * dtm], -2)
    return A, Bw, Ba
