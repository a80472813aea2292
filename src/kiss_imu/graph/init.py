"""Initial node states for the pose graph.

Attitude from gravity. A static start (leading edges where ICP sees no motion) gives
g_0 = -mean specific force. Otherwise, over the first ``duration`` seconds, the ICP chain (rotations
R_0k, positions p_0k in the first node's frame, velocities by finite differences)
and the preintegrated IMU velocity deltas give gravity in the first frame,

    g_0 = [(v_n - v_0) - sum_k R_0k dv_k] / sum_k dt_k,

exact but for the finite-difference velocities, whose error is first order in the scan
period (0.4 mrad of tilt at 10 Hz on noise-free data); ICP noise enters through them too. R_0 is the smallest rotation taking g_0 onto g_W (yaw = 0).
Later nodes chain the ICP poses; an edge without a usable ICP pose is bridged with the
IMU (eq. 4). Velocities are central differences of the chained positions.
"""

from __future__ import annotations

import logging

import numpy as np

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph.factors import States

log = logging.getLogger(__name__)

__all__ = ["initial_states", "align_vectors", "finite_difference_velocity", "static_edges", "static_gyro_bias"]


def static_edges(icp_T, icp_ok, dt, static_speed: float = 0.05, static_rate: float = 0.02) -> int:
    """How many leading edges ICP sees as still (translation below static_speed * dt, rotation
    below static_rate * dt): the static start."""
    icp_T, ok, dt = np.asarray(icp_T, float), np.asarray(icp_ok, bool), np.asarray(dt, float)
    still = ok & (np.linalg.norm(icp_T[:, :3, 3], axis=1) < static_speed * dt) \
        & (np.linalg.norm(lie.so3_log(icp_T[:, :3, :3]), axis=1) < static_rate * dt)
    return int(np.argmin(still)) if not still.all() else len(still)


def static_gyro_bias(pre, n_still: int) -> np.ndarray:
    """The gyro bias over a static start: the mean rate its preintegrated rotations show."""
    if n_still < 1:
        return np.zeros(3)
    return lie.so3_log(np.asarray(pre.dR[:n_still])).sum(0) / float(np.sum(pre.dt_total[:n_still]))


def align_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation R with R a/|a| = b/|b|."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    c, d = np.cross(a, b), float(a @ b)
    if d < -1 + 1e-12:  # opposite: half turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
    return np.eye(3) + K + K @ K / (1 + d)


def finite_difference_velocity(t_s: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Velocities at the nodes: central differences inside, one-sided at the ends."""
    if len(t_s) < 2:
        return np.zeros_like(p)
    return np.gradient(p, t_s, axis=0, edge_order=1)


def initial_states(t_ns, icp_T, icp_ok, pre, gravity=(0.0, 0.0, -9.81), duration: float = 1.0,
                   static_speed: float = 0.05, static_rate: float = 0.02) -> States:
    """States at N nodes from N-1 consecutive edges; biases zero but the gyro's over a static start.

    icp_T: (N-1,4,4) relative poses (node k+1 in node k); icp_ok: (N-1,) bool usable;
    pre: preintegrated IMU over each edge (numpy ``Preintegrated``: dR, dv, dp, dt_total).
    Leading edges whose ICP motion is below static_speed (m/s) and static_rate (rad/s)
    count as the static start.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    n = t.size
    icp_T, ok = np.asarray(icp_T, float), np.asarray(icp_ok, bool)
    if icp_T.shape != (n - 1, 4, 4) or ok.shape != (n - 1,) or len(pre.dt_total) != n - 1:
        raise InputError(f"initial_states: {n} nodes need {n - 1} edges; got ICP {icp_T.shape}, "
                         f"ok {ok.shape}, IMU {len(pre.dt_total)}")
    ts = (t - t[0]) * 1e-9
    g = np.asarray(gravity, float)
    dtk = np.asarray(pre.dt_total, float)
    # Gravity window: the first edges up to `duration` seconds (at least one).
    m = max(1, int(np.searchsorted(np.cumsum(dtk), duration, side="left")) + 1)
    m = min(m, n - 1)
    # A static start (ICP sees no motion) gives gravity from the mean specific force alone,
    # free of the ICP noise that finite-difference velocities would bring in.
    n_still = static_edges(icp_T, ok, dtk, static_speed, static_rate)
    if n_still >= 1:
        m = min(m, n_still)
        g0 = -np.asarray(pre.dv[:m]).sum(0) / dtk[:m].sum()
        how = "static start"
    elif ok[:m].all() and m >= 2:
        R0k, p0k = _chain(icp_T[:m], ok[:m], pre, g_frame=None)
        v0k = finite_difference_velocity(ts[: m + 1], p0k)
        dv_w = np.einsum("kij,kj->i", R0k[:m], pre.dv[:m])
        g0 = ((v0k[m] - v0k[0]) - dv_w) / dtk[:m].sum()
        how = "ICP + IMU"
    else:
        g0 = -np.asarray(pre.dv[:m]).sum(0) / dtk[:m].sum()
        how = "no ICP at the start: assumed static"
    ratio = np.linalg.norm(g0) / np.linalg.norm(g)
    log.info("initial attitude from gravity (%s, %.2f s): |g| estimated %.3f m/s^2 (%.1f%% of nominal)",
             how, dtk[:m].sum(), np.linalg.norm(g0), 100 * ratio)
    if not 0.8 < ratio < 1.2:
        log.warning("initial gravity estimate %.3f m/s^2 is far from %.3f: attitude may be poor",
                    np.linalg.norm(g0), np.linalg.norm(g))
    R_w0 = align_vectors(g0, g)
    R, p = _chain(icp_T, ok, pre, g_frame=g, R_start=R_w0)
    v = finite_difference_velocity(ts, p)
    bg = np.broadcast_to(static_gyro_bias(pre, n_still), (n, 3)).copy()
    return States(R, p, v, bg)


def _chain(T, ok, pre, g_frame, R_start=None):
    """Chain ICP edges (IMU for edges without ICP, needing g_frame) from R_start at the origin."""
    n = len(T) + 1
    R = np.empty((n, 3, 3))
    p = np.zeros((n, 3))
    R[0] = np.eye(3) if R_start is None else R_start
    v_prev = np.zeros(3)
    for k in range(n - 1):
        if ok[k]:
            R[k + 1] = R[k] @ T[k, :3, :3]
            p[k + 1] = p[k] + R[k] @ T[k, :3, 3]
        else:
            if g_frame is None:
                raise InputError("initial_states: an edge without ICP inside the gravity window")
            h = pre.dt_total[k]
            if k > 0:
                v_prev = (p[k] - p[k - 1]) / pre.dt_total[k - 1]
            R[k + 1] = R[k] @ pre.dR[k]
            p[k + 1] = p[k] + v_prev * h + 0.5 * g_frame * h * h + R[k] @ pre.dp[k]
    # re-orthonormalise: thousands of float products drift
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt, p
