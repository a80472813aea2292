"""Residuals and analytic Jacobians of the factors (docs/math.md, pose graph).

All vectorised over factors, float64 numpy. Jacobians are with respect to the node
tangent [d_phi, d_p, d_v, d_bg, d_ba] (see factors.py) cut to the graph's block size D
(9 or 15), so each factor gives (r, J_i, J_j) with J_* of shape (E, dim, D).

- Pose (ICP) between:  r = Log_SE3(Z^-1 T_i^-1 T_j)          [rot, trans]
    J_j = Jr^-1(r),  J_i = -Jr^-1(r) Ad(T_j^-1 T_i)  (pose columns; velocity columns zero)
  with scan errors n (graphs with scan-error factors): r + n_j - Ad(Z^-1) n_i, the first-order
  form of Log(Exp(n_j) Z^-1 Exp(-n_i) T_i^-1 T_j) (Z = P_i^-1 P_j, P = T Exp(n) the registered
  scan poses); its n columns are I and -Ad(Z^-1).
  with a persistent error d_j as well (drift graphs): its translation rows minus d_j, d columns -I.
- Scan error: n.
- Drift (Gauss-Markov): d_j - rho d_{j-1}; d itself at the first two nodes.
- IMU (eq. 6), [rot, vel, pos]:
    r_R = Log(dR^T R_i^T R_j)
    r_v = R_i^T (v_j - v_i - g dt) - dv
    r_p = R_i^T (p_j - p_i - v_i dt - g dt^2 / 2) - dp
  bias-aware: the deltas are first corrected for d_b = b_i - b_lin (Forster et al., TRO 2017):
    dR <- dR Exp(J_Rg d_bg),  dv <- dv + J_vg d_bg + J_va d_ba,  dp <- dp + J_pg d_bg + J_pa d_ba
    d r_R / d b_g = -Jr^-1(r_R) Exp(r_R)^T Jr(J_Rg d_bg) J_Rg;  d r_v / d b = -J_v;  d r_p / d b = -J_p
- Bias random walk: b_j - b_i.
- Prior: [Log_SE3(T0^-1 T) rot part, v - v0, trans part] (+ b - b0 on the biases).
"""

from __future__ import annotations

import numpy as np

from kiss_imu import lie

__all__ = ["pose_between", "pose_between_scan", "imu", "prior", "bias_walk", "bias_prior", "scan_error",
           "drift_walk", "corrected_deltas"]


def _T(R, p):
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, p, 1.0
    return T


def _inv(T):
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return _T(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def pose_between(Ri, pi, Rj, pj, Z, jacobians=True, D=9):
    Ti, Tj = _T(Ri, pi), _T(Rj, pj)
    E = _inv(Z) @ _inv(Ti) @ Tj
    r = lie.se3_log(E)
    if not jacobians:
        return r, None, None
    Jinv = lie.se3_jr_inv(r)
    Ji6 = -Jinv @ lie.se3_adjoint(_inv(Tj) @ Ti)
    n = r.shape[0]
    Ji, Jj = np.zeros((n, 6, D)), np.zeros((n, 6, D))
    Ji[:, :, :6], Jj[:, :, :6] = Ji6, Jinv
    return r, Ji, Jj


def pose_between_scan(Ri, pi, Rj, pj, ni, nj, Z, jacobians=True, D=21, scan=slice(15, 21), dj=None, drift=None):
    """The ICP residual with the scans' registration errors n_i, n_j (E,6): Jacobians over all D
    tangent columns, pose columns 0:6, scan columns `scan`; with dj (E,3) also minus the persistent
    translation error of the edge, columns `drift`."""
    r6, Ji6, Jj6 = pose_between(Ri, pi, Rj, pj, Z, jacobians, 6)
    AdZinv = lie.se3_adjoint(_inv(Z))
    r = r6 + nj - np.einsum("eab,eb->ea", AdZinv, ni)
    if dj is not None:
        r[:, 3:6] -= dj
    if not jacobians:
        return r, None, None
    n = r.shape[0]
    Ji, Jj = np.zeros((n, 6, D)), np.zeros((n, 6, D))
    Ji[:, :, :6], Jj[:, :, :6] = Ji6, Jj6
    Ji[:, :, scan], Jj[:, :, scan] = -AdZinv, np.eye(6)
    if dj is not None:
        Jj[:, 3:6, drift] = -np.eye(3)
    return r, Ji, Jj


def drift_walk(di, dj, rho, jacobians=True):
    """Residual d_j - rho d_i (E,3) of the persistent-error process; Jacobians over its 3 columns."""
    r = dj - rho * di
    if not jacobians:
        return r, None, None
    eye = np.broadcast_to(np.eye(3), (r.shape[0], 3, 3))
    return r, -rho * eye, eye.copy()


def scan_error(n, jacobians=True):
    """Residual n (E,6) of a scan-error factor; Jacobian over the scan columns only."""
    return n, (np.broadcast_to(np.eye(6), (n.shape[0], 6, 6)).copy() if jacobians else None)


def corrected_deltas(dR, dv, dp, J_bias, d_b):
    """The deltas at bias b_lin + d_b to first order; also Exp's argument J_Rg d_bg."""
    phi = np.einsum("eij,ej->ei", J_bias[:, 0:3, 0:3], d_b[:, :3])
    dRc = dR @ lie.so3_exp(phi)
    dvc = dv + np.einsum("eij,ej->ei", J_bias[:, 3:6], d_b)
    dpc = dp + np.einsum("eij,ej->ei", J_bias[:, 6:9], d_b)
    return dRc, dvc, dpc, phi


def imu(Ri, pi, vi, Rj, pj, vj, dR, dv, dp, dt, g, jacobians=True, bi=None, J_bias=None, b_lin=None, D=9):
    """IMU residual [r_R, r_v, r_p]; bias-aware when J_bias is given (bi: node i's biases (E,6))."""
    bias_aware = J_bias is not None
    if bias_aware:
        dR, dv, dp, phi_b = corrected_deltas(dR, dv, dp, J_bias, bi - b_lin)
    Rit = np.swapaxes(Ri, -1, -2)
    dtc = dt[:, None]
    dvw = vj - vi - g * dtc
    dpw = pj - pi - vi * dtc - 0.5 * g * dtc * dtc
    a = np.einsum("nij,nj->ni", Rit, dvw)
    b = np.einsum("nij,nj->ni", Rit, dpw)
    RitRj = Rit @ Rj
    ER = np.swapaxes(dR, -1, -2) @ RitRj  # Exp(r_R)
    rR = lie.so3_log(ER)
    r = np.concatenate([rR, a - dv, b - dp], axis=1)
    if not jacobians:
        return r, None, None
    n = r.shape[0]
    Jr_inv = lie.so3_jr_inv(rR)
    Ji, Jj = np.zeros((n, 9, D)), np.zeros((n, 9, D))
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    # rows: r_R 0:3, r_v 3:6, r_p 6:9; columns: d_phi 0:3, d_p 3:6, d_v 6:9
    Ji[:, 0:3, 0:3] = -Jr_inv @ np.swapaxes(RitRj, -1, -2)
    Jj[:, 0:3, 0:3] = Jr_inv
    Ji[:, 3:6, 0:3] = lie.hat(a)
    Ji[:, 3:6, 6:9] = -Rit
    Jj[:, 3:6, 6:9] = Rit
    Ji[:, 6:9, 0:3] = lie.hat(b)
    Ji[:, 6:9, 3:6] = -eye
    Ji[:, 6:9, 6:9] = -Rit * dtc[:, :, None]
    Jj[:, 6:9, 3:6] = RitRj
    if bias_aware:
        if D < 15:
            raise ValueError("a bias-aware IMU factor needs the 15-dim node tangent")
        JRg = J_bias[:, 0:3, 0:3]
        Ji[:, 0:3, 9:12] = -Jr_inv @ np.swapaxes(ER, 1, 2) @ (lie.so3_jr(phi_b) @ JRg)
        Ji[:, 3:6, 9:15] = -J_bias[:, 3:6]
        Ji[:, 6:9, 9:15] = -J_bias[:, 6:9]
    return r, Ji, Jj


def bias_walk(bi, bj, jacobians=True, D=15):
    r = bj - bi
    if not jacobians:
        return r, None, None
    n = r.shape[0]
    Ji, Jj = np.zeros((n, 6, D)), np.zeros((n, 6, D))
    Ji[:, :, 9:15] = -np.eye(6)
    Jj[:, :, 9:15] = np.eye(6)
    return r, Ji, Jj


def bias_prior(b, b0, jacobians=True, D=15):
    r = b - b0
    if not jacobians:
        return r, None
    J = np.zeros((r.shape[0], 6, D))
    J[:, :, 9:15] = np.eye(6)
    return r, J


def prior(R, p, v, R0, p0, v0, jacobians=True, D=9):
    r6 = lie.se3_log(_inv(_T(R0, p0)) @ _T(R, p))
    r = np.concatenate([r6[:, :3], v - v0, r6[:, 3:]], axis=1)
    if not jacobians:
        return r, None
    J6 = lie.se3_jr_inv(r6)
    n = r.shape[0]
    J = np.zeros((n, 9, D))
    J[:, 0:3, 0:6] = J6[:, 0:3]
    J[:, 6:9, 0:6] = J6[:, 3:6]
    J[:, 3:6, 6:9] = np.eye(3)
    return r, J
