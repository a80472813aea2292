"""Pose-graph solver: recovery of a simulated trajectory, consistency, modes, bad input."""

import numpy as np
import pytest

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph import (ImuFactors, PoseFactors, Prior, States, graph_cost, initial_states,
                            relative_poses, solve_chain)

G = np.array([0.0, 0.0, -9.81])
SIG_ICP = np.array([2e-3] * 3 + [2e-2] * 3)        # rot, trans
SIG_IMU = np.array([5e-4] * 3 + [3e-3] * 3 + [3e-4] * 3)  # rot, vel, pos (a 0.1 s MEMS interval)


def _truth(n, h=0.1):
    t = np.arange(n) * h
    p = np.stack([3 * np.sin(0.3 * t), 2 * np.sin(0.2 * t) + t, 0.2 * np.sin(t)], 1)
    v = np.stack([0.9 * np.cos(0.3 * t), 0.4 * np.cos(0.2 * t) + 1, 0.2 * np.cos(t)], 1)
    R = lie.so3_exp(np.stack([0.1 * np.sin(t), 0.2 * np.cos(0.5 * t), 0.3 * t], 1))
    return (t * 1e9).round().astype(np.int64), States(R, p, v)


def _edges(rng, X, h, sig_icp=SIG_ICP, sig_imu=SIG_IMU):
    n = len(X)
    i, j = np.arange(n - 1), np.arange(1, n)
    Z = relative_poses(X) @ lie.se3_exp(rng.normal(size=(n - 1, 6)) * sig_icp)
    Rit = np.swapaxes(X.R[i], 1, 2)
    dt = np.full(n - 1, h)
    dR = Rit @ X.R[j] @ lie.so3_exp(rng.normal(size=(n - 1, 3)) * sig_imu[:3])
    dv = np.einsum("eab,eb->ea", Rit, X.v[j] - X.v[i] - G * h) + rng.normal(size=(n - 1, 3)) * sig_imu[3:6]
    dp = np.einsum("eab,eb->ea", Rit, X.p[j] - X.p[i] - X.v[i] * h - 0.5 * G * h * h) \
        + rng.normal(size=(n - 1, 3)) * sig_imu[6:]
    pose = PoseFactors(i.copy(), j.copy(), Z, np.tile(np.diag(sig_icp ** -2.0), (n - 1, 1, 1)))
    imu = ImuFactors(i, j, dR, dv, dp, dt, np.tile(np.diag(sig_imu ** -2.0), (n - 1, 1, 1)))
    return pose, imu


def _edge_err(Y, X):
    """Per-edge relative translation error of states Y against the truth X."""
    return np.linalg.norm(relative_poses(Y)[:, :3, 3] - relative_poses(X)[:, :3, 3], axis=1)


def _prior(X, sig=1e-4):
    return Prior(X.R[0], X.p[0], X.v[0], np.eye(9) / sig ** 2)


def _perturb(rng, X, s=0.05):
    return States(X.R @ lie.so3_exp(rng.normal(size=(len(X), 3)) * s),
                  X.p + rng.normal(size=(len(X), 3)) * s, X.v + rng.normal(size=(len(X), 3)) * s)


def test_recovers_trajectory_and_is_statistically_consistent():
    rng = np.random.default_rng(20)
    n, h = 300, 0.1
    t, X = _truth(n, h)
    pose, imu = _edges(rng, X, h)
    res = solve_chain(t, _perturb(rng, X), pose, imu, _prior(X), gravity=G)
    assert res.converged
    err = np.linalg.norm(res.states.p - X.p, axis=1)
    # ICP alone (dead-reckoned chain) drifts; the fused estimate is much closer to the truth.
    Tc = [X.poses()[0]]
    for Z in pose.T:
        Tc.append(Tc[-1] @ Z)
    icp_err = np.linalg.norm(np.array(Tc)[:, :3, 3] - X.p, axis=1)
    assert err.mean() < 0.5 * icp_err.mean()
    # Per edge (what the pseudo-labels use) the fused relative poses beat the ICP measurements
    # by far: the IMU's position delta is ten times more precise.
    icp_edge = np.linalg.norm(pose.T[:, :3, 3] - relative_poses(X)[:, :3, 3], axis=1)
    assert _edge_err(res.states, X).mean() < 0.2 * icp_edge.mean()
    assert np.abs(lie.so3_log(np.swapaxes(X.R, 1, 2) @ res.states.R)).max() < 0.02
    # At the optimum 2*cost is chi^2 with (#residuals - #unknowns) = 6(n-1) degrees of freedom.
    dof = 15 * (n - 1) + 9 - 9 * n
    assert abs(2 * res.cost - dof) < 4 * np.sqrt(2 * dof)
    # The minimum is below the cost of the truth itself (it is the least-squares optimum).
    assert res.cost <= graph_cost(X, pose, imu, _prior(X), gravity=G)[0]


def test_gradient_is_zero_at_the_solution():
    """An independent check of the analytic Jacobians: perturbing any node along any
    tangent direction raises the cost to second order only."""
    rng = np.random.default_rng(21)
    n, h = 12, 0.1
    t, X = _truth(n, h)
    pose, imu = _edges(rng, X, h)
    res = solve_chain(t, _perturb(rng, X), pose, imu, _prior(X), gravity=G, max_iterations=50)
    c0 = res.cost
    eps = 1e-5
    for k in (0, 5, n - 1):
        for a in range(9):
            d = np.zeros((n, 9))
            d[k, a] = eps
            cs = []
            for sgn in (1, -1):
                Y = res.states
                Rn = Y.R @ lie.so3_exp(sgn * d[:, :3])
                pn = Y.p + np.einsum("nij,nj->ni", Y.R, sgn * d[:, 3:6])
                cs.append(graph_cost(States(Rn, pn, Y.v + sgn * d[:, 6:]), pose, imu, _prior(X), gravity=G)[0])
            grad = (cs[0] - cs[1]) / (2 * eps)
            curv = (cs[0] + cs[1] - 2 * c0) / eps ** 2
            assert curv > 0
            # Newton's distance to the minimum along this direction: numerically zero.
            assert abs(grad) / curv < 1e-9, (k, a, grad, curv)


def test_first_step_is_gauss_newton_along_a_drift_mode():
    """lambda_initial = 0 (the default) tries the undamped step first. Started from the optimum bent
    by a slow yaw drift (the low-curvature mode of a chain), one undamped iteration removes nearly
    all of the excess cost; a first step damped at 1e-5 of diag(H), the former default, leaves 10x
    more of it."""
    rng = np.random.default_rng(22)
    n, h = 300, 0.1
    t, X = _truth(n, h)
    pose, imu = _edges(rng, X, h)
    ref = solve_chain(t, _perturb(rng, X, 0.01), pose, imu, _prior(X), gravity=G, max_iterations=50,
                      rel_tol=1e-15)
    Y = ref.states
    Rz = lie.so3_exp(np.outer(0.01 * np.arange(n) / n, [0.0, 0.0, 1.0]))  # yaw growing to 0.01 rad
    start = States(Rz @ Y.R, np.einsum("nij,nj->ni", Rz, Y.p - Y.p[0]) + Y.p[0],
                   np.einsum("nij,nj->ni", Rz, Y.v))
    excess0 = graph_cost(start, pose, imu, _prior(X), gravity=G)[0] - ref.cost
    assert excess0 > 0
    left = {}
    for lam in (None, 0.0, 1e-5):
        kw = {} if lam is None else {"lambda_initial": lam}
        r = solve_chain(t, start, pose, imu, _prior(X), gravity=G, max_iterations=1, **kw)
        left[lam] = (r.cost - ref.cost) / excess0
    assert left[None] == left[0.0]  # the default is the undamped start
    assert 0 <= left[0.0] < 1e-3
    assert left[1e-5] > 10 * left[0.0]


def test_windowed_mode_recovers_too():
    rng = np.random.default_rng(22)
    n, h = 200, 0.1
    t, X = _truth(n, h)
    pose, imu = _edges(rng, X, h)
    full = solve_chain(t, _perturb(rng, X, 0.01), pose, imu, _prior(X), gravity=G)
    win = solve_chain(t, _perturb(rng, X, 0.01), pose, imu, _prior(X), gravity=G, window=20)
    assert win.windows == len(range(0, n - 1, 19))
    e_full, e_win = _edge_err(full.states, X).mean(), _edge_err(win.states, X).mean()
    icp_edge = np.linalg.norm(pose.T[:, :3, 3] - relative_poses(X)[:, :3, 3], axis=1).mean()
    # Windows lose the later edges' information on earlier nodes: per edge close to the batch
    # solution and far better than ICP; the first window is the batch problem restricted.
    assert e_full <= 1.01 * e_win and e_win < 0.5 * icp_edge
    assert win.converged
    # scan-error states are not windowed: refused, not solved with a boundary scan factor twice
    from kiss_imu.graph.factors import ScanFactors
    scan = ScanFactors(np.arange(n), np.broadcast_to(np.eye(6) * 1e4, (n, 6, 6)).copy())
    with pytest.raises(InputError, match=r"window = 20 with scan factors; windowed solves do not support scan"):
        solve_chain(t, X.copy(), pose, imu, _prior(X), gravity=G, window=20, scan_factors=scan)


def test_huber_kernel_resists_a_gross_icp_outlier():
    rng = np.random.default_rng(23)
    n, h = 100, 0.1
    t, X = _truth(n, h)
    pose, imu = _edges(rng, X, h)
    pose.T[40] = pose.T[40] @ lie.se3_exp(np.array([0.3, 0, 0, 1.0, -0.5, 0.2]))  # a failed registration
    plain = solve_chain(t, X.copy(), pose, imu, _prior(X), gravity=G)
    huber = solve_chain(t, X.copy(), pose, imu, _prior(X), gravity=G, robust="huber", robust_scale=2.0)
    cauchy = solve_chain(t, X.copy(), pose, imu, _prior(X), gravity=G, robust="cauchy", robust_scale=2.0)
    e_plain, e_huber, e_cauchy = (_edge_err(r.states, X)[40] for r in (plain, huber, cauchy))
    assert e_plain > 0.01  # the outlier does pull the least-squares solution
    # Both bound the outlier's pull; what is left is the IMU-only precision of that edge.
    assert e_huber < 0.6 * e_plain and e_cauchy < 0.6 * e_plain


def test_initialisation_from_gravity_static_and_moving():
    from kiss_imu.imu import Preintegrated
    rng = np.random.default_rng(24)
    n, h = 60, 0.1
    t, X = _truth(n, h)  # moving from the first node
    _, imu = _edges(rng, X, h, sig_imu=np.zeros(9) + 1e-12)
    T = relative_poses(X)
    pre = Preintegrated(imu.dR, imu.dv, imu.dp, imu.dt)
    init = initial_states(t, T, np.ones(n - 1, bool), pre, gravity=G, duration=1.0)
    # Roll and pitch are observable from gravity: the world z axis in the body agrees.
    z_true = np.swapaxes(X.R, 1, 2)[:, :, 2]
    z_init = np.swapaxes(init.R, 1, 2)[:, :, 2]
    ang = np.arccos(np.clip((z_true * z_init).sum(1), -1, 1))
    assert ang.max() < 0.01  # finite-difference velocities are the only error
    # A missing ICP edge is bridged by the IMU: its rotation exactly (the IMU is exact here), its
    # position to 1.1 mm (the velocity is a finite difference); a constant-velocity bridge that
    # ignored the IMU would be 2.2 mm off.
    ok = np.ones(n - 1, bool)
    ok[30] = False
    init2 = initial_states(t, T, ok, pre, gravity=G, duration=1.0)
    np.testing.assert_allclose(init2.R[31], init.R[31], atol=1e-9)
    assert np.linalg.norm(init2.p[31] - init.p[31]) < 1.6e-3


def _small():
    rng = np.random.default_rng(25)
    t, X = _truth(10, 0.1)
    pose, imu = _edges(rng, X, 0.1)
    return t, X, pose, imu


@pytest.mark.parametrize("corrupt, match", [
    (lambda p, i, pr: p.info.__setitem__((3, 0, 0), np.nan), "ICP factors: information of factor 3 contains NaN"),
    (lambda p, i, pr: i.info.__setitem__((2, 4, 4), -1.0), "IMU factors: information of factor 2 is not positive definite"),
    (lambda p, i, pr: i.info.__setitem__((1, 0, 1), 5.0), "IMU factors: information of factor 1 is not symmetric"),
    (lambda p, i, pr: p.T.__setitem__((5, 0, 3), np.inf), "ICP factors: T has NaN/inf at factor 5"),
    (lambda p, i, pr: i.dt.__setitem__(4, 0.2), "IMU factor 4 integrates 0.200000000 s"),
    (lambda p, i, pr: i.j.__setitem__(0, 0), "IMU factors 0 connects nodes 0 -> 0"),
])
def test_rejects_inconsistent_input(corrupt, match):
    t, X, pose, imu = _small()
    prior = _prior(X)
    corrupt(pose, imu, prior)
    with pytest.raises(InputError, match=match):
        solve_chain(t, X, pose, imu, prior, gravity=G)


def test_rejects_bias_and_scan_factors_on_missing_nodes():
    from kiss_imu.graph.factors import BiasFactors, ScanFactors
    t, X, pose, imu = _small()
    n = len(t)
    eye = np.broadcast_to(np.eye(6), (n - 1, 6, 6)).copy()
    bias = BiasFactors(np.arange(n - 1), np.arange(1, n), eye)
    bias.j[3] = n
    with pytest.raises(InputError, match=rf"bias factors 3 connects nodes 3 -> {n}; expected two different nodes"):
        solve_chain(t, X, pose, imu, _prior(X), bias_factors=bias, gravity=G)
    for node, match in ((np.r_[np.arange(n - 1), -1], rf"scan factor {n - 1} is on node -1; expected a node in \[0, {n}\)"),
                        (np.r_[np.arange(n - 1), 2], "node 2 has 2 scan factors; expected at most one per node")):
        scans = ScanFactors(node, np.broadcast_to(np.eye(6), (n, 6, 6)).copy())
        with pytest.raises(InputError, match=match):
            solve_chain(t, X, pose, imu, _prior(X), scan_factors=scans, gravity=G)


def test_requires_prior_and_valid_kernel():
    t, X, pose, imu = _small()
    with pytest.raises(InputError, match="no prior"):
        solve_chain(t, X, pose, imu, None)
    with pytest.raises(InputError, match="robust kernel 'tukey'"):
        solve_chain(t, X, pose, imu, _prior(X), robust="tukey")


def test_non_chain_edges_use_the_sparse_path():
    """An extra edge 0 -> 5 leaves the band: the sparse LU must give the same answer as
    the banded path would on the same normal equations (checked by optimality: chi^2)."""
    rng = np.random.default_rng(26)
    n, h = 40, 0.1
    t, X = _truth(n, h)
    pose, imu = _edges(rng, X, h)
    extra = relative_poses(X, [0], [5]) @ lie.se3_exp(rng.normal(size=(1, 6)) * SIG_ICP)
    pose2 = PoseFactors(np.r_[pose.i, 0], np.r_[pose.j, 5], np.concatenate([pose.T, extra]),
                        np.concatenate([pose.info, pose.info[:1]]))
    res = solve_chain(t, X.copy(), pose2, imu, _prior(X), gravity=G)
    assert res.converged
    assert res.cost <= graph_cost(X, pose2, imu, _prior(X), gravity=G)[0]
    assert np.linalg.norm(res.states.p - X.p, axis=1).max() < 0.05
