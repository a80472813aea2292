"""The chained ICP error's covariance under the graph's model (graph/chain_errors.py) against a
Monte-Carlo chain built from sampled pose errors, and the graph's own model as it solved."""

import numpy as np
import pytest

from kiss_imu import lie
from kiss_imu.graph.chain_errors import IcpErrorModel, relative_covariances


def _arc(n_edges: int, rng) -> np.ndarray:
    """Edges of a climbing, turning, rolling drive: every adjoint term matters."""
    xi = np.column_stack([rng.normal(0, 0.05, (n_edges, 3)), np.tile([0.15, 0.0, 0.01], (n_edges, 1))
                          + rng.normal(0, 0.02, (n_edges, 3))])
    return lie.se3_exp(xi)


def _spd(rng, n, scale) -> np.ndarray:
    A = rng.normal(0, 1, (n, 6, 6))
    return scale ** 2 * (A @ np.swapaxes(A, 1, 2) / 6 + 0.5 * np.eye(6))


def _draw(rng, cov, samples) -> np.ndarray:
    """(samples, n, d) zero-mean normal draws of covariances cov (n, d, d) (singular ones allowed)."""
    vals, vecs = np.linalg.eigh(cov)
    L = vecs * np.sqrt(np.clip(vals, 0, None))[:, None, :]
    return np.einsum("nij,snj->sni", L, rng.standard_normal((samples,) + cov.shape[:2]))


def _sample_chain_errors(Z, W, N, P, rho, a, samples, rng) -> np.ndarray:
    """(samples, b - a, 6) Log((T_a^-1 T_k)^-1 (P_a^-1 P_k)) with the errors drawn as poses: every scan
    at P_k = T_k Exp(n_k), every edge's own error and persistent translation error on top of it."""
    E = len(Z)
    n, w = _draw(rng, N, samples), _draw(rng, W, samples)
    q = _draw(rng, (1 - rho ** 2) * P, samples)
    d = np.empty((samples, E + 1, 3))
    d[:, 0] = _draw(rng, P[:1], samples)[:, 0]
    for k in range(1, E + 1):
        d[:, k] = rho * d[:, k - 1] + q[:, k]
    own = w + np.concatenate([np.zeros((samples, E, 3)), d[:, 1:]], axis=2)
    meas = lie.se3_exp(-n[:, :-1]) @ Z[None] @ lie.se3_exp(own) @ lie.se3_exp(n[:, 1:])
    out = np.empty((samples, E - a, 6))
    true_rel, meas_rel = np.eye(4), np.tile(np.eye(4), (samples, 1, 1))
    for j in range(a, E):
        true_rel, meas_rel = true_rel @ Z[j], meas_rel @ meas[:, j]
        out[:, j - a] = lie.se3_log(np.linalg.inv(true_rel)[None] @ meas_rel)
    return out


@pytest.mark.parametrize("with_scan, with_drift", [(False, False), (True, False), (True, True)])
def test_propagated_covariance_matches_sampled_chains(with_scan, with_drift):
    rng = np.random.default_rng(3)
    E, a = 12, 2
    Z = _arc(E, rng)
    W = _spd(rng, E, 2e-3)
    N = _spd(rng, E + 1, 3e-3) if with_scan else np.zeros((E + 1, 6, 6))
    P = np.eye(3)[None] * np.linspace(1.0, 2.0, E + 1)[:, None, None] * (2e-3) ** 2 if with_drift \
        else np.zeros((E + 1, 3, 3))
    rho = 0.8 if with_drift else 0.0
    model = IcpErrorModel(np.linalg.inv(W), np.linalg.inv(N) if with_scan else None,
                          np.linalg.inv(P) if with_drift else None, rho)
    C = relative_covariances(Z, model, a, E)
    samples = _sample_chain_errors(Z, W, N, P, rho, a, 20000, np.random.default_rng(11))
    C_mc = np.einsum("ski,skj->kij", samples, samples) / len(samples)
    # sampling error of a covariance from 20000 draws: a few percent of its scale
    for k in (0, 4, E - a - 1):
        rel = np.linalg.norm(C_mc[k] - C[k]) / np.linalg.norm(C[k])
        assert rel < 0.05, (k, rel)
    if with_scan:  # the scan errors telescope: the chain's error does not grow with them
        C_edges = relative_covariances(Z, IcpErrorModel(model.edge_info, None, model.drift_info, rho), a, E)
        ends = np.trace((C - C_edges)[:, 3:, 3:], axis1=1, axis2=2)
        assert ends.max() < 3 * ends.min()


def test_white_edges_without_rotation_add_up():
    """Pure translations along x with rotation-free errors: the covariances are the edges' sums."""
    E = 6
    Z = np.tile(np.eye(4), (E, 1, 1))
    Z[:, 0, 3] = 0.2
    W = np.zeros((E, 6, 6))
    W[:, :3, :3] = np.eye(3) * 1e-12
    W[:, 3:, 3:] = np.diag([1e-4, 4e-4, 9e-4]) * np.arange(1, E + 1)[:, None, None]
    C = relative_covariances(Z, IcpErrorModel(np.linalg.inv(W)), 1, E)
    expected = np.cumsum(W[1:, 3:, 3:], axis=0)
    np.testing.assert_allclose(C[:, 3:, 3:], expected, rtol=1e-6, atol=1e-12)


def test_bad_node_range_and_model_length_are_errors():
    Z = np.tile(np.eye(4), (4, 1, 1))
    model = IcpErrorModel(np.tile(np.eye(6), (4, 1, 1)))
    with pytest.raises(ValueError, match="expected 0 <= a < b <= 4"):
        relative_covariances(Z, model, 2, 2)
    with pytest.raises(ValueError, match="model of 3 edges for a chain of 4"):
        relative_covariances(Z, IcpErrorModel(np.tile(np.eye(6), (3, 1, 1))), 0, 4)
