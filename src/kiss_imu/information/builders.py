"""Per-edge information matrices of the pose graph: fixed weights (eq. 6) and adaptive (eq. 11).

Orders: ICP edges [rot, trans] (6x6, the SE3 Log order of the between factor); IMU edges
[rot, vel, pos] (9x9, the order of the propagated covariance of eq. 5).

Every information has a physical scale from a model; the paper's weights are dimensionless
multipliers on it (default 1):
  ICP, fixed:     w1 Omega_e, with Omega_e each edge's registration information (lidar/);
  ICP, adaptive:  s_overlap D^1/2 Omega_e D^1/2, D = diag(kappa_r I3, kappa_p I3) (eq. 11);
  IMU:            from the propagated covariance Sigma (eq. 5) of the unit's noise model
                  (fixed variants) or of the network's densities (adaptive variants), with
                  multipliers (w2, w3, w4) or (tau_R, tau_v, tau_p):
                  full mode:  D^1/2 Sigma^-1 D^1/2, D = diag(w_R I3, w_v I3, w_p I3), which keeps
                  the cross-correlations of the propagated covariance;
                  block mode: diag(w_R S_RR^-1, w_v S_vv^-1, w_p S_pp^-1), eq. 11's three
                  separate Mahalanobis terms.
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


def positive_definite(info: np.ndarray) -> np.ndarray:
    """(E,) whether each (E,n,n) information is finite and positive definite (of its symmetric part):
    the ones that can carry a factor."""
    info = np.asarray(info, np.float64)
    good = np.isfinite(info).all((1, 2))
    out = np.zeros(len(info), bool)
    if good.any():
        out[good] = np.linalg.eigvalsh(0.5 * (info[good] + np.swapaxes(info[good], 1, 2)))[:, 0] > 0
    return out


def icp_information(edge_info: np.ndarray, w_icp: float = 1.0) -> np.ndarray:
    """w1 Omega_e per edge (E,6,6); an edge without information (NaN) stays NaN (no factor)."""
    _check_positive("w_icp", w_icp)
    return w_icp * np.asarray(edge_info, dtype=np.float64)


def adaptive_icp_information(edge_info: np.ndarray, overlap: np.ndarray, kappa_r: float, kappa_p: float,
                             source: str = "ICP edges") -> tuple[np.ndarray, Repairs]:
    """eq. 11: s_overlap D^1/2 Omega_e D^1/2 per edge; a NaN score counts as 0 (no ICP trust)."""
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
    d = np.sqrt(np.repeat([kappa_r, kappa_p], 3).astype(np.float64))
    info = s[:, None, None] * d[:, None] * np.asarray(edge_info, dtype=np.float64) * d[None, :]
    return info, Repairs(nan_overlap=int(nan.sum()))


def floor_covariance(cov: np.ndarray, min_variance: float) -> tuple[np.ndarray, int]:
    """Symmetrise and raise eigenvalues below min_variance; returns (cov, how many were floored)."""
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    w, V = np.linalg.eigh(cov)
    low = (w < min_variance).any(axis=-1)
    w = np.maximum(w, min_variance)
    return (V * w[..., None, :]) @ np.swapaxes(V, -1, -2), int(low.sum())


def imu_information(cov: np.ndarray, tau_R: float = 1.0, tau_v: float = 1.0, tau_p: float = 1.0,
                    mode: Literal["block", "full"] = "full", min_variance: float = 1e-12,
                    source: str = "propagated covariance") -> tuple[np.ndarray, Repairs]:
    """IMU information from the propagated covariance Sigma_{i,i+1} (n, 9, 9) [rot, vel, pos];
    tau_* are the multipliers (w2..w4 or eq. 11's tau)."""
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
