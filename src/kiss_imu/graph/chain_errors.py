"""The pose graph's model of the ICP errors, and what it says about the chained edges over a horizon.

A graph solved with scan errors and persistent errors (graph/scan_errors.py) reads every ICP
edge's error, in the frame of the edge's end (T_true = Z Exp(-eps), right perturbation), as

    eps_j = w_j + n_{j+1} - Ad(Z_j^-1) n_j + [0; d_{j+1}]

with w white (the edge's scaled information), n the scan errors (the node's) and d the
persistent translation error, d_{j+1} = rho d_j + q, q ~ N(0, (1 - rho^2) P_{j+1}). Chained from
node a, the error of the relative pose P_a^-1 P_k (in node k's frame) is

    E_k = sum_j Ad(Z_{j+1..k-1})^-1 (w_j + [0; d_{j+1}]) + n_k - Ad(Z_{a..k-1})^-1 n_a,

the scan errors telescoping to the two ends. `relative_covariances` propagates its covariance
along the chain: what the graph believes the LiDAR alone is worth over seconds, which an outage
span asks of it and benchmarks/bench_chain_nees.py checks against ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kiss_imu import lie

__all__ = ["IcpErrorModel", "relative_covariances"]

_H = np.vstack([np.zeros((3, 3)), np.eye(3)])  # a translation error in the [rot, trans] tangent


@dataclass(frozen=True)
class IcpErrorModel:
    """The ICP error model a graph was solved with, per edge and node (graph/sequence.py builds it).

    edge_info (E,6,6): each edge's own white part (scaled; the fallback sigmas where the edge has
    no information of its own); scan_info (E+1,6,6) or None: the nodes' scan errors; drift_info
    (E+1,3,3) or None: the persistent error's marginal information P^-1, with rho its correlation
    from one edge to the next."""

    edge_info: np.ndarray
    scan_info: np.ndarray | None = None
    drift_info: np.ndarray | None = None
    rho: float = 0.0

    def __len__(self) -> int:
        return int(self.edge_info.shape[0])


def relative_covariances(T: np.ndarray, model: IcpErrorModel, a: int, b: int) -> np.ndarray:
    """(b - a, 6, 6) covariance of the error of P_a^-1 P_k, k = a+1 .. b, in node k's frame
    ([rot, trans]; module docstring), for the chain of edges T (E,4,4) under `model`."""
    n_edges = len(T)
    if not 0 <= a < b <= n_edges:
        raise ValueError(f"nodes a = {a}, b = {b}: expected 0 <= a < b <= {n_edges} (the chain's edges)")
    if len(model) != n_edges:
        raise ValueError(f"model of {len(model)} edges for a chain of {n_edges}")
    W = np.linalg.inv(model.edge_info[a:b])
    F = lie.se3_adjoint(np.linalg.inv(np.asarray(T[a:b], np.float64)))
    N = None if model.scan_info is None else np.linalg.inv(model.scan_info[a:b + 1])
    has_drift = model.drift_info is not None
    P = np.linalg.inv(model.drift_info[a:b + 1]) if has_drift else None
    rho = float(model.rho)
    S_AA, S_Ad = np.zeros((6, 6)), np.zeros((6, 3))
    S_dd = P[0].copy() if has_drift else np.zeros((3, 3))
    S_B = N[0].copy() if N is not None else np.zeros((6, 6))  # the entry scan's error, carried along
    out = np.empty((b - a, 6, 6))
    for m in range(b - a):
        Fm = F[m]
        if has_drift:
            S_dd_next = rho ** 2 * S_dd + (1.0 - rho ** 2) * P[m + 1]
            cross = rho * Fm @ S_Ad @ _H.T
            S_AA = Fm @ S_AA @ Fm.T + cross + cross.T + _H @ S_dd_next @ _H.T + W[m]
            S_Ad = rho * Fm @ S_Ad + _H @ S_dd_next
            S_dd = S_dd_next
        else:
            S_AA = Fm @ S_AA @ Fm.T + W[m]
        S_B = Fm @ S_B @ Fm.T
        out[m] = S_AA + S_B + (N[m + 1] if N is not None else 0.0)
    return 0.5 * (out + np.swapaxes(out, 1, 2))
