"""IMU preintegration between scan times (paper eq. 3) and world propagation (eq. 4).

Steps come from ``cut_intervals``. Per step, with R = dR_{i,k} at the START of the step
and R_a the rotation applied to the specific force:

    dp += dv dt + R_a a dt^2 / 2;   dv += R_a a dt;   dR = dR Exp(w dt)

Zero-order hold (eq. 3 as printed): each sample held over its span, R_a = R. Midpoint
(``integration="midpoint"``, the default of the stages): measurements interpolated at the
step's midpoint (``Intervals.gather(..., interpolate=True)``) and R_a = R Exp(w dt / 2);
second order, measured in benchmarks/bench_integration.py. Either keeps a static or purely
rotating IMU at zero velocity exactly.
A bias estimate b (per interval) is subtracted from the measurements first; the first-order
Jacobians of the deltas with respect to it (``J_bias``, 9x6 [rot, vel, pos] x [b_g, b_a]) let
the graph correct the deltas for a bias change without integrating again (Forster et al., TRO 2017).
Gravity never enters the preintegrated deltas; ``propagate`` adds it in the world
frame in closed form (eq. 4), so no per-step rotation of gravity can go wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.imu.covariance import density_to_variance, step_matrices
from kiss_imu.imu.intervals import cut_intervals

__all__ = ["Preintegrated", "preintegrate", "preintegrate_stream", "propagate", "GRAVITY", "INTEGRATIONS"]

GRAVITY = (0.0, 0.0, -9.81)
INTEGRATIONS = ("midpoint", "zoh")


@dataclass
class Preintegrated:
    """Preintegrated deltas of B intervals; ``cov`` is 9x9 in [rot, vel, pos] order."""

    dR: torch.Tensor        # (B,3,3)
    dv: torch.Tensor        # (B,3)
    dp: torch.Tensor        # (B,3)
    dt_total: torch.Tensor  # (B,)
    cov: torch.Tensor | None = None  # (B,9,9)
    J_bias: torch.Tensor | None = None  # (B,9,6) d[dR, dv, dp]/d[b_g, b_a] at b_lin
    b_lin: torch.Tensor | None = None  # (B,6) the bias [b_g, b_a] the deltas were integrated with

    def numpy(self) -> "Preintegrated":
        """A detached copy holding numpy arrays (for the solver)."""
        f = lambda x: None if x is None else (x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x))
        return Preintegrated(f(self.dR), f(self.dv), f(self.dp), f(self.dt_total), f(self.cov),
                             f(self.J_bias), f(self.b_lin))

    def __len__(self) -> int:
        return int(self.dR.shape[0])


def _t(x, name: str) -> torch.Tensor:
    if x is None:
        return None
    t = torch.as_tensor(x)
    if t.dtype != torch.float64 and t.dtype != torch.bool:
        t = t.to(torch.float64)
    return t


def preintegrate(gyro, acc, dt, mask, gyro_var=None, acc_var=None, cov0=None, *, bias=None,
                 jacobians: bool = False, integration: str = "zoh") -> Preintegrated:
    """Preintegrate B padded intervals of K steps (torch float64, differentiable).

    gyro, acc: (B,K,3) step measurements; dt: (B,K) seconds; mask: (B,K) bool.
    gyro_var, acc_var: (B,K,3) DISCRETE per-step variances (see
    ``density_to_variance``); the covariance is computed when either is given.
    cov0: optional (B,9,9) or (9,9) initial covariance.
    bias: optional (B,6) or (6,) [b_g, b_a] subtracted first (kept as ``b_lin``);
    jacobians: also the bias Jacobians ``J_bias``; integration: "zoh" or "midpoint" (the
    rotation applied to the specific force; interpolate the measurements to match).
    Called with numpy measurements (the solver and evaluation paths) it runs on one torch
    thread, as `lie`'s numpy entry points do (8x faster on this 2-core machine).
    """
    if integration not in INTEGRATIONS:
        raise InputError(f"preintegrate: integration = {integration!r}; expected one of {list(INTEGRATIONS)}")
    args = (gyro, acc, dt, mask, gyro_var, acc_var, cov0, bias, jacobians, integration == "midpoint")
    if any(isinstance(a, np.ndarray) for a in (gyro, acc, dt, mask)):
        with lie.torch_threads(1):
            return _preintegrate(*args)
    return _preintegrate(*args)


def _preintegrate(gyro, acc, dt, mask, gyro_var, acc_var, cov0, bias, jacobians, midpoint) -> Preintegrated:
    gyro, acc, dt = _t(gyro, "gyro"), _t(acc, "acc"), _t(dt, "dt")
    mask = torch.as_tensor(mask, dtype=torch.bool)
    if gyro.dim() != 3 or gyro.shape[-1] != 3 or acc.shape != gyro.shape:
        raise InputError(f"preintegrate: gyro {tuple(gyro.shape)} / acc {tuple(acc.shape)}; expected (B,K,3) both")
    B, K, _ = gyro.shape
    if dt.shape != (B, K) or mask.shape != (B, K):
        raise InputError(f"preintegrate: dt {tuple(dt.shape)} / mask {tuple(mask.shape)}; expected ({B},{K})")
    if bool((dt[mask] < 0).any()):
        raise InputError("preintegrate: negative dt in a valid step; expected dt >= 0 seconds")
    dt = torch.where(mask, dt, torch.zeros_like(dt))
    b_lin = None
    if bias is not None:
        b_lin = _t(bias, "bias").expand(B, 6) if _t(bias, "bias").dim() == 1 else _t(bias, "bias")
        if b_lin.shape != (B, 6):
            raise InputError(f"preintegrate: bias has shape {tuple(b_lin.shape)}; expected (6,) or ({B}, 6)")
        gyro = gyro - b_lin[:, None, :3]
        acc = acc - b_lin[:, None, 3:]
    want_cov = gyro_var is not None or acc_var is not None or cov0 is not None
    zeros3 = torch.zeros_like(gyro)
    gvar = torch.where(mask[..., None], _t(gyro_var, "gyro_var"), zeros3) if gyro_var is not None else zeros3
    avar = torch.where(mask[..., None], _t(acc_var, "acc_var"), zeros3) if acc_var is not None else zeros3
    for name, v in (("gyro_var", gvar), ("acc_var", avar)):
        if v.shape != gyro.shape:
            raise InputError(f"preintegrate: {name} has shape {tuple(v.shape)}; expected {(B, K, 3)}")
    cov = None
    if want_cov:
        cov = torch.zeros(B, 9, 9, dtype=torch.float64)
        if cov0 is not None:
            cov = cov + _t(cov0, "cov0")
    J = torch.zeros(B, 9, 6, dtype=torch.float64) if jacobians else None
    if K == 0:
        eye = torch.eye(3, dtype=torch.float64).expand(B, 3, 3).clone()
        return Preintegrated(eye, torch.zeros(B, 3, dtype=torch.float64), torch.zeros(B, 3, dtype=torch.float64),
                             dt.sum(1), cov, J, b_lin)
    # All K steps at once instead of a Python loop over them (10 s at 400 Hz is 4000 steps):
    # step rotations, their prefix products by a parallel scan, then sums.
    h = dt[..., None]
    E = lie.so3_exp(gyro * h)                                  # (B,K,3,3) Exp(w dt)
    P = _prefix_products(E)                                    # dR at each step's end
    eye = torch.eye(3, dtype=torch.float64).expand(B, 1, 3, 3)
    R_start = torch.cat([eye, P[:, :-1]], 1)                   # dR at each step's start
    R_acc = R_start @ lie.so3_exp(0.5 * gyro * h) if midpoint else R_start
    Ra = (R_acc @ acc[..., None])[..., 0]                      # (B,K,3)
    dv_steps = Ra * h
    v_start = torch.cumsum(dv_steps, 1) - dv_steps             # dv at each step's start
    v = dv_steps.sum(1)
    p = (v_start * h + 0.5 * Ra * h * h).sum(1)
    if cov is not None or J is not None:
        A, Bw, Ba = step_matrices(R_start.reshape(-1, 3, 3), gyro.reshape(-1, 3), acc.reshape(-1, 3), dt.reshape(-1),
                                  midpoint)
        A = A.reshape(B, K, 9, 9)
        if cov is not None:
            Q = ((Bw * gvar.reshape(-1, 1, 3)) @ Bw.transpose(-1, -2)
                 + (Ba * avar.reshape(-1, 1, 3)) @ Ba.transpose(-1, -2))
            A_all, Q_all = _compose_affine(A, Q.reshape(B, K, 9, 9))
            cov = A_all @ cov @ A_all.transpose(-1, -2) + Q_all
        if J is not None:
            J = _compose_linear(A, -torch.cat([Bw, Ba], -1).reshape(B, K, 9, 6))
    return Preintegrated(P[:, -1], v, p, dt.sum(1), cov, J, b_lin)


def _prefix_products(E: torch.Tensor) -> torch.Tensor:
    """Inclusive prefix products E_0 E_1 ... E_k along dim 1 (Hillis-Steele scan, log2 K matmuls)."""
    P, off, K = E, 1, E.shape[1]
    while off < K:
        P = torch.cat([P[:, :off], P[:, :-off] @ P[:, off:]], 1)
        off *= 2
    return P


def _merge_pairs(A: torch.Tensor, X: torch.Tensor, merge):
    """Steps (A_k, X_k), k = 0..K-1 in order, merged pairwise into one (log2 K rounds); an odd
    count is padded with an identity step (A = I, X = 0). merge(A1, X1, A2, X2) -> (A, X) must
    be associative."""
    while A.shape[1] > 1:
        if A.shape[1] % 2:
            eye = torch.eye(A.shape[-1], dtype=A.dtype).expand(A.shape[0], 1, *A.shape[2:])
            A = torch.cat([A, eye], 1)
            X = torch.cat([X, torch.zeros_like(X[:, :1])], 1)
        A, X = merge(A[:, 0::2], X[:, 0::2], A[:, 1::2], X[:, 1::2])
    return A[:, 0], X[:, 0]


def _compose_affine(A: torch.Tensor, Q: torch.Tensor):
    """The covariance steps S -> A_k S A_k^T + Q_k (k = 0..K-1, in order) as one map (A, Q):
    (A1, Q1) then (A2, Q2) is (A2 A1, A2 Q1 A2^T + Q2)."""
    return _merge_pairs(A, Q, lambda A1, Q1, A2, Q2: (A2 @ A1, A2 @ Q1 @ A2.transpose(-1, -2) + Q2))


def _compose_linear(A: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
    """x_K of x_{k+1} = A_k x_k + C_k from x_0 = 0: (A1, C1) then (A2, C2) is (A2 A1, A2 C1 + C2)."""
    return _merge_pairs(A, C, lambda A1, C1, A2, C2: (A2 @ A1, A2 @ C1 + C2))[1]


def preintegrate_stream(t_imu_ns, gyro, acc, t_start_ns, t_end_ns, *, eta=None, bias=None,
                        integration: str = "midpoint", jacobians: bool = True, chunk: int = 512) -> Preintegrated:
    """Cut an IMU stream (N samples) at [t_start, t_end] and preintegrate every interval, numpy out.

    eta: noise densities [gyro (3), acc (3)] in unit^2 s, per sample (N, 6) (a network's) or one
    (6,) for the whole stream (a datasheet's sigma^2); the covariance is computed when given.
    bias: (E, 6) or (6,) subtracted per interval. Intervals are processed `chunk` at a time, so
    memory stays flat in the recording's length (all at once: about 0.2 MB per interval).
    """
    iv = cut_intervals(t_imu_ns, t_start_ns, t_end_ns)
    gyro, acc = np.asarray(gyro, np.float64), np.asarray(acc, np.float64)
    interp = integration == "midpoint"
    n = len(iv.dt)
    b = None if bias is None else np.broadcast_to(np.asarray(bias, np.float64), (n, 6)).copy()
    eta_arr = None if eta is None else np.asarray(eta, np.float64)
    parts = []
    for s in range(0, n, chunk):
        c = iv.select(slice(s, min(s + chunk, n)))
        g, a = c.gather(gyro, interp), c.gather(acc, interp)
        gv = av = None
        if eta_arr is not None:
            e = np.broadcast_to(eta_arr, c.dt.shape + (6,)) if eta_arr.ndim == 1 else c.gather(eta_arr)
            var = density_to_variance(torch.from_numpy(np.ascontiguousarray(e)), torch.from_numpy(c.dt)).numpy()
            gv, av = var[..., :3], var[..., 3:]
        with torch.no_grad():
            parts.append(preintegrate(g, a, c.dt, c.mask, gv, av, bias=None if b is None else b[s:s + chunk],
                                      jacobians=jacobians, integration=integration).numpy())
    cat = lambda name: None if getattr(parts[0], name) is None else np.concatenate([getattr(q, name) for q in parts])
    return Preintegrated(*(cat(k) for k in ("dR", "dv", "dp", "dt_total", "cov", "J_bias", "b_lin")))


def propagate(R_i, v_i, p_i, pre: Preintegrated, g=GRAVITY):
    """World states at t_j from those at t_i (paper eq. 4); returns (R_j, v_j, p_j)."""
    R_i, v_i, p_i = _t(R_i, "R_i"), _t(v_i, "v_i"), _t(p_i, "p_i")
    dR, dv, dp, T = (_t(x, n) for x, n in ((pre.dR, "dR"), (pre.dv, "dv"), (pre.dp, "dp"), (pre.dt_total, "dt")))
    g = torch.as_tensor(g, dtype=torch.float64)
    T = T[..., None]
    R_j = R_i @ dR
    v_j = v_i + g * T + (R_i @ dv[..., None])[..., 0]
    p_j = p_i + v_i * T + 0.5 * g * T * T + (R_i @ dp[..., None])[..., 0]
    return R_j, v_j, p_j
