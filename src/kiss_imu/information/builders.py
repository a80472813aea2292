"""Per-edge information matrices for inference-time PGO (paper eq. 11) and the fixed variant.

Orders: ICP edges [rot, trans] (6x6, the SE3 Log order of the between factor); IMU edges
[rot, vel, pos] (9x9, the order of the propagated covariance of eq. 5).

Adaptive (eq. 11):
  ICP:  Omega = s_overlap * diag(kappa_r I3, kappa_p I3)
  IMU:  block mode: diag(tau_R S_RR^-1, tau_v S_vv^-1, tau_p S_pp^-1) -- eq. 11 writes three
        separate Mahalanobis terms, each with its own block of Sigma;
        full mode:  D^1/2 Sigma^-1 D^1/2 with D = diag(tau_R I3, tau_v I3, tau_p I3), which
        keeps the cross-correlations of the propagated covariance.
Fixed (training-time PGO, eq. 6): w1 I6 for ICP, diag(w2 I3, w3 I3, w4 I3) for the IMU.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np

from kiss_imu.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Repairs:
    """Counted repairs made while building information matrices (reported in metrics.json)."""

    nan_overlap: int = 0
    floored_covariances: int = 0

    def as_dict(self) -> dict[str, int]:
        return {"nan_overlap": self.nan_overlap, "floored_covariances": self.floored_covariances}


def fixed_icp_information(n_edges: int, w_icp: float) -> np.ndarray:
    """w1 I6 per edge, (n, 6, 6)."""
    _check_positive("w_icp", w_icp)
    return np.broadcast_to(w_icp * np.eye(6), (n_edges, 6, 6)).copy()


def fixed_imu_information(n_edges: int, w_rot: float, w_vel: float, w_pos: float) -> np.ndarray:
    """diag(w2 I3, w3 I3, w4 I3) per edge, (n, 9, 9)."""
    for name, w in (("w_rot", w_rot), ("w_vel", w_vel), ("w_pos", w_pos)):
        _check_positive(name, w)
    d = np.repeat([w_rot, w_vel, w_pos], 3).astype(np.float64)
    return np.broadcast_to(np.diag(d), (n_edges, 9, 9)).copy()


def adaptive_icp_information(overlap: np.ndarray, kappa_r: float, kappa_p: float,
                             source: str = "ICP edges") -> tuple[np.ndarray, Repairs]:
    """s_overlap * diag(kappa_r I3, kappa_p I3) per edge; a NaN score counts as 0 (no ICP trust)."""
    _check_positive("kappa_r", kappa_r)
    _check_positive("kappa_p", kappa_p)
    s = np.asarray(overlap, dtype=np.float64).reshape(-1)
    bad = np.isfinite(s) & ((s < 0) | (s > 1))
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"{source}: column 'overlap' row {k} = {float(s[k])!r}; expected a fraction in [0, 1]")
    nan = ~np.isfinite(s)
    if nan.any():
        log.warning("%s: %d edges have no overlap score; their ICP information is 0", source, int(nan.sum()))
    s = np.where(nan, 0.0, s)
    d = np.repeat([kappa_r, kappa_p], 3).astype(np.float64)
    return s[:, None, None] * np.diag(d), Repairs(nan_overlap=int(nan.sum()))


def floor_covariance(cov: np.ndarray, min_variance: float) -> tuple[np.ndarray, int]:
    """Symmetrise and raise eigenvalues below min_variance; returns (cov, how many were floored)."""
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    w, V = np.linalg.eigh(cov)
    low = (w < min_variance).any(axis=-1)
    w = np.maximum(w, min_variance)
    return (V * w[..., None, :]) @ np.swapaxes(V, -1, -2), int(low.sum())


def adaptive_imu_information(cov: np.ndarray, tau_R: float, tau_v: float, tau_p: float,
                             mode: Literal["block", "full"] = "block", min_variance: float = 1e-12,
                             source: str = "propagated covariance") -> tuple[np.ndarray, Repairs]:
    """IMU information from the propagated covariance Sigma_{i,i+1} (n, 9, 9) [rot, vel, pos]."""
    for name, tau in (("tau_R", tau_R), ("tau_v", tau_v), ("tau_p", tau_p)):
        _check_positive(name, tau)
    cov = np.asarray(cov, dtype=np.float64)
    if cov.ndim != 3 or cov.shape[1:] != (9, 9):
        raise InputError(f"{source}: expected shape (n, 9, 9) in [rot, vel, pos] order, got {cov.shape}")
    if not np.all(np.isfinite(cov)):
        k = int(np.argmax(~np.isfinite(cov).all(axis=(1, 2))))
        raise InputError(f"{source}: edge {k} has a non-finite covariance")
    tau = np.array([tau_R, tau_v, tau_p], dtype=np.float64)
    info = np.zeros_like(cov)
    floored = 0
    if mode == "block":
        for b in range(3):
            sl = slice(3 * b, 3 * b + 3)
            blk, n = floor_covariance(cov[:, sl, sl], min_variance)
            floored += n
            info[:, sl, sl] = tau[b] * np.linalg.inv(blk)
    elif mode == "full":
        full, floored = floor_covariance(cov, min_variance)
        s = np.sqrt(np.repeat(tau, 3))
        info = s[:, None] * np.linalg.inv(full) * s[None, :]
    else:
        raise ValueError(f"mode = {mode!r}: expected 'block' or 'full'")
    if floored:
        log.warning("%s: floored %d covariance blocks at variance %.3g before inversion",
                    source, floored, min_variance)
    info = 0.5 * (info + np.swapaxes(info, -1, -2))
    return info, Repairs(floored_covariances=floored)


def _check_positive(name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name} = {value!r}: expected a finite weight > 0")
