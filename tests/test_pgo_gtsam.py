"""The pose-graph solver against gtsam's LM (ImuFactor + BetweenFactorPose3), same covariances."""

import gtsam  # test oracle (requirements-dev.txt)
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X

from kiss_imu import lie
from kiss_imu.graph import ImuFactors, PoseFactors, Prior, States, solve_chain
from kiss_imu.imu import preintegrate, propagate

G = np.array([0.0, 0.0, -9.81])
NOISE = 5e-4  # ICP noise: gtsam's IMU error differs from eq. 6 at second order in the residuals


def _random_problem(rng, n, imu_steps=20, h=0.005):
    """Random IMU per edge (fixed axis per edge so gtsam's tangent integrator is exact),
    true states propagated with it (eq. 4), ICP = true relative pose * small noise."""
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setIntegrationCovariance(np.eye(3) * 1e-12)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setAccelerometerCovariance(np.eye(3) * 1e-4)
    pims, dR, dv, dp, dt = [], [], [], [], []
    for _ in range(n - 1):
        axis = rng.normal(size=3)
        w = axis / np.linalg.norm(axis) * rng.uniform(-1, 1, (imu_steps, 1))
        a = rng.normal(size=(imu_steps, 3)) + [0, 0, 9.81]
        pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
        for k in range(imu_steps):
            pim.integrateMeasurement(a[k], w[k], h)
        pre = preintegrate(w[None], a[None], np.full((1, imu_steps), h), np.ones((1, imu_steps), bool)).numpy()
        pims.append(pim)
        dR.append(pre.dR[0]), dv.append(pre.dv[0]), dp.append(pre.dp[0]), dt.append(pre.dt_total[0])
    dR, dv, dp, dt = map(np.array, (dR, dv, dp, dt))
    R = [lie.so3_exp(rng.normal(size=3))]
    p, v = [rng.normal(size=3)], [rng.normal(size=3)]
    for k in range(n - 1):
        class P: pass
        P.dR, P.dv, P.dp, P.dt_total = dR[k:k + 1], dv[k:k + 1], dp[k:k + 1], dt[k:k + 1]
        Rj, vj, pj = (x.numpy()[0] for x in propagate(R[-1][None], v[-1][None], p[-1][None], P, g=G))
        R.append(Rj), v.append(vj), p.append(pj)
    truth = States(np.array(R), np.array(p), np.array(v))
    T = truth.poses()
    Z = np.linalg.inv(T[:-1]) @ T[1:] @ lie.se3_exp(rng.normal(size=(n - 1, 6)) * NOISE)
    icp_cov = []
    for _ in range(n - 1):
        A = rng.normal(size=(6, 6))
        icp_cov.append(A @ A.T * 1e-6 + np.eye(6) * 1e-6)
    return truth, pims, (dR, dv, dp, dt), Z, np.array(icp_cov)


def _gtsam_solve(truth, pims, Z, icp_cov, init, prior_cov):
    n = len(truth)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(truth.poses()[0]),
                                     gtsam.noiseModel.Gaussian.Covariance(prior_cov[:6, :6])))
    graph.add(gtsam.PriorFactorVector(V(0), truth.v[0], gtsam.noiseModel.Gaussian.Covariance(prior_cov[6:, 6:])))
    graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                            gtsam.noiseModel.Isotropic.Sigma(6, 1e-10)))
    for k in range(n - 1):
        graph.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(0), pims[k]))
        graph.add(gtsam.BetweenFactorPose3(X(k), X(k + 1), gtsam.Pose3(Z[k]),
                                           gtsam.noiseModel.Gaussian.Covariance(icp_cov[k])))
    values = gtsam.Values()
    for k in range(n):
        values.insert(X(k), gtsam.Pose3(init.poses()[k]))
        values.insert(V(k), init.v[k])
    values.insert(B(0), gtsam.imuBias.ConstantBias())
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(1e-15)
    lm.setAbsoluteErrorTol(1e-15)
    lm.setMaxIterations(100)
    res = gtsam.LevenbergMarquardtOptimizer(graph, values, lm).optimize()
    Rs = np.array([res.atPose3(X(k)).rotation().matrix() for k in range(n)])
    ps = np.array([res.atPose3(X(k)).translation() for k in range(n)])
    vs = np.array([res.atVector(V(k)) for k in range(n)])
    return States(Rs, ps, vs)


def _our_imu_info(pims, dR):
    """gtsam's ImuFactor error is, to first order, [r_R, dR^T r_p, dR^T r_v] of ours with
    covariance preintMeasCov ([rot, pos, vel]); the same cost in our residuals has
    information M^T C^-1 M."""
    info = []
    for pim, d in zip(pims, dR):
        M = np.zeros((9, 9))
        M[0:3, 0:3] = np.eye(3)
        M[3:6, 6:9] = d.T   # gtsam pos <- our r_p
        M[6:9, 3:6] = d.T   # gtsam vel <- our r_v
        info.append(M.T @ np.linalg.inv(pim.preintMeasCov()) @ M)
    return np.array(info)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_gtsam_levenberg_marquardt(seed):
    rng = np.random.default_rng(seed)
    n = 30
    truth, pims, (dR, dv, dp, dt), Z, icp_cov = _random_problem(rng, n)
    init = States(truth.R @ lie.so3_exp(rng.normal(size=(n, 3)) * 0.02),
                  truth.p + rng.normal(size=(n, 3)) * 0.05, truth.v + rng.normal(size=(n, 3)) * 0.05)
    prior_cov = np.diag([1e-6] * 3 + [1e-4] * 3 + [1e-4] * 3)  # gtsam order: rot, trans | vel
    ref = _gtsam_solve(truth, pims, Z, icp_cov, init, prior_cov)
    pc = np.zeros((9, 9))  # ours [rot, vel, pos]
    pc[0:3, 0:3], pc[6:9, 6:9], pc[3:6, 3:6] = prior_cov[:3, :3], prior_cov[3:6, 3:6], prior_cov[6:, 6:]
    i, j = np.arange(n - 1), np.arange(1, n)
    res = solve_chain(
        np.arange(n, dtype=np.int64) * 100_000_000, init,
        PoseFactors(i, j, Z, np.linalg.inv(icp_cov)),
        ImuFactors(i, j, dR, dv, dp, dt, _our_imu_info(pims, dR)),
        Prior(truth.R[0], truth.p[0], truth.v[0], np.linalg.inv(pc)),
        gravity=G, max_iterations=50)
    assert res.converged and res.cost < res.cost_initial
    # The solution moved far from the initial guess and landed on gtsam's, to 1e-6.
    assert np.abs(res.states.p - init.p).max() > 1e-2
    np.testing.assert_allclose(res.states.p, ref.p, atol=1e-6)
    np.testing.assert_allclose(res.states.v, ref.v, atol=1e-6)
    rot_gap = lie.so3_log(np.swapaxes(ref.R, 1, 2) @ res.states.R)
    assert np.abs(rot_gap).max() < 1e-6


def _bias_problem(rng, n, imu_steps=20, h=0.005):
    """As _random_problem, with per-node biases (a small random walk) in the measurements:
    gyro/acc of edge k carry node k's bias; gtsam and ours preintegrate at zero bias."""
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setIntegrationCovariance(np.eye(3) * 1e-12)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setAccelerometerCovariance(np.eye(3) * 1e-4)
    b = np.cumsum(rng.normal(size=(n, 6)) * np.r_[[2e-4] * 3, [2e-3] * 3], 0) + np.r_[[1e-3] * 3, [1e-2] * 3]
    pims, meas, truth_rel = [], [], []
    for k in range(n - 1):
        axis = rng.normal(size=3)
        w = axis / np.linalg.norm(axis) * rng.uniform(-1, 1, (imu_steps, 1))
        a = rng.normal(size=(imu_steps, 3)) + [0, 0, 9.81]
        wm, am = w + b[k, :3], a + b[k, 3:]
        pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
        for s in range(imu_steps):
            pim.integrateMeasurement(am[s], wm[s], h)
        pims.append(pim)
        meas.append(preintegrate(wm[None], am[None], np.full((1, imu_steps), h), np.ones((1, imu_steps), bool),
                                 jacobians=True).numpy())
        truth_rel.append(preintegrate(w[None], a[None], np.full((1, imu_steps), h),
                                      np.ones((1, imu_steps), bool)).numpy())
    R, p, v = [lie.so3_exp(rng.normal(size=3))], [rng.normal(size=3)], [rng.normal(size=3)]
    for k in range(n - 1):
        Rj, vj, pj = (x.numpy()[0] for x in propagate(R[-1][None], v[-1][None], p[-1][None], truth_rel[k], g=G))
        R.append(Rj), v.append(vj), p.append(pj)
    truth = States(np.array(R), np.array(p), np.array(v), b[:, :3], b[:, 3:])
    T = truth.poses()
    # 10x less ICP noise than above: the two IMU errors differ at second order in the residuals,
    # and weakly observed biases amplify that difference
    Z = np.linalg.inv(T[:-1]) @ T[1:] @ lie.se3_exp(rng.normal(size=(n - 1, 6)) * NOISE * 0.1)
    cat = lambda name: np.concatenate([getattr(m, name) for m in meas])  # noqa: E731
    pre = type(meas[0])(*(cat(k) for k in ("dR", "dv", "dp", "dt_total")), None, cat("J_bias"),
                        np.zeros((n - 1, 6)))
    return truth, pims, pre, Z


def test_bias_aware_graph_matches_gtsam_imu_and_bias_between_factors():
    """Bias states: our bias-aware IMU factor, bias random walk and bias prior against gtsam's
    ImuFactor (first-order bias correction) + BetweenFactorConstantBias on a few hundred nodes;
    the same optimum to 1e-6, far from the initial guess, with the biases recovered."""
    from gtsam.symbol_shorthand import B as Bk
    from gtsam.symbol_shorthand import X as X_
    from kiss_imu.graph import BiasFactors

    rng = np.random.default_rng(7)
    n = 300
    truth, pims, pre, Z = _bias_problem(rng, n)
    icp_cov = np.eye(6) * (0.1 * NOISE) ** 2  # the edges' own noise: the biases become observable
    walk_cov = np.diag([(2e-4) ** 2] * 3 + [(2e-3) ** 2] * 3)  # ours [b_g, b_a]
    bias_prior_cov = np.diag([1e-4] * 3 + [1e-2] * 3)
    prior_cov = np.diag([1e-6] * 3 + [1e-4] * 3 + [1e-4] * 3)  # gtsam order: rot, trans | vel
    swap = [3, 4, 5, 0, 1, 2]  # gtsam's ConstantBias vector is [acc, gyro]
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(truth.poses()[0]),
                                     gtsam.noiseModel.Gaussian.Covariance(prior_cov[:6, :6])))
    graph.add(gtsam.PriorFactorVector(V(0), truth.v[0], gtsam.noiseModel.Gaussian.Covariance(prior_cov[6:, 6:])))
    graph.add(gtsam.PriorFactorConstantBias(Bk(0), gtsam.imuBias.ConstantBias(),
                                            gtsam.noiseModel.Gaussian.Covariance(bias_prior_cov[np.ix_(swap, swap)])))
    for k in range(n - 1):
        graph.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), Bk(k), pims[k]))
        graph.add(gtsam.BetweenFactorPose3(X(k), X(k + 1), gtsam.Pose3(Z[k]),
                                           gtsam.noiseModel.Gaussian.Covariance(icp_cov)))
        graph.add(gtsam.BetweenFactorConstantBias(Bk(k), Bk(k + 1), gtsam.imuBias.ConstantBias(),
                                                  gtsam.noiseModel.Gaussian.Covariance(walk_cov[np.ix_(swap, swap)])))
    init = States(truth.R @ lie.so3_exp(rng.normal(size=(n, 3)) * 0.02), truth.p + rng.normal(size=(n, 3)) * 0.05,
                  truth.v + rng.normal(size=(n, 3)) * 0.05)  # biases start at zero
    pc = np.zeros((9, 9))
    pc[0:3, 0:3], pc[6:9, 6:9], pc[3:6, 3:6] = prior_cov[:3, :3], prior_cov[3:6, 3:6], prior_cov[6:, 6:]
    i, j = np.arange(n - 1), np.arange(1, n)
    res = solve_chain(
        np.arange(n, dtype=np.int64) * 100_000_000, init,
        PoseFactors(i, j, Z, np.tile(np.linalg.inv(icp_cov), (n - 1, 1, 1))),
        ImuFactors.from_preintegrated(i, j, pre, _our_imu_info(pims, pre.dR)),
        Prior(truth.R[0], truth.p[0], truth.v[0], np.linalg.inv(pc), 0, np.zeros(6), np.linalg.inv(bias_prior_cov)),
        bias_factors=BiasFactors(i, j, np.tile(np.linalg.inv(walk_cov), (n - 1, 1, 1))),
        gravity=G, max_iterations=50, rel_tol=1e-14)
    assert res.converged
    assert np.abs(res.states.p - init.p).max() > 1e-2
    # gtsam's LM creeps along this chain's drift valley (1000 iterations do not converge from the
    # initial guess), so it is run from both starts: from the guess it ends no lower than ours, and
    # from our solution it finds nothing lower and stays within 1e-6 of it.
    def gtsam_from(X, iterations):
        vals = gtsam.Values()
        for k in range(n):
            vals.insert(X_(k), gtsam.Pose3(X.poses()[k]))
            vals.insert(V(k), X.v[k])
            vals.insert(Bk(k), gtsam.imuBias.ConstantBias(X.ba[k], X.bg[k]))
        lm = gtsam.LevenbergMarquardtParams()
        lm.setRelativeErrorTol(1e-15)
        lm.setAbsoluteErrorTol(1e-15)
        lm.setMaxIterations(iterations)
        return vals, gtsam.LevenbergMarquardtOptimizer(graph, vals, lm).optimize()

    vals, from_guess = gtsam_from(init, 100)
    ours, from_ours = gtsam_from(res.states, 100)
    assert graph.error(ours) <= graph.error(from_guess)
    assert graph.error(from_ours) > (1 - 1e-6) * graph.error(ours)  # the two IMU errors differ at second order
    ref_p = np.array([from_ours.atPose3(X_(k)).translation() for k in range(n)])
    ref_R = np.array([from_ours.atPose3(X_(k)).rotation().matrix() for k in range(n)])
    ref_b = np.array([from_ours.atConstantBias(Bk(k)).vector()[swap] for k in range(n)])
    np.testing.assert_allclose(res.states.p, ref_p, atol=1e-6)
    np.testing.assert_allclose(res.states.bias, ref_b, atol=1e-6)
    assert np.abs(lie.so3_log(np.swapaxes(ref_R, 1, 2) @ res.states.R)).max() < 1e-6
    # and both recover the gyro bias the measurements carry (bias-free graphs cannot)
    assert np.abs(res.states.bg - truth.bg).mean() < 0.2 * np.abs(truth.bg).mean()
