"""The LiDAR-only reference trajectory (`lidar_only` variant): the ICP edges chained, no IMU.

Every ICP edge it is given (relative pose of IMU frame j in IMU frame i) is composed from the
first node, including edges with ok = False: their stored pose is the backend's estimate or its
constant-velocity prediction (docs/icp.md), which is what a LiDAR-only odometry would
report there; they are counted. The evaluate stage gives it the edges the graphs keep (inside
the IMU stream: kiss_imu.eval.variants.lidar_only_entry). The chain is a prefix product of 4x4
matrices, computed as a parallel (Hillis-Steele) scan: log2(E) batched matrix products instead
of E sequential ones.

The start pose is identity position and the attitude from gravity that the pose graph's
initialisation gives (`kiss_imu.graph.initial_states` with the raw IMU), so the LiDAR-only
trajectory and the fused variants start in the same world frame and plot on top of each
other. That start attitude is the only use of the IMU; APE with the first pose aligned does
not depend on it (any start pose is mapped onto the ground truth's first pose).

With a LiDAR outage (edges withheld) there is no registration to chain inside the span:
each withheld edge is bridged at the constant velocity (body twist) of the last edge before
it that was not withheld, as KISS-ICP's own motion model predicts, and counted.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph import initial_states
from kiss_imu.imu import covered_span, preintegrate_stream

log = logging.getLogger(__name__)

__all__ = ["LidarOnlyResult", "chain_poses", "constant_velocity_bridge", "start_attitude", "lidar_only"]


@dataclass(frozen=True)
class LidarOnlyResult:
    t_ns: np.ndarray  # (N,) node times: the first edge's t_i, then every edge's t_j
    R: np.ndarray     # (N,3,3) IMU frame in world
    p: np.ndarray     # (N,3)
    edges_chained: int          # ICP edges composed as stored
    failed_edges_chained: int   # of those, edges with ok = False (backend estimate or its prediction)
    edges_bridged: int          # withheld edges replaced by the constant-velocity prediction
    edges_held_still: int       # withheld edges with no earlier edge to take a velocity from (identity)


def chain_poses(T: np.ndarray, T_start: np.ndarray | None = None) -> np.ndarray:
    """(E,4,4) consecutive relative poses -> (E+1,4,4) poses T_start T_01 ... T_{k-1,k}.

    Inclusive prefix product by doubling: after the step with offset d, P[k] holds the
    product of T[k-2d+1 .. k] (earlier factors on the left).
    """
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"chain_poses: relative poses have shape {T.shape}; expected (E,4,4)")
    if not np.isfinite(T).all():
        k = int(np.flatnonzero(~np.isfinite(T).reshape(len(T), -1).all(1))[0])
        raise InputError(f"chain_poses: edge {k} has a non-finite pose; expected every edge to keep a pose "
                         "(the icp stage stores a prediction for failed registrations)")
    P = T.copy()
    d = 1
    while d < len(P):
        P[d:] = P[:-d] @ P[d:]  # the right-hand side is evaluated before the assignment
        d *= 2
    out = np.empty((len(T) + 1, 4, 4))
    out[0] = np.eye(4)
    out[1:] = P
    if T_start is not None:
        out = np.asarray(T_start, dtype=np.float64) @ out
    # re-orthonormalise: products of rounded rotations drift (as kiss_imu.graph.init does)
    U, _, Vt = np.linalg.svd(out[:, :3, :3])
    out[:, :3, :3] = U @ Vt
    return out


def constant_velocity_bridge(T: np.ndarray, t_i_ns: np.ndarray, t_j_ns: np.ndarray,
                             withheld: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Replace withheld edges by the last earlier non-withheld edge's twist scaled to their duration.

    Returns (poses (E,4,4), edges bridged, edges held still: withheld with no earlier edge).
    """
    T = np.array(T, dtype=np.float64)
    w = np.asarray(withheld, bool)
    if not w.any():
        return T, 0, 0
    dt = (np.asarray(t_j_ns, np.int64) - np.asarray(t_i_ns, np.int64)) * 1e-9
    idx = np.arange(len(T))
    last = np.maximum.accumulate(np.where(~w, idx, -1))  # last non-withheld edge at or before k
    k = idx[w]
    src = last[w]
    still = src < 0
    if still.any():
        log.warning("lidar_only: %d withheld edge(s) have no earlier edge to take a velocity from; held still",
                    int(still.sum()))
    T[k[still]] = np.eye(4)
    kb, sb = k[~still], src[~still]
    if len(kb):
        xi = lie.se3_log(T[sb]) * (dt[kb] / dt[sb])[:, None]
        T[kb] = lie.se3_exp(xi)
    return T, int(len(kb)), int(still.sum())


def start_attitude(t_imu_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray, t_i_ns: np.ndarray,
                   t_j_ns: np.ndarray, T: np.ndarray, usable: np.ndarray, gravity: float = 9.81,
                   duration: float = 1.0, static_speed: float = 0.05, static_rate: float = 0.02,
                   integration: str = "midpoint") -> np.ndarray:
    """The pose graph's initial attitude R_w0 (kiss_imu.graph.initial_states) from these IMU samples.

    Static start: the mean specific force; otherwise the first `duration` seconds of ICP + IMU.
    The edges must lie inside the IMU stream, as the graphs' do (trim them with
    kiss_imu.imu.covered_span first, as kiss_imu.eval.variants.lidar_only_entry does).
    """
    t_i, t_j = np.asarray(t_i_ns, np.int64), np.asarray(t_j_ns, np.int64)
    span = covered_span(t_imu_ns, t_i, t_j, "lidar_only")
    if span != slice(0, len(t_i)):
        raise InputError(f"start_attitude: {span.start} edges at the start and {len(t_i) - span.stop} at the end lie "
                         "outside the IMU stream; expected the edges the graphs keep (kiss_imu.imu.covered_span)")
    pre = preintegrate_stream(t_imu_ns, gyro, acc, t_i, t_j, integration=integration, jacobians=False)
    init = initial_states(np.concatenate([t_i[:1], t_j]), T, np.asarray(usable, bool), pre, (0.0, 0.0, -gravity),
                          duration, static_speed, static_rate)
    return init.R[0]


def lidar_only(t_i_ns: np.ndarray, t_j_ns: np.ndarray, T: np.ndarray, ok: np.ndarray, R_start: np.ndarray,
               withheld: np.ndarray | None = None) -> LidarOnlyResult:
    """Chain every ICP edge from (R_start, origin); withheld edges bridged at constant velocity."""
    t_i, t_j = np.asarray(t_i_ns, np.int64), np.asarray(t_j_ns, np.int64)
    ok = np.asarray(ok, bool)
    T = np.asarray(T, dtype=np.float64)
    if len(t_i) == 0 or T.shape != (len(t_i), 4, 4) or ok.shape != t_i.shape or t_j.shape != t_i.shape:
        raise InputError(f"lidar_only: {len(t_i)} edges need (E,4,4) poses and (E,) ok, t_j; got {T.shape}, "
                         f"{ok.shape}, {t_j.shape}")
    if np.any(t_i[1:] != t_j[:-1]):
        k = int(np.flatnonzero(t_i[1:] != t_j[:-1])[0])
        raise InputError(f"lidar_only: edge {k + 1} starts at {t_i[k + 1]} ns but edge {k} ends at {t_j[k]} ns; "
                         "expected a chain of consecutive scans")
    w = np.zeros(len(t_i), bool) if withheld is None else np.asarray(withheld, bool)
    Tb, n_bridged, n_still = constant_velocity_bridge(T, t_i, t_j, w)
    T_start = np.eye(4)
    T_start[:3, :3] = R_start
    P = chain_poses(Tb, T_start)
    n_failed = int((~ok & ~w).sum())
    log.info("lidar_only: %d ICP edges chained (%d with ok = False), %d bridged at constant velocity",
             int((~w).sum()), n_failed, n_bridged)
    return LidarOnlyResult(np.concatenate([t_i[:1], t_j]), P[:, :3, :3], P[:, :3, 3].copy(), int((~w).sum()),
                           n_failed, n_bridged, n_still)
