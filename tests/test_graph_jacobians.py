"""Analytic Jacobians of every factor against central differences on the node retraction, at large
residuals (where Jr^-1 differs from I) and with anisotropic information; the robust kernels'
gradient at the solver's optimum; the solver's converged flag."""

import numpy as np
import pytest

from kiss_imu import lie
from kiss_imu.graph import BiasFactors, ImuFactors, PoseFactors, Prior, States, graph_cost, residuals, solve_chain
from kiss_imu.graph.lm import _retract

G = np.array([0.0, 0.0, -9.81])
EPS = 1e-6


def _states(rng, n):
    return States(lie.so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                  rng.normal(size=(n, 3)) * 0.05, rng.normal(size=(n, 3)) * 0.2)


def _numeric(f, X, node, D=15):
    """d f(X retracted at `node`) / d tangent, by central differences: (d, D); D = 21 includes the
    scan-error columns 15:21."""
    cols = []
    scan = slice(15, 21) if D == 21 else None
    for k in range(D):
        dx = np.zeros((len(X), D))
        dx[node, k] = EPS
        rp, rm = f(_retract(X, dx, scan)), f(_retract(X, -dx, scan))
        cols.append((rp - rm) / (2 * EPS))
    return np.stack(cols, -1)


def _imu_measurement(rng, n):
    dR = lie.so3_exp(rng.normal(size=(n, 3)) * 0.3)
    J = rng.normal(size=(n, 9, 6)) * 0.1
    return dR, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.uniform(0.05, 0.2, n), J, rng.normal(size=(n, 6)) * 0.1


def test_imu_factor_jacobians_match_finite_differences_at_large_residuals():
    rng = np.random.default_rng(0)
    X = _states(rng, 2)  # random states: residuals of order 1 rad, several m/s
    dR, dv, dp, dt, J, b_lin = _imu_measurement(rng, 1)
    i, j = np.array([0]), np.array([1])

    def r_of(Y):
        return residuals.imu(Y.R[i], Y.p[i], Y.v[i], Y.R[j], Y.p[j], Y.v[j], dR, dv, dp, dt, G, False,
                             Y.bias[i], J, b_lin, 15)[0][0]

    r, Ji, Jj = residuals.imu(X.R[i], X.p[i], X.v[i], X.R[j], X.p[j], X.v[j], dR, dv, dp, dt, G, True,
                              X.bias[i], J, b_lin, 15)
    assert np.linalg.norm(r[0, :3]) > 0.3  # a large rotation residual: Jr^-1 far from I
    np.testing.assert_allclose(Ji[0], _numeric(r_of, X, 0), atol=2e-6)
    np.testing.assert_allclose(Jj[0], _numeric(r_of, X, 1), atol=2e-6)
    # the bias columns are not trivially zero (what the bias-aware factor adds)
    assert np.abs(Ji[0, :, 9:]).max() > 0.01


def test_pose_prior_and_bias_factor_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    X = _states(rng, 2)
    Z = lie.se3_exp(rng.normal(size=(1, 6)))
    i, j = np.array([0]), np.array([1])
    r, Ji, Jj = residuals.pose_between(X.R[i], X.p[i], X.R[j], X.p[j], Z, True, 15)
    assert np.linalg.norm(r[0, :3]) > 0.3
    f = lambda Y: residuals.pose_between(Y.R[i], Y.p[i], Y.R[j], Y.p[j], Z, False)[0][0]  # noqa: E731
    np.testing.assert_allclose(Ji[0], _numeric(f, X, 0), atol=2e-6)
    np.testing.assert_allclose(Jj[0], _numeric(f, X, 1), atol=2e-6)
    R0, p0, v0 = lie.so3_exp(rng.normal(size=(1, 3))), rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
    r, J = residuals.prior(X.R[i], X.p[i], X.v[i], R0, p0, v0, True, 15)
    assert np.linalg.norm(r[0, :3]) > 0.3
    f = lambda Y: residuals.prior(Y.R[i], Y.p[i], Y.v[i], R0, p0, v0, False)[0][0]  # noqa: E731
    np.testing.assert_allclose(J[0], _numeric(f, X, 0), atol=2e-6)
    r, Ji, Jj = residuals.bias_walk(X.bias[i], X.bias[j])
    f = lambda Y: residuals.bias_walk(Y.bias[i], Y.bias[j], False)[0][0]  # noqa: E731
    np.testing.assert_allclose(Ji[0], _numeric(f, X, 0), atol=1e-8)
    np.testing.assert_allclose(Jj[0], _numeric(f, X, 1), atol=1e-8)


def test_scan_aware_icp_factor_jacobians_match_finite_differences():
    """r + n_j - Ad(Z^-1) n_i: pose columns as the plain factor's, scan columns I and -Ad(Z^-1);
    at n = 0 it is the plain residual, and it vanishes where the scans' errors explain the edge."""
    rng = np.random.default_rng(11)
    X = _states(rng, 2)
    X.n[:] = rng.normal(size=(2, 6)) * 0.3
    Z = lie.se3_exp(rng.normal(size=(1, 6)))
    i, j = np.array([0]), np.array([1])
    r, Ji, Jj = residuals.pose_between_scan(X.R[i], X.p[i], X.R[j], X.p[j], X.n[i], X.n[j], Z, True, 21)
    f = lambda Y: residuals.pose_between_scan(Y.R[i], Y.p[i], Y.R[j], Y.p[j], Y.n[i], Y.n[j], Z, False)[0][0]  # noqa: E731
    np.testing.assert_allclose(Ji[0], _numeric(f, X, 0, 21), atol=2e-6)
    np.testing.assert_allclose(Jj[0], _numeric(f, X, 1, 21), atol=2e-6)
    assert np.abs(Ji[0, :, 15:]).max() > 0.1 and np.abs(Ji[0, :, 6:15]).max() == 0
    plain = residuals.pose_between(X.R[i], X.p[i], X.R[j], X.p[j], Z, False)[0]
    zero = residuals.pose_between_scan(X.R[i], X.p[i], X.R[j], X.p[j], 0 * X.n[i], 0 * X.n[j], Z, False)[0]
    np.testing.assert_allclose(zero, plain, atol=1e-15)
    # the scans registered at P = T Exp(n) give Z = P_i^-1 P_j: to first order no residual is left
    n = rng.normal(size=(2, 6)) * 1e-4
    T = X.poses()
    P = T @ lie.se3_exp(n)
    Zs = np.linalg.inv(P[:1]) @ P[1:]
    r0 = residuals.pose_between(X.R[i], X.p[i], X.R[j], X.p[j], Zs, False)[0]
    rs = residuals.pose_between_scan(X.R[i], X.p[i], X.R[j], X.p[j], n[:1], n[1:], Zs, False)[0]
    assert np.abs(r0).max() > 1e-5 and np.abs(rs).max() < 1e-3 * np.abs(r0).max()


def test_drift_aware_icp_factor_and_drift_walk_jacobians_match_finite_differences():
    """With a persistent error d_j (n's columns 6:9) the ICP residual's translation rows lose d_j;
    the Gauss-Markov factor d_j - rho d_i. Both against central differences on the 24-column tangent."""
    rng = np.random.default_rng(12)
    X = _states(rng, 2)
    X.n = rng.normal(size=(2, 9)) * 0.3
    Z = lie.se3_exp(rng.normal(size=(1, 6)))
    i, j, scan, drift = np.array([0]), np.array([1]), slice(15, 21), slice(21, 24)

    def f(Y):
        return residuals.pose_between_scan(Y.R[i], Y.p[i], Y.R[j], Y.p[j], Y.n[i, :6], Y.n[j, :6], Z, False, 24,
                                           scan, Y.n[j, 6:], drift)[0][0]

    def numeric(fn, node):
        cols = []
        for k in range(24):
            dx = np.zeros((2, 24))
            dx[node, k] = EPS
            cols.append((fn(_retract(X, dx, slice(15, 24))) - fn(_retract(X, -dx, slice(15, 24)))) / (2 * EPS))
        return np.stack(cols, -1)

    r, Ji, Jj = residuals.pose_between_scan(X.R[i], X.p[i], X.R[j], X.p[j], X.n[i, :6], X.n[j, :6], Z, True, 24,
                                            scan, X.n[j, 6:], drift)
    np.testing.assert_allclose(Ji[0], numeric(f, 0), atol=2e-6)
    np.testing.assert_allclose(Jj[0], numeric(f, 1), atol=2e-6)
    np.testing.assert_array_equal(Jj[0, 3:, 21:], -np.eye(3))
    without = residuals.pose_between_scan(X.R[i], X.p[i], X.R[j], X.p[j], X.n[i, :6], X.n[j, :6], Z, False)[0]
    np.testing.assert_allclose(r[0, 3:], without[0, 3:] - X.n[1, 6:], atol=1e-15)
    np.testing.assert_array_equal(r[0, :3], without[0, :3])  # rotation rows untouched
    rho = 0.8
    w, Wi, Wj = residuals.drift_walk(X.n[i, 6:], X.n[j, 6:], rho)
    np.testing.assert_allclose(w[0], X.n[1, 6:] - rho * X.n[0, 6:], atol=1e-15)
    g = lambda Y: residuals.drift_walk(Y.n[i, 6:], Y.n[j, 6:], rho, False)[0][0]  # noqa: E731
    np.testing.assert_allclose(Wi[0], numeric(g, 0)[:, 21:], atol=1e-8)
    np.testing.assert_allclose(Wj[0], numeric(g, 1)[:, 21:], atol=1e-8)


def _anisotropic(rng, n, d, scales):
    A = rng.normal(size=(n, d, d)) * 0.3 + np.eye(d)
    S = np.diag(scales)
    return S @ A @ np.swapaxes(A, 1, 2) @ S


def _graph(rng, n=8, outliers=()):
    truth = _states(rng, n)
    truth.bg[:], truth.ba[:] = truth.bg[0], truth.ba[0]
    T = truth.poses()
    i, j = np.arange(n - 1), np.arange(1, n)
    Z = np.linalg.inv(T[:-1]) @ T[1:] @ lie.se3_exp(rng.normal(size=(n - 1, 6)) * 0.01)
    for k in outliers:
        Z[k] = Z[k] @ lie.se3_exp(np.r_[0.3, 0, 0, 1.0, -0.5, 0.2])
    pose = PoseFactors(i, j, Z, _anisotropic(rng, n - 1, 6, [30, 30, 30, 3, 10, 1]))
    dR, dv, dp, dt, J, b_lin = _imu_measurement(rng, n - 1)
    # measurements consistent with the truth up to noise, so the optimum is near it
    dt = np.full(n - 1, 0.1)
    Rit = np.swapaxes(truth.R[:-1], 1, 2)
    d_b = truth.bias[:-1] - b_lin
    dRc = Rit @ truth.R[1:] @ lie.so3_exp(rng.normal(size=(n - 1, 3)) * 0.01)
    dR = dRc @ lie.so3_exp(-np.einsum("eij,ej->ei", J[:, :3, :3], d_b[:, :3]))
    dv = np.einsum("eij,ej->ei", Rit, truth.v[1:] - truth.v[:-1] - G * 0.1) - np.einsum("eij,ej->ei", J[:, 3:6], d_b)
    dp = np.einsum("eij,ej->ei", Rit, truth.p[1:] - truth.p[:-1] - truth.v[:-1] * 0.1 - 0.5 * G * 0.01) \
        - np.einsum("eij,ej->ei", J[:, 6:9], d_b)
    imu = ImuFactors(i, j, dR, dv, dp, dt, _anisotropic(rng, n - 1, 9, [100, 100, 100, 10, 10, 10, 30, 30, 30]),
                     J, b_lin)
    bias = BiasFactors(i, j, np.tile(np.eye(6) * 1e4, (n - 1, 1, 1)))
    prior = Prior(truth.R[0], truth.p[0], truth.v[0], np.eye(9) * 1e6, 0, truth.bias[0], np.eye(6) * 1e2)
    t = np.arange(n, dtype=np.int64) * 100_000_000
    return t, truth, pose, imu, bias, prior


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
def test_robust_cost_has_zero_gradient_at_the_solution(kernel):
    """At what LM returns, the numeric gradient of the robust cost (graph_cost: rho itself, not
    the IRLS weights) vanishes; a wrong weight (e.g. a squared Cauchy weight) converges elsewhere."""
    rng = np.random.default_rng(2)
    t, truth, pose, imu, bias, prior = _graph(rng, outliers=(2, 5))
    init = _retract(truth, rng.normal(size=(len(truth), 15)) * 0.02)
    res = solve_chain(t, init, pose, imu, prior, bias_factors=bias, robust=kernel, robust_scale=1.0,
                      gravity=G, max_iterations=100, rel_tol=1e-14)
    assert res.converged

    def cost(X):
        return graph_cost(X, pose, imu, prior, kernel, 1.0, G, bias)[0]

    def grad(X):
        return np.concatenate([_numeric(lambda Y: np.array([cost(Y)]), X, k)[0] for k in range(len(X))])

    g_opt, g_init = grad(res.states), grad(init)
    assert np.abs(g_opt).max() < 1e-6 * np.abs(g_init).max()
    if kernel != "none":  # the kernel matters here: the least-squares optimum is not the robust one
        ls = solve_chain(t, init, pose, imu, prior, bias_factors=bias, gravity=G, max_iterations=100, rel_tol=1e-14)
        assert np.abs(ls.states.p - res.states.p).max() > 1e-3


def test_converged_is_false_when_lm_gives_up(monkeypatch):
    rng = np.random.default_rng(3)
    t, truth, pose, imu, bias, prior = _graph(rng)
    ok = solve_chain(t, truth, pose, imu, prior, bias_factors=bias, gravity=G, max_iterations=50)
    assert ok.converged
    init = _retract(truth, rng.normal(size=(len(truth), 15)) * 0.2)
    res = solve_chain(t, init, pose, imu, prior, bias_factors=bias, gravity=G, max_iterations=1)
    assert res.iterations == 1 and not res.converged  # out of iterations is not convergence
    # every trial point non-finite (as when a step overflows): LM damps past its cap and gives up
    from kiss_imu.graph import lm

    retract = lm._retract
    monkeypatch.setattr(lm, "_retract", lambda X, dx, *a: retract(X, dx * np.nan, *a))
    res = solve_chain(t, init, pose, imu, prior, bias_factors=bias, gravity=G, max_iterations=50)
    assert res.iterations == 1 and res.cost == res.cost_initial and not res.converged
