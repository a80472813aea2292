"""The ICP errors' rotation-translation coupling read from residuals (graph/coupling.py): the
estimator on series of known correlation, the recoloured information in closed form, and the
graph on the simulator's drive with edges that err by rotating about a point away from the IMU."""

import numpy as np
import pandas as pd
import pytest

from kiss_imu import lie
from kiss_imu.config.pgo import PgoParams
from kiss_imu.graph import PoseFactors, States
from kiss_imu.graph.coupling import MAX_CORRELATION, MIN_RESIDUALS, recoloured, rot_trans_correlation
from kiss_imu.graph.sequence import run_pgo, states_from_nodes
from test_drift_errors import _wheeled_drive


def _factors_with_residuals(eps: np.ndarray, info: np.ndarray):
    """Pose factors between identity nodes whose residuals are exactly eps (E,6) [rot, trans]."""
    n = len(eps)
    nodes = States(np.tile(np.eye(3), (n + 1, 1, 1)), np.zeros((n + 1, 3)), np.zeros((n + 1, 3)))
    Z = lie.se3_exp(-eps)  # the between residual is Log(Z^-1 T_i^-1 T_j) = Log(Z^-1)
    return PoseFactors(np.arange(n), np.arange(1, n + 1), Z, info), nodes


def _correlated(rng, n, C):
    R = np.eye(6)
    R[:3, 3:], R[3:, :3] = C, C.T
    return rng.multivariate_normal(np.zeros(6), R, size=n)


def test_the_estimator_reads_a_known_cross_correlation_under_any_information():
    rng = np.random.default_rng(0)
    C = np.array([[0.0, 0.4, 0.0], [-0.45, 0.0, -0.3], [0.0, 0.1, 0.0]])
    w = _correlated(rng, 6000, C)  # whitened errors
    # an information with its own (registration) coupling: the errors are w whitened back through it
    A = rng.normal(size=(6, 6))
    info = A @ A.T + 6 * np.eye(6)
    L = np.linalg.cholesky(info)
    eps = np.linalg.solve(L.T, w.T).T  # L^T eps = w
    f, nodes = _factors_with_residuals(eps, np.tile(info, (len(eps), 1, 1)))
    out = rot_trans_correlation(f, nodes, f.info)
    np.testing.assert_allclose(out["C"], C, atol=0.04)
    assert out["shrink"] == 1.0 and out["residuals"] + out["excluded"] == len(eps)
    # outliers past the chi-square bound are left out, not read
    eps_out = eps.copy()
    eps_out[:20] *= 50
    out2 = rot_trans_correlation(*_factors_with_residuals(eps_out, np.tile(info, (len(eps), 1, 1))), f.info)
    assert out2["excluded"] >= 20
    np.testing.assert_allclose(out2["C"], C, atol=0.05)


def test_too_few_residuals_read_no_coupling_and_strong_coupling_is_shrunk():
    rng = np.random.default_rng(1)
    eye = np.tile(np.eye(6), (MIN_RESIDUALS - 1, 1, 1))
    few = rot_trans_correlation(*_factors_with_residuals(rng.normal(size=(MIN_RESIDUALS - 1, 6)), eye), eye)
    assert not few["C"].any()
    w = rng.normal(size=(2000, 3))
    eps = 0.01 * np.c_[w, w + 0.05 * rng.normal(size=(2000, 3))]  # translation almost equal to rotation: corr ~ 0.999
    info = np.tile(np.eye(6) * 1e4, (2000, 1, 1))  # 1 cm / 10 mrad: whitened to unit variance
    out = rot_trans_correlation(*_factors_with_residuals(eps, info), info)
    assert out["shrink"] < 1.0
    assert np.linalg.svd(out["C"], compute_uv=False)[0] == pytest.approx(MAX_CORRELATION)


def test_recoloured_information_is_the_inverse_of_the_coupled_covariance():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(4, 6, 6))
    info = A @ np.swapaxes(A, 1, 2) + np.eye(6)
    C = np.array([[0.1, -0.3, 0.0], [0.2, 0.0, 0.4], [0.0, 0.0, -0.2]])
    R = np.eye(6)
    R[:3, 3:], R[3:, :3] = C, C.T
    out = recoloured(np.concatenate([info, np.full((1, 6, 6), np.nan)]), C)
    for k in range(4):
        L = np.linalg.cholesky(info[k])
        cov = np.linalg.inv(L.T) @ R @ np.linalg.inv(L)  # whitened by L, the errors have correlation R
        np.testing.assert_allclose(out[k] @ cov, np.eye(6), atol=1e-9)
    assert np.isnan(out[4]).all()
    np.testing.assert_array_equal(recoloured(info, np.zeros((3, 3))), info)


def test_the_graph_reads_the_coupling_of_edges_that_err_by_rotating_about_a_point_ahead():
    # Edges whose error is a rotation about a point 2 m ahead of and 0.5 m below the IMU (a scan
    # registered a little pitched against the ground it sees), besides white translation: its
    # rotation and translation errors correlate, which the fallback (diagonal) information does not say.
    meas, t_scan, T, st, rel, noise = _wheeled_drive()
    rng = np.random.default_rng(7)
    dtheta = rng.normal(size=(len(rel), 3)) * 2e-3
    c = np.array([2.0, 0.0, -0.5])
    eps = np.c_[dtheta, np.cross(c, dtheta) + rng.normal(size=(len(rel), 3)) * 3e-3]
    Z = rel @ lie.se3_exp(eps)
    q = lie.matrix_to_quat(Z[:, :3, :3])
    edges = pd.DataFrame({"edge": np.arange(len(Z), dtype=np.int32), "t_i_ns": t_scan[:-1], "t_j_ns": t_scan[1:],
                          "x": Z[:, 0, 3], "y": Z[:, 1, 3], "z": Z[:, 2, 3], "qx": q[:, 0], "qy": q[:, 1],
                          "qz": q[:, 2], "qw": q[:, 3], "ok": np.ones(len(Z), bool)})
    W = 20

    def solve(coupling):
        out = run_pgo(meas, edges, PgoParams(icp_coupling=coupling, icp_fallback_sigma_rot=2e-3,
                                             icp_fallback_sigma_trans=5e-3), noise)
        Tn = states_from_nodes(out.nodes).poses()
        d = (np.linalg.inv(Tn[:-W]) @ Tn[W:])[:, :3, 3] - (np.linalg.inv(T[:-W]) @ T[W:])[:, :3, 3]
        return np.linalg.norm(d, axis=1).mean(), out.summary["coupling"]

    (with_c, read), (without, none) = solve("residuals"), solve("registration")
    assert none is None
    C = np.asarray(read["rot_trans"])
    # c x dtheta = (0.5 pitch, -0.5 roll - 2 yaw, 2 pitch): expected correlations 0.32, -0.2, -0.78, 0.8
    assert C[1, 0] > 0.15 and C[0, 1] < -0.1 and C[2, 1] < -0.5 and C[1, 2] > 0.5, C
    assert with_c < 0.8 * without, (with_c, without)
