"""IMU dead reckoning from a given start state, batched over many intervals.

An independent integrator (numpy, float64, step by step) used as a test oracle for the
method's preintegration that the metrics use. World-frame Euler
steps with gravity removed using the rotation at the start of each step:

    R_{k+1} = R_k Exp(w_k dt),  v_{k+1} = v_k + (R_k a_k + g) dt,
    p_{k+1} = p_k + v_k dt + (R_k a_k + g) dt^2 / 2,

which is the paper's eq. 3 followed by eq. 4 written step by step.
"""

from __future__ import annotations

import numpy as np


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a batch of rotation vectors (..., 3) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=np.float64)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = np.zeros(phi.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -phi[..., 2], phi[..., 1]
    K[..., 1, 0], K[..., 1, 2] = phi[..., 2], -phi[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -phi[..., 1], phi[..., 0]
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    # Taylor terms below 1e-8 rad avoid 0/0; error O(theta^2) there, far below float64 noise.
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def dead_reckon(t_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray, start: np.ndarray, end: np.ndarray,
                R0: np.ndarray, v0: np.ndarray, p0: np.ndarray, gravity: np.ndarray, midpoint: bool = False,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate IMU samples start[m]..end[m]-1 of each interval m from (R0, v0, p0)[m].

    Step k uses measurement k over [t_k, t_{k+1}], so interval m ends at sample end[m].
    midpoint: step k uses the mean of samples k and k+1 instead, and the specific force is
    rotated by the attitude half way through the step, R_k Exp(w dt / 2).
    Returns (R, v, p) at t[end[m]], shapes (M, 3, 3), (M, 3), (M, 3).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    start = np.asarray(start, dtype=np.int64)
    end = np.asarray(end, dtype=np.int64)
    if np.any(end <= start) or np.any(end >= len(t) + 1) or np.any(start < 0):
        raise ValueError("dead_reckon: expected 0 <= start < end <= len(t) - 1 for every interval")
    R = np.array(R0, dtype=np.float64, copy=True)
    v = np.array(v0, dtype=np.float64, copy=True)
    p = np.array(p0, dtype=np.float64, copy=True)
    g = np.asarray(gravity, dtype=np.float64)
    dt_all = np.diff(t).astype(np.float64) * 1e-9
    for j in range(int((end - start).max()) if len(start) else 0):
        active = np.nonzero(start + j < end)[0]
        k = start[active] + j
        dt = dt_all[k][:, None]
        w, a = (0.5 * (gyro[k] + gyro[k + 1]), 0.5 * (acc[k] + acc[k + 1])) if midpoint else (gyro[k], acc[k])
        Rk = R[active]
        Ra = Rk @ so3_exp(0.5 * w * dt) if midpoint else Rk
        a_w = np.einsum("mij,mj->mi", Ra, a) + g
        p[active] = p[active] + v[active] * dt + 0.5 * a_w * dt**2
        v[active] = v[active] + a_w * dt
        R[active] = Rk @ so3_exp(w * dt)
    return R, v, p
