"""Training losses: pose losses (paper eq. 8), Gaussian NLL with the propagated covariance
(eq. 9), their sum with epsilon (eq. 10) and the per-sample GMM weights (eq. 13-14).

Residual frames match the covariance of the preintegration (order [rot, vel, pos]): the
rotation residual is Log(R_hat^T R_label), the right perturbation of dR; velocity and
position residuals are rotated into the start frame i, where dv and dp and their
covariance blocks live. Rotating does not change the Euclidean norms of eq. 8, so the
pose losses equal the paper's world-frame ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from kiss_imu.lie import so3_log

COMPONENTS = ("L_r", "L_v", "L_p", "nll_r", "nll_v", "nll_p")


@dataclass
class Residuals:
    rot: torch.Tensor  # (B, 3) rad
    vel: torch.Tensor  # (B, 3) m/s, frame i
    pos: torch.Tensor  # (B, 3) m, frame i


def state_residuals(R_i: torch.Tensor, R_hat: torch.Tensor, v_hat: torch.Tensor, p_hat: torch.Tensor,
                    R_lab: torch.Tensor, v_lab: torch.Tensor, p_lab: torch.Tensor) -> Residuals:
    """Label minus prediction at t_j, in the frames of the preintegrated covariance."""
    Rt = R_i.transpose(-1, -2)
    return Residuals(rot=so3_log(R_hat.transpose(-1, -2) @ R_lab),
                     vel=(Rt @ (v_lab - v_hat)[..., None])[..., 0],
                     pos=(Rt @ (p_lab - p_hat)[..., None])[..., 0])


def safe_norm(x: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis with a finite (zero) gradient at the origin."""
    return torch.sqrt((x * x).sum(-1) + 1e-24)


def gaussian_nll(e: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """0.5 (e^T cov^-1 e + ln det cov) per sample, e (B, n), cov (B, n, n).

    A block that is not positive definite gives NaN for that sample (the loop reports it)
    rather than a silently regularised value.
    """
    cov = 0.5 * (cov + cov.transpose(-1, -2))
    L, info = torch.linalg.cholesky_ex(cov)
    z = torch.linalg.solve_triangular(L, e[..., None], upper=False)[..., 0]
    logdet = 2 * torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1)
    nll = 0.5 * ((z * z).sum(-1) + logdet)
    return torch.where(info == 0, nll, torch.full_like(nll, float("nan")))


def interval_losses(res: Residuals, cov: torch.Tensor, weight: torch.Tensor,
                    epsilon: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Per-sample loss w_n (L_r + L_v + L_p + epsilon (NLL_r + NLL_v + NLL_p)) -> (B,), parts.

    `cov` is the propagated 9x9 covariance [rot, vel, pos]; `weight` the GMM weight of each
    interval (ones for the plain variant). The batch loss (eq. 14) is the mean of the first
    output. The unweighted parts are returned for the curves.
    """
    parts = {
        "L_r": safe_norm(res.rot), "L_v": safe_norm(res.vel), "L_p": safe_norm(res.pos),
        "nll_r": gaussian_nll(res.rot, cov[..., 0:3, 0:3]),
        "nll_v": gaussian_nll(res.vel, cov[..., 3:6, 3:6]),
        "nll_p": gaussian_nll(res.pos, cov[..., 6:9, 6:9]),
    }
    pose = parts["L_r"] + parts["L_v"] + parts["L_p"]
    nll = parts["nll_r"] + parts["nll_v"] + parts["nll_p"]
    total = weight * (pose + epsilon * nll) if epsilon > 0 else weight * pose
    return total, parts
