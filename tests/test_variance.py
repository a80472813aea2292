"""Variance-component estimation (graph/variance.py): the selected inverse against a dense inverse, and
the per-recording ICP scales recovering a known miscalibration on a simulated chain."""

from dataclasses import replace

import numpy as np
import pytest

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph.sequence import Edges, Solver, Weights, solve_sequence
from kiss_imu.graph.variance import chain_covariances
from kiss_imu.information import ImuNoise


def test_selected_inverse_matches_the_dense_inverse():
    rng = np.random.default_rng(0)
    n, D = 9, 4
    A = rng.normal(size=(n * D, n * D)) * 0.1
    H = A @ A.T + np.eye(n * D)
    for k in range(n):  # keep it block-tridiagonal
        for m in range(n):
            if abs(k - m) > 1:
                H[k * D:(k + 1) * D, m * D:(m + 1) * D] = 0.0
    diag = np.array([H[k * D:(k + 1) * D, k * D:(k + 1) * D] for k in range(n)])
    upper = np.array([H[k * D:(k + 1) * D, (k + 1) * D:(k + 2) * D] for k in range(n - 1)])
    C, C_up = chain_covariances(diag, upper)
    ref = np.linalg.inv(H)
    for k in range(n):
        np.testing.assert_allclose(C[k], ref[k * D:(k + 1) * D, k * D:(k + 1) * D], rtol=1e-10, atol=1e-12)
    for k in range(n - 1):
        np.testing.assert_allclose(C_up[k], ref[k * D:(k + 1) * D, (k + 1) * D:(k + 2) * D], rtol=1e-10, atol=1e-12)


def _circle_recording(T=30.0, rate=200, w=0.3, r=5.0):
    from scipy.spatial.transform import Rotation
    t = np.arange(int(T * rate) + 1, dtype=np.int64) * (10**9 // rate)
    yaw = w * t * 1e-9
    R = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    p = np.c_[r * np.sin(yaw), r * (1 - np.cos(yaw)), 0 * yaw]
    a_w = np.c_[-r * w * w * np.sin(yaw), r * w * w * np.cos(yaw), 0 * yaw]
    acc = np.einsum("nji,nj->ni", R, a_w - np.array([0, 0, -9.81]))
    gyro = np.tile([0.0, 0.0, w], (len(t), 1))
    k = np.arange(0, len(t) - 1, 20)
    return t, gyro, acc, R[k], p[k], t[k]


def _miscalibrated_circle(rng, actual, Q=np.eye(3)):
    """The circle recording with edges whose errors have per-axis sigmas `actual` [rot(3), trans(3)]
    while their information claims 1e-3 / 1e-2, all in an IMU frame mounted with rotation Q (IMU
    axes in the frame of _circle_recording, whose z is vertical)."""
    t, gyro, acc, R, p, t_scan = _circle_recording()
    T = np.tile(np.eye(4), (len(t_scan), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    rel = np.linalg.inv(T[:-1]) @ T[1:]
    claimed = np.r_[[1e-3] * 3, [1e-2] * 3]
    Z = rel @ lie.se3_exp(rng.normal(size=(len(rel), 6)) * actual)
    M = np.eye(4)
    M[:3, :3] = Q
    Z = np.linalg.inv(M) @ Z @ M  # the same relative poses between frames mounted with Q
    info = np.broadcast_to(np.diag(claimed ** -2.0), (len(Z), 6, 6)).copy()  # isotropic per block: frame-free
    edges = Edges(t_scan[:-1], t_scan[1:], Z, np.full(len(Z), 0.8), np.ones(len(Z), bool), info)
    return t, gyro @ Q, acc @ Q, edges


EXACT = ImuNoise(1e-5, 1e-6, 1e-4, 1e-5, 1e-3, 1e-2)


def test_icp_variance_factors_recover_a_known_miscalibration():
    """Edges 4x (rotation) and 2x (translation) noisier than their information says: the estimated
    variance factors read about 16 and 4 (no ground truth used), and the IMU keeps its model."""
    t, gyro, acc, edges = _miscalibrated_circle(np.random.default_rng(1), np.r_[[4e-3] * 3, [2e-2] * 3])
    edge_model = Solver(robust="none", variance_estimation=6, icp_errors="edge", icp_rotation_groups="one")
    res = solve_sequence(t, gyro, acc, edges, EXACT, Weights("fixed"), solver=edge_model)
    s = res.summary
    assert 16 / 1.3 < s["variance_scale_icp_rot"] < 16 * 1.3
    assert 4 / 1.3 < s["variance_scale_icp_trans"] < 4 * 1.3
    assert "variance_scale_imu_rot" not in s
    # without the estimation the same graph trusts the edges 16x / 4x too much
    plain = solve_sequence(t, gyro, acc, edges, EXACT, Weights("fixed"),
                           solver=replace(edge_model, variance_estimation=0))
    assert plain.summary["variance_scale_icp_rot"] == 1.0


@pytest.mark.parametrize("vertical", [2, 1, 0])
def test_tilt_and_yaw_scales_are_told_apart_about_the_vertical_imu_axis(vertical):
    """Roll and pitch 4x noisier than claimed, yaw as claimed (a sparse LiDAR's ring locking): the
    tilt_yaw groups read about 16 and 1, whichever IMU axis is mounted vertical (the y case has
    non-contiguous tilt rows); one shared rotation scale reads their mean, (16 + 16 + 1) / 3."""
    base = np.eye(3)
    Q = base[:, [(vertical + 1) % 3, (vertical + 2) % 3, vertical]].T  # IMU axis `vertical` = the circle's z
    actual = np.r_[4e-3, 4e-3, 1e-3, [1e-2] * 3]
    t, gyro, acc, edges = _miscalibrated_circle(np.random.default_rng(2), actual, Q)
    solver = Solver(robust="none", variance_estimation=8, icp_errors="edge")
    s = solve_sequence(t, gyro, acc, edges, EXACT, Weights("fixed"), solver=solver).summary
    assert s["variance_groups"]["yaw"] == [vertical], s["variance_groups"]
    assert sorted(s["variance_groups"]["tilt"]) == sorted({0, 1, 2} - {vertical})
    assert 16 / 1.3 < s["variance_scale_icp_tilt"] < 16 * 1.3, s
    assert 1 / 1.3 < s["variance_scale_icp_yaw"] < 1 * 1.3, s
    assert 1 / 1.3 < s["variance_scale_icp_trans"] < 1 * 1.3, s
    one = solve_sequence(t, gyro, acc, edges, EXACT, Weights("fixed"),
                         solver=replace(solver, icp_rotation_groups="one")).summary
    assert 33 / 3 / 1.3 < one["variance_scale_icp_rot"] < 33 / 3 * 1.3, one


CLAIMED = np.r_[[1e-3] * 3, [1e-2] * 3]  # what each edge's registration information says


def _scan_registered_edges(rng, jitter, white):
    """Edges of scans registered against a map: scan j sits at P_j = T_j Exp(n_j) (n_j ~ jitter, one
    error per scan), each edge is P_i^-1 P_j Exp(w) (w ~ white, its own); with an IMU whose noise
    matters (gyro 2e-3 rad/s/sqrt(Hz), accel 2e-2 m/s^2/sqrt(Hz))."""
    t, gyro, acc, R, p, t_scan = _circle_recording()
    noise = ImuNoise(2e-3, 2e-2, 1e-5, 1e-4, 1e-3, 1e-2)
    dt = 1e-9 * float(t[1] - t[0])
    gyro = gyro + rng.normal(size=gyro.shape) * noise.gyro_noise_density / np.sqrt(dt)
    acc = acc + rng.normal(size=acc.shape) * noise.accel_noise_density / np.sqrt(dt)
    T = np.tile(np.eye(4), (len(t_scan), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    P = T @ lie.se3_exp(rng.normal(size=(len(T), 6)) * jitter)
    Z = (np.linalg.inv(P[:-1]) @ P[1:]) @ lie.se3_exp(rng.normal(size=(len(T) - 1, 6)) * white)
    info = np.broadcast_to(np.diag(CLAIMED ** -2.0), (len(Z), 6, 6)).copy()
    edges = Edges(t_scan[:-1], t_scan[1:], Z, np.full(len(Z), 0.8), np.ones(len(Z), bool), info)
    return t, gyro, acc, edges, noise, T


def _relative_error(res, T, span=20):
    """RMS translation error of the relative poses over `span` scans against the truth [m]."""
    est = res.states.poses()
    d_est = np.linalg.inv(est[:-span]) @ est[span:]
    d_gt = np.linalg.inv(T[:-span]) @ T[span:]
    return float(np.sqrt((np.linalg.norm(d_est[:, :3, 3] - d_gt[:, :3, 3], axis=1) ** 2).mean()))


def test_scan_errors_are_told_apart_from_edge_errors_and_the_scan_model_is_more_accurate():
    """Scans registered against a map err once per scan (jitter 3x the claimed sigma), their edges a
    little on their own (0.3x): the scan-error graph's variance components read the two apart (about
    9 and 0.09, from the residuals alone), and its relative poses over 2 s are closer to the truth
    than the graph that takes every edge as independent, whose one scale must explain both."""
    rng = np.random.default_rng(7)
    t, gyro, acc, edges, noise, T = _scan_registered_edges(rng, 3.0 * CLAIMED, 0.3 * CLAIMED)
    solver = Solver(robust="none", variance_estimation=10, max_iterations=100)
    scan = solve_sequence(t, gyro, acc, edges, noise, Weights("fixed"), solver=solver)
    edge = solve_sequence(t, gyro, acc, edges, noise, Weights("fixed"), solver=replace(solver, icp_errors="edge"))
    s = scan.summary
    for axis in ("tilt", "yaw", "trans"):
        assert 9 / 1.5 < s[f"variance_scale_scan_{axis}"] < 9 * 1.5, s
        assert s[f"variance_scale_icp_{axis}"] < 0.1 * s[f"variance_scale_scan_{axis}"], s
        # the edge model's single scale explains the differenced jitter, 2 x 9 + 0.09
        assert 18 / 1.5 < edge.summary[f"variance_scale_icp_{axis}"] < 18 * 1.5, edge.summary
    e_scan, e_edge = _relative_error(scan, T), _relative_error(edge, T)
    assert e_scan < 0.7 * e_edge, (e_scan, e_edge)
    # the windowed solve cannot hold a scan error across a window boundary: refused, naming both
    with pytest.raises(InputError, match="pgo.window.*pgo.icp_errors"):
        solve_sequence(t, gyro, acc, edges, noise, Weights("fixed"), solver=replace(solver, window=100))


def test_scan_error_graph_does_no_harm_on_independent_edge_errors():
    """Edges that err independently (no jitter): the scan components shrink, and the scan-error
    graph is as accurate as the edge model (within 2 %)."""
    rng = np.random.default_rng(8)
    t, gyro, acc, edges, noise, T = _scan_registered_edges(rng, 0.0 * CLAIMED, 3.0 * CLAIMED)
    solver = Solver(robust="none", variance_estimation=10, max_iterations=100)
    scan = solve_sequence(t, gyro, acc, edges, noise, Weights("fixed"), solver=solver)
    edge = solve_sequence(t, gyro, acc, edges, noise, Weights("fixed"), solver=replace(solver, icp_errors="edge"))
    for axis in ("tilt", "yaw", "trans"):
        assert scan.summary[f"variance_scale_scan_{axis}"] < 0.01 * scan.summary[f"variance_scale_icp_{axis}"], scan.summary
        assert 9 / 1.5 < edge.summary[f"variance_scale_icp_{axis}"] < 9 * 1.5, edge.summary
    assert _relative_error(scan, T) < 1.02 * _relative_error(edge, T)


def _split_of(errors):
    """split_edge_variance of a chain at rest whose edges measure Exp(errors) (unit information)."""
    from kiss_imu.graph.factors import PoseFactors, States
    from kiss_imu.graph.scan_errors import split_edge_variance

    n = len(errors)
    f = PoseFactors(np.arange(n), np.arange(n) + 1, lie.se3_exp(errors), np.broadcast_to(np.eye(6), (n, 6, 6)).copy())
    X = States(np.broadcast_to(np.eye(3), (n + 1, 3, 3)).copy(), np.zeros((n + 1, 3)), np.zeros((n + 1, 3)))
    return split_edge_variance(f, X, f.info)


def _ar1(rng, n, phi):
    """(n, 6) stationary first-order Gauss-Markov series of unit variance, scan-to-scan correlation phi."""
    x = np.empty((n, 6))
    x[0] = rng.normal(size=6)
    q = rng.normal(size=(n, 6)) * np.sqrt(1.0 - phi ** 2)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + q[k]
    return x


def test_scan_share_is_fitted_over_several_lags():
    """Differenced scan errors plus white edge errors: white scan errors correlate at lag one only
    (-s_n / s), scan errors that correlate from one scan to the next (phi) spread the same -1/2 of
    their share over several lags. The fit reads the share in both, where lag one alone reads
    (1 - phi) of it."""
    from kiss_imu.graph.scan_errors import coloured_scan_fit
    rng = np.random.default_rng(3)
    n = 2000
    se = 1.0 / np.sqrt(3 * (n - 1))  # a correlation's: consecutive pairs times three rows
    scan = rng.normal(size=(n + 1, 6))
    mixed = scan[1:] - scan[:-1] + rng.normal(size=(n, 6)) * np.sqrt(2.0)  # s_n = 1, s_w = 2: share 1/4
    for axis, sp in _split_of(1e-3 * mixed).items():
        assert abs(sp.lag1 + 0.25) < 3 * se and abs(sp.scan - 0.25) < 4 * se and sp.phi < 0.2, (axis, sp)
        assert abs(sp.edge - (1.0 - 2.0 * sp.scan)) < 1e-12
    a = _ar1(rng, n + 1, 0.5)  # edge variance 2 (1 - phi) + 1/4 = 1.25, of it the scans' 1 (share 0.4)
    coloured = a[1:] - a[:-1] + rng.normal(size=(n, 6)) * 0.5
    for axis, sp in _split_of(1e-3 * coloured).items():
        assert abs(sp.lag1 + 0.2) < 3 * se, (axis, sp)  # -s' (1 - phi) / 2: what lag one alone reads
        assert abs(sp.scan - 0.4) < 0.05 and abs(sp.phi - 0.5) < 0.15, (axis, sp)
    # the fit against its closed form: r_L = -s' (1 - phi) phi^(L-1) / 2 comes back exactly
    L = np.arange(1, 6)
    s_fit, phi_fit, g_norm = coloured_scan_fit(-0.7 * (1 - 0.3) * 0.3 ** (L - 1) / 2)
    assert abs(s_fit - 0.7) < 1e-9 and abs(phi_fit - 0.3) < 1e-9
    assert abs(g_norm - np.linalg.norm((1 - 0.3) * 0.3 ** (L - 1) / 2)) < 1e-12


def test_scan_share_needs_lag_one_evidence_and_leaves_the_edges_a_share():
    """White edges read no scan share; nor do residuals that correlate negatively beyond lag one only
    (a solved graph's residuals do, following the chain's slow part). Residuals correlating at -1/2
    or beyond leave the edges 2 * MIN_SHARE, not nothing."""
    from kiss_imu.graph.scan_errors import MIN_SHARE
    rng = np.random.default_rng(4)
    n = 2000
    white = rng.normal(size=(n + 4, 6))
    for series in (white[:n], white[2:n + 2] - 0.4 * (white[:n] + white[4:n + 4])):  # the second: lag one 0, lag two -0.61
        for axis, sp in _split_of(1e-3 * series).items():
            assert sp.scan == MIN_SHARE and sp.edge == 1.0 - 2.0 * MIN_SHARE, (axis, sp)
    alternating = (-1.0) ** np.arange(n)[:, None] * np.ones(6) + 0.1 * rng.normal(size=(n, 6))  # lag one -0.99
    for axis, sp in _split_of(1e-3 * alternating).items():
        assert sp.lag1 < -0.9 and sp.scan == 0.5 - MIN_SHARE and abs(sp.edge - 2 * MIN_SHARE) < 1e-12, (axis, sp)


def test_rotation_takes_the_translation_scan_share_where_both_correlate_negatively():
    """One registration error moves a scan in all six coordinates; the gyro's white noise in the
    rotation residuals dilutes their correlations. Where both families correlate negatively the
    rotation's scan share is at least the translation's; a rotation error that persists (positive
    correlation, ring locking on the wheeled sequences) keeps its own."""
    from kiss_imu.graph.scan_errors import MIN_SHARE
    rng = np.random.default_rng(6)
    n = 2000
    scan = rng.normal(size=(n + 1, 6))
    edges = scan[1:] - scan[:-1]
    edges[:, :3] += rng.normal(size=(n, 3)) * 2.0  # rotation: the same scan errors under white noise
    sp = _split_of(1e-3 * edges)
    assert sp["trans"].scan == 0.5 - MIN_SHARE and -0.25 < sp["rot"].lag1 < -0.1  # diluted: -2 / 6 / 2 = -1/6
    assert sp["rot"].scan == sp["trans"].scan and sp["rot"].edge == sp["trans"].edge
    persistent = edges.copy()
    persistent[:, :3] = 1e-3 * np.cumsum(rng.normal(size=(n, 3)), axis=0) / np.sqrt(n) + 1e-4 * rng.normal(size=(n, 3))
    sp = _split_of(np.concatenate([persistent[:, :3], 1e-3 * edges[:, 3:]], axis=1))
    assert sp["rot"].lag1 > 0.5 and sp["rot"].scan == MIN_SHARE and sp["trans"].scan == 0.5 - MIN_SHARE, sp


def _coupled_registration_information(rng, center, n_points=400, sigma=0.05, spread=3.0):
    """Point-to-plane information of points around `center` (far ahead: rotation and translation
    strongly coupled, as in a registration against distant structure)."""
    p = center + rng.normal(size=(n_points, 3)) * [spread, spread, 1.0]
    nrm = rng.normal(size=(n_points, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    J = np.concatenate([-np.einsum("ka,kab->kb", nrm, lie.hat(p)), nrm], 1)  # d(n^T (R p + t)) / d[rot, trans]
    return J.T @ J / sigma ** 2


def test_split_groups_are_scored_with_their_marginal_information():
    """Edges drawn exactly from a strongly coupled information: rotation and translation, each its
    own variance group, read chi2 / redundancy near 1. Scored with the diagonal blocks they would
    read tr(Omega_bb (Omega^-1)_bb) / d_b, about 4 here, though nothing is miscalibrated."""
    from kiss_imu.graph import PoseFactors, relative_poses, solve_chain
    from test_pgo import G, _edges, _prior, _truth
    rng = np.random.default_rng(5)
    n, h = 400, 0.1
    t, X = _truth(n, h)
    info = _coupled_registration_information(rng, np.array([8.0, 0.0, 0.0]))
    cov = np.linalg.inv(info)
    diag_block = [np.trace(info[b, b] @ cov[b, b]) / 3 for b in (slice(0, 3), slice(3, 6))]
    assert min(diag_block) > 3.5
    _, imu = _edges(rng, X, h)
    Z = relative_poses(X) @ lie.se3_exp(rng.multivariate_normal(np.zeros(6), cov, n - 1))
    pose = PoseFactors(np.arange(n - 1), np.arange(1, n), Z, np.broadcast_to(info, (n - 1, 6, 6)).copy())
    groups = {"icp": [("icp_rot", np.arange(3)), ("icp_trans", np.arange(3, 6))]}
    res = solve_chain(t, X.copy(), pose, imu, _prior(X), gravity=G, variance=groups, rel_tol=1e-12)
    for name in ("icp_rot", "icp_trans"):
        chi2, red = res.variance[name]
        assert 0.85 < chi2 / red < 1.15, (name, chi2 / red)
