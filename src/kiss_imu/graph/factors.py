"""Node states and factor containers of the pose graph, with input validation.

A node holds R, p, v, the IMU biases b_g, b_a and, in a graph with scan-error factors, the
registration error n = [rot, trans] of its scan. Node tangent (internal, per node):
[d_phi (3), d_p (3), d_v (3), d_bg (3), d_ba (3), d_n (6)] with the retraction R <- R Exp(d_phi),
p <- p + R d_p, v <- v + d_v, b <- b + d_b, n <- n + d_n (Forster et al.'s choice; the optimum
does not depend on it). A graph keeps only the columns it has factors for: 9 without bias
factors (no IMU factor with bias Jacobians, no bias prior or random walk), 15 with them, 21 with
scan errors too: the block size is the graph's, not a constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kiss_imu.errors import InputError

__all__ = ["States", "PoseFactors", "ImuFactors", "BiasFactors", "ScanFactors", "Prior", "check_information",
           "check_finite", "NAV_DIM", "BIAS_DIM", "SCAN_DIM", "DRIFT_DIM", "DriftFactors"]

NAV_DIM = 9   # [phi, p, v]
BIAS_DIM = 6  # [b_g, b_a]
SCAN_DIM = 6  # [rot, trans] registration error of the node's scan
DRIFT_DIM = 3  # persistent translation error of the ICP edge that ends at the node (drift graphs)


@dataclass
class States:
    R: np.ndarray  # (N,3,3) body-to-world rotation
    p: np.ndarray  # (N,3) world position
    v: np.ndarray  # (N,3) world velocity
    bg: np.ndarray | None = None  # (N,3) gyro bias [rad/s]; zeros if not given
    ba: np.ndarray | None = None  # (N,3) accelerometer bias [m/s^2]
    # (N,6) registration error of the node's scan [rot, trans] (scan-error graphs); (N,9) in drift graphs,
    # columns 6:9 the persistent translation error of the edge ending at the node (DriftFactors)
    n: np.ndarray | None = None

    def __post_init__(self):
        k = len(self)
        self.bg = np.zeros((k, 3)) if self.bg is None else np.asarray(self.bg, np.float64)
        self.ba = np.zeros((k, 3)) if self.ba is None else np.asarray(self.ba, np.float64)
        self.n = np.zeros((k, SCAN_DIM)) if self.n is None else np.asarray(self.n, np.float64)

    def __len__(self) -> int:
        return int(self.R.shape[0])

    @property
    def bias(self) -> np.ndarray:
        """(N,6) [b_g, b_a]."""
        return np.concatenate([self.bg, self.ba], axis=1)

    def copy(self) -> "States":
        return States(self.R.copy(), self.p.copy(), self.v.copy(), self.bg.copy(), self.ba.copy(), self.n.copy())

    def select(self, idx) -> "States":
        return States(self.R[idx].copy(), self.p[idx].copy(), self.v[idx].copy(), self.bg[idx].copy(),
                      self.ba[idx].copy(), self.n[idx].copy())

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
    """Preintegrated IMU factors: deltas (E,3,3)/(E,3)/(E,3), dt (E,), info (E,9,9) [rot, vel, pos].

    With J_bias (E,9,6) and b_lin (E,6) the factor is bias-aware: the deltas were integrated
    with bias b_lin and are corrected to first order for node i's bias b_i (Forster 2017).
    Without them the biases are not states of the factor (the 9-dim graph of eq. 6).
    """

    i: np.ndarray
    j: np.ndarray
    dR: np.ndarray
    dv: np.ndarray
    dp: np.ndarray
    dt: np.ndarray
    info: np.ndarray
    J_bias: np.ndarray | None = None
    b_lin: np.ndarray | None = None

    def __len__(self) -> int:
        return int(np.asarray(self.i).shape[0])

    @property
    def bias_aware(self) -> bool:
        return self.J_bias is not None

    def select(self, rows) -> "ImuFactors":
        """The factors `rows` (indices or a mask), node indices unchanged."""
        sel = lambda x: None if x is None else np.asarray(x)[rows]  # noqa: E731
        return ImuFactors(*(sel(getattr(self, k)) for k in ("i", "j", "dR", "dv", "dp", "dt", "info")),
                          sel(self.J_bias), sel(self.b_lin))

    @classmethod
    def from_preintegrated(cls, i, j, pre, info) -> "ImuFactors":
        pre = pre.numpy() if hasattr(pre, "numpy") else pre
        J = getattr(pre, "J_bias", None)
        b = getattr(pre, "b_lin", None)
        if J is not None and b is None:
            b = np.zeros((len(pre.dt_total), 6))
        return cls(np.asarray(i), np.asarray(j), np.asarray(pre.dR), np.asarray(pre.dv),
                   np.asarray(pre.dp), np.asarray(pre.dt_total), np.asarray(info),
                   None if J is None else np.asarray(J), None if b is None else np.asarray(b, np.float64))


@dataclass
class BiasFactors:
    """Bias random walk between nodes: residual b_j - b_i (6), info (E,6,6) [b_g, b_a]."""

    i: np.ndarray
    j: np.ndarray
    info: np.ndarray

    def __len__(self) -> int:
        return int(np.asarray(self.i).shape[0])


@dataclass
class ScanFactors:
    """Registration error of a node's scan, zero-mean: residual n (6) [rot, trans], info (E,6,6).

    With these, every ICP factor of the graph reads its edge's error as n_j - Ad(Z^-1) n_i plus its
    own: a scan registered against a local map errs once, and both edges it ends and starts carry
    that error with opposite signs (docs/math.md, 'Scan errors')."""

    node: np.ndarray
    info: np.ndarray

    def __len__(self) -> int:
        return int(np.asarray(self.node).shape[0])


@dataclass
class DriftFactors:
    """The persistent part of the ICP edges' translation error, a first-order Gauss-Markov process
    along the chain: d_j (3, of the edge ending at node j, in its residual's frame) with d_j - rho d_{j-1} ~ N(0, (1 - rho^2) P_j)
    and d_0, d_1 ~ N(0, P) (stationary). info (N,3,3) = P_j^-1; rho in [0, 1).

    With these, every ICP factor of the graph reads its translation error as d_j plus the scan errors
    and its own: on open ground KISS-ICP's speed along the track is off by the same sign over many
    scans (docs/math.md, 'Persistent edge errors'), which no white per-edge model can express."""

    info: np.ndarray
    rho: float

    def __len__(self) -> int:
        return int(np.asarray(self.info).shape[0])


@dataclass
class Prior:
    """Prior on one node: residual [Log_SE3(T_prior^-1 T) rot, v - v_prior, trans], info 9x9 [rot, vel, pos];
    with `bias` (6,) and `bias_info` (6,6) also b - bias on the node's [b_g, b_a]."""

    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    info: np.ndarray
    node: int = 0
    bias: np.ndarray | None = None
    bias_info: np.ndarray | None = None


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
