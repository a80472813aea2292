"""The ICP errors' rotation-translation coupling, per recording, from the graph's own residuals.

An edge's registration information (the point-to-plane Hessian at convergence) couples rotation
and translation only through the scene's geometry. KISS-ICP's real errors couple them otherwise:
a scan registered a little pitched against the local map sits a little forward or up as well,
so that the ground and walls stay where the map has them. On the simulated quadrupeds the
errors whitened by their registration information still correlate at 0.4-0.6 between pitch and
forward or vertical translation (against the truth), and the residuals of the independent-edge
graph show nearly the same correlations (docs/math.md, 'Rotation-translation coupling'). A
graph that takes the two as independent loses the cancellation the chain keeps.

So, per recording: whiten the independent-edge graph's ICP residuals with their (scaled)
information, w = L^T r, and read the correlation C (3x3) between their rotation and translation
rows. If the information were right, cov(w) would be block-diagonal in that respect; with

    R = [[I, C], [C^T, I]],    Omega' = L R^-1 L^T

it is the information whose whitened residuals have exactly that correlation. The diagonal
blocks are left to the variance-component estimation (their scales) and to the registration
(their shape). Residuals past the chi-square 99.9 % bound (outliers the robust kernel
discounts) are left out of C, and C is shrunk where R would not be safely positive definite.
"""

from __future__ import annotations

import numpy as np

from kiss_imu.graph import residuals
from kiss_imu.information import positive_definite

__all__ = ["rot_trans_correlation", "recoloured", "MIN_RESIDUALS", "MAX_CORRELATION"]

MIN_RESIDUALS = 30  # fewer residuals than this: too few to read nine correlations from
MAX_CORRELATION = 0.9  # largest singular value C may keep (R's smallest eigenvalue is 1 - that)
_CHI2_6_999 = 22.458  # chi-square, 6 dof, 99.9 %


def rot_trans_correlation(pose_factors, states, info: np.ndarray) -> dict:
    """{'C': (3,3) rot x trans correlation of the whitened ICP residuals, 'residuals': used,
    'excluded': past the bound, 'shrink': factor applied to C (1: none)} for a solved graph's
    `states` and its ICP factors' (scaled) information `info`; C is zero with too few residuals."""
    f = pose_factors
    r, _, _ = residuals.pose_between(states.R[f.i], states.p[f.i], states.R[f.j], states.p[f.j], f.T, False)
    w = np.einsum("eba,eb->ea", np.linalg.cholesky(info), r)  # L^T r
    keep = np.einsum("ea,ea->e", w, w) <= _CHI2_6_999
    out = {"C": np.zeros((3, 3)), "residuals": int(keep.sum()), "excluded": int((~keep).sum()), "shrink": 1.0}
    if keep.sum() < MIN_RESIDUALS:
        return out
    S = w[keep].T @ w[keep] / keep.sum()
    d = np.sqrt(np.diag(S))
    C = (S / np.outer(d, d))[:3, 3:]
    top = float(np.linalg.svd(C, compute_uv=False)[0])
    if top > MAX_CORRELATION:
        out["shrink"] = MAX_CORRELATION / top
        C = C * out["shrink"]
    out["C"] = C
    return out


def recoloured(info: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(E,6,6) L R^-1 L^T of every finite information (L its Cholesky factor, R = [[I, C], [C^T, I]]);
    NaN or non-positive-definite ones stay as they are (they carry no factor), and all of them where C
    is zero."""
    info = np.asarray(info, np.float64)
    if not np.any(C):  # nothing read (too few residuals): the information as it is, bit for bit
        return info.copy()
    R = np.eye(6)
    R[:3, 3:], R[3:, :3] = C, np.asarray(C).T
    R_inv = np.linalg.inv(R)
    out, ok = info.copy(), positive_definite(info)
    if ok.any():
        L = np.linalg.cholesky(info[ok])
        out[ok] = np.einsum("eab,bc,edc->ead", L, R_inv, L)
    return out
