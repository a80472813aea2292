"""Lie-group helpers against closed forms, scipy and finite differences."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from kiss_imu import lie


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_exp_matches_scipy_and_log_inverts(rng):
    phi = rng.normal(size=(50, 3))
    R = lie.so3_exp(phi)
    np.testing.assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
    # Log returns the angle in [0, pi]: compare against scipy's canonical rotation vector.
    np.testing.assert_allclose(lie.so3_log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 1.0, np.pi - 1e-3, np.pi - 1e-5, np.pi - 1e-7, np.pi - 1e-9])
def test_log_near_zero_and_pi(rng, angle):
    axis = rng.normal(size=(20, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    phi = axis * angle
    back = lie.so3_log(lie.so3_exp(phi))
    # Near pi the rotation is barely affected by the angle's last digits: compare matrices too,
    # to double precision on every branch (pi - 1e-7 read 1.2e-9 off before the near-pi switch moved).
    np.testing.assert_allclose(lie.so3_exp(back), lie.so3_exp(phi), rtol=0, atol=1e-14)
    np.testing.assert_allclose(back, phi, atol=5e-8 if angle > 3 else 1e-12)


def test_right_jacobians_by_finite_differences(rng):
    phi = rng.normal(size=(10, 3))
    Jr, Jinv = lie.so3_jr(phi), lie.so3_jr_inv(phi)
    np.testing.assert_allclose(Jr @ Jinv, np.broadcast_to(np.eye(3), Jr.shape), atol=1e-12)
    eps = 1e-6
    for a in range(3):
        d = np.zeros(3)
        d[a] = eps
        # Exp(phi + d) = Exp(phi) Exp(Jr d)
        num = lie.so3_log(np.swapaxes(lie.so3_exp(phi), 1, 2) @ lie.so3_exp(phi + d)) / eps
        np.testing.assert_allclose(num, Jr[:, :, a], atol=1e-6)
        # Log(Exp(phi) Exp(d)) = phi + Jr_inv d
        num = (lie.so3_log(lie.so3_exp(phi) @ lie.so3_exp(np.broadcast_to(d, phi.shape))) - phi) / eps
        np.testing.assert_allclose(num, Jinv[:, :, a], atol=1e-6)


@pytest.mark.parametrize("scale", [1e-5, 1e-2, 1.0])
def test_se3_log_and_jr_inv(rng, scale):
    xi = rng.normal(size=(20, 6)) * scale
    T = lie.se3_exp(xi)
    np.testing.assert_allclose(lie.se3_log(T), xi, atol=1e-13)
    np.testing.assert_allclose(T[:, :3, :3], lie.so3_exp(xi[:, :3]), atol=1e-15)
    J = lie.se3_jr_inv(xi)
    eps = 1e-7
    for a in range(6):
        d = np.zeros((20, 6))
        d[:, a] = eps
        num = (lie.se3_log(T @ lie.se3_exp(d)) - xi) / eps
        np.testing.assert_allclose(num, J[:, :, a], atol=2e-6)


def test_adjoint_and_inverse(rng):
    T = lie.se3_exp(rng.normal(size=(10, 6)))
    xi = rng.normal(size=(10, 6))
    lhs = T @ lie.se3_exp(xi) @ lie.se3_inverse(T)
    rhs = lie.se3_exp(np.einsum("nij,nj->ni", lie.se3_adjoint(T), xi))
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    np.testing.assert_allclose(lie.se3_inverse(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-13)


def test_quaternion_roundtrip_and_order(rng):
    q = rng.normal(size=(100, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = lie.quat_to_matrix(q)
    np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-14)  # scipy is (x,y,z,w)
    back = lie.matrix_to_quat(R)
    assert np.all(back[:, 3] >= 0)
    np.testing.assert_allclose(back, q * np.sign(q[:, 3:4]), atol=1e-14)
    # 180 degree rotations (qw = 0): Shepperd's branch must still recover the axis.
    half = lie.matrix_to_quat(lie.so3_exp(np.array([[np.pi, 0, 0], [0, 0, np.pi]])))
    np.testing.assert_allclose(np.abs(half), [[1, 0, 0, 0], [0, 0, 1, 0]], atol=1e-15)


def test_torch_batched_and_differentiable():
    phi = torch.zeros(4, 2, 3, dtype=torch.float64, requires_grad=True)
    R = lie.so3_exp(phi)
    assert R.shape == (4, 2, 3, 3)
    # d/dphi of trace(Exp(phi)) at 0 is 0, and d^2 exists: no NaN from 0/0.
    (g,) = torch.autograd.grad(R.diagonal(dim1=-2, dim2=-1).sum(), phi, create_graph=True)
    assert torch.isfinite(g).all() and torch.allclose(g, torch.zeros_like(g))
    w = torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: lie.so3_log(lie.so3_exp(x)), (w,))
    assert torch.autograd.gradcheck(lambda x: lie.so3_jr_inv(x), (w,))


def test_normalize_rotation(rng):
    R = lie.so3_exp(rng.normal(size=(5, 3)))
    noisy = R + 1e-4 * rng.normal(size=R.shape)
    Rn = lie.normalize_rotation(noisy)
    np.testing.assert_allclose(np.swapaxes(Rn, 1, 2) @ Rn, np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(Rn), 1.0, atol=1e-14)
    assert np.abs(Rn - R).max() < 1e-3
