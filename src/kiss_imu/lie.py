"""SO(3) and SE(3) helpers: the one place for rotation math.

Every function takes torch tensors (float64, any leading batch shape, differentiable:
small-angle branches use Taylor series so gradients stay finite at zero) and also
accepts numpy arrays, in which case it returns numpy arrays.

Conventions (see docs/math.md):
- Quaternions are ``(qx, qy, qz, qw)`` (ROS / scipy order), unit norm.
- SE(3) tangent vectors are ``[rot, trans]`` (the order of the ICP information
  matrices and of gtsam's Pose3).
- ``Exp``/``Log`` are the group exponential and logarithm; ``Jr`` is the right Jacobian
  (``Exp(phi + d) ~= Exp(phi) Exp(Jr(phi) d)``), ``Jr_inv`` its inverse
  (``Log(Exp(phi) Exp(d)) ~= phi + Jr_inv(phi) d``).
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
import torch

__all__ = [
    "hat", "vee", "exp_coefficients", "so3_exp", "so3_log", "so3_jr", "so3_jr_inv",
    "se3_exp", "se3_log", "se3_jr_inv", "se3_adjoint", "se3_inverse",
    "make_se3", "quat_to_matrix", "matrix_to_quat", "normalize_rotation", "torch_threads",
]

# Below this squared angle the closed forms lose digits; their Taylor series are exact
# to double precision there (next term ~ theta^6 < 1e-18).
_SMALL2 = 1e-6


@contextlib.contextmanager
def torch_threads(n: int = 1):
    """Run torch with n intra-op threads inside the block (restored after).

    On a loaded 2-core machine torch's threaded elementwise kernels were measured 600x
    slower than single-threaded ones on 30k-element arrays (15 ms vs 0.025 ms per sin),
    so the numpy entry points and the solver run single-threaded.
    """
    old = torch.get_num_threads()
    if old != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if old != n:
            torch.set_num_threads(old)


def _numpy_friendly(fn):
    """Let a torch function take numpy arrays (and then return numpy arrays, computed on one thread)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if any(isinstance(a, np.ndarray) for a in args):
            targs = [torch.from_numpy(np.array(a, dtype=np.float64)) if isinstance(a, np.ndarray) else a
                     for a in args]
            with torch_threads(1):
                out = fn(*targs, **kwargs)
            if isinstance(out, tuple):
                return tuple(o.detach().numpy() for o in out)
            return out.detach().numpy()
        return fn(*args, **kwargs)

    return wrapper


def _eye(like: torch.Tensor, n: int = 3) -> torch.Tensor:
    return torch.eye(n, dtype=like.dtype, device=like.device).expand(*like.shape[:-1], n, n)


@_numpy_friendly
def hat(w: torch.Tensor) -> torch.Tensor:
    """(...,3) -> (...,3,3) skew-symmetric matrix, hat(w) @ x = w x x."""
    z = torch.zeros_like(w[..., 0])
    x, y, zz = w[..., 0], w[..., 1], w[..., 2]
    return torch.stack([torch.stack([z, -zz, y], -1),
                        torch.stack([zz, z, -x], -1),
                        torch.stack([-y, x, z], -1)], -2)


@_numpy_friendly
def vee(m: torch.Tensor) -> torch.Tensor:
    """(...,3,3) -> (...,3): the inverse of hat (uses the antisymmetric part)."""
    return 0.5 * torch.stack([m[..., 2, 1] - m[..., 1, 2],
                              m[..., 0, 2] - m[..., 2, 0],
                              m[..., 1, 0] - m[..., 0, 1]], -1)


def _coeffs(phi: torch.Tensor):
    """Series-safe sin(t)/t, (1-cos t)/t^2, (t-sin t)/t^3 and the Jr_inv coefficient."""
    t2 = (phi * phi).sum(-1)
    small = t2 < _SMALL2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    s, c = torch.sin(t), torch.cos(t)
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, s / t)
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - c) / t2s)
    cc = torch.where(small, 1.0 / 6 - t2 / 120 + t2 * t2 / 5040, (t - s) / (t2s * t))
    # 1/t^2 - (1 + cos t) / (2 t sin t); sin t = 0 only at t = k pi (outside Log's range).
    d = torch.where(small, 1.0 / 12 + t2 / 720 + t2 * t2 / 30240,
                    1 / t2s - (1 + c) / (2 * t * torch.where(small, torch.ones_like(s), s)))
    return a, b, cc, d


@_numpy_friendly
def exp_coefficients(phi: torch.Tensor):
    """sin(t)/t, (1 - cos t)/t^2, (t - sin t)/t^3 of t = |phi| (...,3), series-safe at 0:
    Exp(phi) = I + a K + b K^2 and its left Jacobian I + b K + c K^2, K = hat(phi)."""
    a, b, c, _ = _coeffs(phi)
    return a, b, c


@_numpy_friendly
def so3_exp(phi: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (...,3) rotation vector -> (...,3,3)."""
    a, b, _, _ = _coeffs(phi)
    k = hat(phi)
    return _eye(phi) + a[..., None, None] * k + b[..., None, None] * (k @ k)


@_numpy_friendly
def so3_log(R: torch.Tensor) -> torch.Tensor:
    """(...,3,3) -> (...,3) rotation vector with angle in [0, pi]; robust near 0 and pi."""
    w = vee(R)  # = sin(theta) n
    s = torch.linalg.norm(w, dim=-1)
    c = 0.5 * (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1)
    theta = torch.atan2(s, c)
    small = s < 1e-7
    # theta / sin(theta) with its series near 0 (c > 0 there).
    ratio = torch.where(small, 1 + theta * theta / 6 + 7 * theta ** 4 / 360,
                        theta / torch.where(small, torch.ones_like(s), s))
    phi = ratio[..., None] * w
    # Near pi sin(theta) -> 0 and w loses the axis: take it from the symmetric part,
    # (R + R^T)/2 - c I = (1 - c) n n^T, using its largest column. From s < 1e-3 on: the
    # antisymmetric part alone leaves Exp(Log R) 1e-9 off at pi - 1e-7 (1e-15 this way).
    near_pi = (s < 1e-3) & (c < 0)
    if bool(near_pi.any()):
        sym = 0.5 * (R + R.transpose(-1, -2)) - c[..., None, None] * torch.eye(3, dtype=R.dtype, device=R.device)
        diag = sym.diagonal(dim1=-2, dim2=-1)
        k = diag.argmax(-1)
        col = torch.gather(sym, -1, k[..., None, None].expand(*sym.shape[:-1], 1))[..., 0]
        n = col / torch.linalg.norm(col, dim=-1, keepdim=True).clamp_min(1e-300)
        sign = torch.where((n * w).sum(-1) < 0, -torch.ones_like(s), torch.ones_like(s))
        phi = torch.where(near_pi[..., None], (sign * theta)[..., None] * n, phi)
    return phi


@_numpy_friendly
def so3_jr(phi: torch.Tensor) -> torch.Tensor:
    """Right Jacobian of SO(3): I - (1-cos)/t^2 K + (t-sin)/t^3 K^2."""
    _, b, cc, _ = _coeffs(phi)
    k = hat(phi)
    return _eye(phi) - b[..., None, None] * k + cc[..., None, None] * (k @ k)


@_numpy_friendly
def so3_jr_inv(phi: torch.Tensor) -> torch.Tensor:
    """Inverse right Jacobian of SO(3): I + K/2 + (1/t^2 - (1+cos)/(2 t sin)) K^2."""
    _, _, _, d = _coeffs(phi)
    k = hat(phi)
    return _eye(phi) + 0.5 * k + d[..., None, None] * (k @ k)


@_numpy_friendly
def make_se3(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(...,3,3), (...,3) -> (...,4,4) homogeneous transform."""
    top = torch.cat([R, t[..., None]], -1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom = bottom + torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=R.dtype, device=R.device)
    return torch.cat([top, bottom], -2)


@_numpy_friendly
def se3_inverse(T: torch.Tensor) -> torch.Tensor:
    Rt = T[..., :3, :3].transpose(-1, -2)
    return make_se3(Rt, -(Rt @ T[..., :3, 3:])[..., 0])


@_numpy_friendly
def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """(...,6) [rot, trans] -> (...,4,4); t = V(phi) rho with V the left Jacobian."""
    phi, rho = xi[..., :3], xi[..., 3:]
    a, b, cc, _ = _coeffs(phi)
    k = hat(phi)
    kk = k @ k
    eye = _eye(phi)
    R = eye + a[..., None, None] * k + b[..., None, None] * kk
    V = eye + b[..., None, None] * k + cc[..., None, None] * kk
    return make_se3(R, (V @ rho[..., None])[..., 0])


@_numpy_friendly
def se3_log(T: torch.Tensor) -> torch.Tensor:
    """(...,4,4) -> (...,6) [rot, trans]; rho = V(phi)^-1 t."""
    phi = so3_log(T[..., :3, :3])
    _, _, _, d = _coeffs(phi)
    k = hat(phi)
    Vinv = _eye(phi) - 0.5 * k + d[..., None, None] * (k @ k)
    rho = (Vinv @ T[..., :3, 3:])[..., 0]
    return torch.cat([phi, rho], -1)


@_numpy_friendly
def se3_adjoint(T: torch.Tensor) -> torch.Tensor:
    """Adjoint in [rot, trans] order: T Exp(xi) T^-1 = Exp(Ad(T) xi); [[R, 0], [t^ R, R]]."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    z = torch.zeros_like(R)
    return torch.cat([torch.cat([R, z], -1), torch.cat([hat(t) @ R, R], -1)], -2)


@_numpy_friendly
def se3_jr_inv(xi: torch.Tensor) -> torch.Tensor:
    """Inverse right Jacobian of SE(3) in [rot, trans] order (6x6).

    Jr(xi) = Jl(-xi); Jl = [[Jl_so3, 0], [Q, Jl_so3]] with Barfoot's Q(phi, rho);
    the inverse of the block-triangular matrix is [[J^-1, 0], [-J^-1 Q J^-1, J^-1]].
    """
    phi, rho = -xi[..., :3], -xi[..., 3:]
    t2 = (phi * phi).sum(-1)
    small = t2 < 1e-4
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    s, c = torch.sin(t), torch.cos(t)
    # Coefficients of Barfoot (2017) eq. 7.86, with series where they cancel badly.
    c1 = torch.where(small, 1.0 / 6 - t2 / 120 + t2 * t2 / 5040, (t - s) / (t2s * t))
    c2 = torch.where(small, 1.0 / 24 - t2 / 720 + t2 * t2 / 40320, (t2s + 2 * c - 2) / (2 * t2s * t2s))
    c3 = torch.where(small, 1.0 / 120 - t2 / 2520 + t2 * t2 / 120960,
                     (2 * t - 3 * s + t * c) / (2 * t2s * t2s * t))
    P, Rh = hat(phi), hat(rho)
    # P and Rh are skew, so (P Rh)^T = Rh P, (P P Rh)^T = -Rh P P, (P Rh P P)^T = P P Rh P: four
    # products instead of seven.
    PP, PR = P @ P, P @ Rh
    PRP, PPR = PR @ P, PP @ Rh
    PRPP = PRP @ P
    Q = (0.5 * Rh + c1[..., None, None] * (PR + PR.transpose(-1, -2) + PRP)
         + c2[..., None, None] * (PPR - PPR.transpose(-1, -2) - 3 * PRP)
         + c3[..., None, None] * (PRPP + PRPP.transpose(-1, -2)))
    # Jl(-phi)^-1 = Jr(phi)^-1 = I + K/2 + d K^2 with K = hat(xi_rot) = -P.
    _, _, _, d = _coeffs(xi[..., :3])
    Jinv = _eye(phi) - 0.5 * P + d[..., None, None] * PP
    z = torch.zeros_like(Jinv)
    return torch.cat([torch.cat([Jinv, z], -1), torch.cat([-Jinv @ Q @ Jinv, Jinv], -1)], -2)


@_numpy_friendly
def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(...,4) (qx, qy, qz, qw) -> (...,3,3); the quaternion is normalised first."""
    q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


@_numpy_friendly
def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """(...,3,3) -> (...,4) (qx, qy, qz, qw) with qw >= 0 (a unique sign for artifacts)."""
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # Shepperd's method: pick the largest of 4w^2, 4x^2, 4y^2, 4z^2 for stability.
    cand = torch.stack([1 + tr, 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                        1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                        1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)
    k = cand.argmax(-1)
    r = torch.sqrt(cand.clamp_min(1e-300))  # 2|q_k|
    qw = torch.stack([0.5 * r[..., 0], (m[..., 2, 1] - m[..., 1, 2]) / (2 * r[..., 1]),
                      (m[..., 0, 2] - m[..., 2, 0]) / (2 * r[..., 2]),
                      (m[..., 1, 0] - m[..., 0, 1]) / (2 * r[..., 3])], -1)
    qx = torch.stack([(m[..., 2, 1] - m[..., 1, 2]) / (2 * r[..., 0]), 0.5 * r[..., 1],
                      (m[..., 0, 1] + m[..., 1, 0]) / (2 * r[..., 2]),
                      (m[..., 0, 2] + m[..., 2, 0]) / (2 * r[..., 3])], -1)
    qy = torch.stack([(m[..., 0, 2] - m[..., 2, 0]) / (2 * r[..., 0]),
                      (m[..., 0, 1] + m[..., 1, 0]) / (2 * r[..., 1]), 0.5 * r[..., 2],
                      (m[..., 1, 2] + m[..., 2, 1]) / (2 * r[..., 3])], -1)
    qz = torch.stack([(m[..., 1, 0] - m[..., 0, 1]) / (2 * r[..., 0]),
                      (m[..., 0, 2] + m[..., 2, 0]) / (2 * r[..., 1]),
                      (m[..., 1, 2] + m[..., 2, 1]) / (2 * r[..., 2]), 0.5 * r[..., 3]], -1)
    idx = k[..., None]
    q = torch.cat([torch.gather(qx, -1, idx), torch.gather(qy, -1, idx),
                   torch.gather(qz, -1, idx), torch.gather(qw, -1, idx)], -1)
    q = torch.where(q[..., 3:4] < 0, -q, q)
    return q / torch.linalg.norm(q, dim=-1, keepdim=True)


@_numpy_friendly
def normalize_rotation(R: torch.Tensor) -> torch.Tensor:
    """Nearest rotation matrix (SVD), e.g. after reading float32 or accumulating products."""
    U, _, Vh = torch.linalg.svd(R)
    d = torch.det(U @ Vh)
    D = torch.ones_like(R[..., 0])
    D = torch.cat([D[..., :2], d[..., None]], -1)
    return U @ torch.diag_embed(D) @ Vh
