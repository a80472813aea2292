"""Node states and factor containers of the pose graph, with input validation.

Node tangent (internal, per node): [d_phi (3), d_p (3), d_v (3)] with the retraction
R <- R Exp(d_phi), p <- p + R d_p, v <- v + d_v (Forster et al.'s choice; the optimum
does not depend on it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kiss_imu.errors import InputError

__all__ = ["States", "PoseFactors", "ImuFactors", "Prior", "check_information", "check_finite"]


@dataclass
class States:
    R: np.ndarray  # (N,3,3) body-to-world rotation
    p: np.ndarray  # (N,3) world position
    v: np.ndarray  # (N,3) world velocity

    def __len__(self) -> int:
        return int(self.R.shape[0])

    def copy(self) -> "States":
        return States(self.R.copy(), self.p.copy(), self.v.copy())

    def select(self, idx) -> "States":
        return States(self.R[idx].copy(), self.p[idx].copy(), self.v[idx].copy())

    def poses(self) -> np.ndarray:
        """(N,4,4) homogeneous poses."""
        T = np.zeros((len(self), 4, 4))
        T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = self.R, self.p, 1.0
        return T


@dataclass
class PoseFactors:
    """Between-pose factors (ICP): T_ij = pose of node j in node i, info (E,6,6) [rot, trans]."""

    i: np.ndarray
    j: np.ndarray
    T: np.ndarray
    info: np.ndarray

    def __len__(self) -> int:
        return int(np.asarray(self.i).shape[0])


@dataclass
class ImuFactors:
    """Preintegrated IMU factors: deltas (E,3,3)/(E,3)/(E,3), dt (E,), info (E,9,9) [rot, vel, pos]."""

    i: np.ndarray
    j: np.ndarray
    dR: np.ndarray
    dv: np.ndarray
    dp: np.ndarray
    dt: np.ndarray
    info: np.ndarray

    def __len__(self) -> int:
        return int(np.asarray(self.i).shape[0])

    @classmethod
    def from_preintegrated(cls, i, j, pre, info) -> "ImuFactors":
        pre = pre.numpy() if hasattr(pre, "numpy") else pre
        return cls(np.asarray(i), np.asarray(j), np.asarray(pre.dR), np.asarray(pre.dv),
                   np.asarray(pre.dp), np.asarray(pre.dt_total), np.asarray(info))


@dataclass
class Prior:
    """Prior on one node: residual [Log_SE3(T_prior^-1 T) rot, v - v_prior, trans], info 9x9 [rot, vel, pos]."""

    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    info: np.ndarray
    node: int = 0


def check_information(info: np.ndarray, dim: int, what: str) -> np.ndarray:
    """(E,dim,dim) symmetric positive definite information -> its Cholesky factors L (info = L L^T)."""
    info = np.asarray(info, dtype=np.float64)
    if info.ndim == 2:
        info = info[None]
    if info.shape[1:] != (dim, dim):
        raise InputError(f"{what}: information has shape {info.shape}; expected (E,{dim},{dim})")
    finite = np.isfinite(info).all(axis=(1, 2))
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise InputError(f"{what}: information of factor {k} contains NaN/inf "
                         f"({int((~finite).sum())} factors); expected finite values")
    asym = np.abs(info - np.swapaxes(info, 1, 2)).max(axis=(1, 2))
    scale = np.abs(info).max(axis=(1, 2))
    bad = asym > 1e-9 * np.maximum(scale, 1e-300)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{what}: information of factor {k} is not symmetric "
                         f"(max |I - I^T| = {asym[k]:.3g}); expected a symmetric matrix")
    try:
        return np.linalg.cholesky(info)
    except np.linalg.LinAlgError:
        eig = np.linalg.eigvalsh(info).min(axis=1)
        k = int(np.argmin(eig))
        raise InputError(f"{what}: information of factor {k} is not positive definite "
                         f"(smallest eigenvalue {eig[k]:.3g}; {int((eig <= 0).sum())} such factors); "
                         "expected a positive-definite matrix") from None


def check_finite(what: str, unit: str = "factor", **arrays) -> None:
    """Raise InputError naming the first factor whose array holds NaN/inf."""
    for name, arr in arrays.items():
        arr = np.asarray(arr, dtype=np.float64)
        bad = ~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1) if arr.ndim else ~np.isfinite(arr[None])
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"{what}: {name} has NaN/inf at {unit} {k} ({int(bad.sum())} {unit}s); "
                             "expected finite values")
