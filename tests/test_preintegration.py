"""Preintegration (eq. 3), propagation (eq. 4) and interval cutting against closed forms and gtsam."""

import numpy as np
import pytest
import torch

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.imu import cut_intervals, preintegrate, propagate

G = np.array([0.0, 0.0, -9.81])


def _closed_form(w, a, t):
    """Exact dR, dv, dp for constant body rate w and constant specific force a over t."""
    th = np.linalg.norm(w)
    N = lie.hat(w / th)
    N2 = N @ N
    dR = np.eye(3) + np.sin(th * t) * N + (1 - np.cos(th * t)) * N2
    dv = (t * np.eye(3) + (1 - np.cos(th * t)) / th * N + (t - np.sin(th * t) / th) * N2) @ a
    dp = (t * t / 2 * np.eye(3) + (t / th - np.sin(th * t) / th ** 2) * N
          + (t * t / 2 - (1 - np.cos(th * t)) / th ** 2) * N2) @ a
    return dR, dv, dp


def _const(w, a, rate, T):
    K = int(round(rate * T))
    ones = np.ones((1, K, 1))
    return preintegrate(ones * w, ones * a, np.full((1, K), T / K), np.ones((1, K), bool)).numpy()


def test_constant_rate_and_acceleration_closed_form():
    w, a, T = np.array([0.4, -1.1, 0.7]), np.array([1.5, -0.3, 9.0]), 0.5
    dR, dv, dp = _closed_form(w, a, T)
    errs = []
    for rate in (100, 200, 400, 800):
        pre = _const(w, a, rate, T)
        np.testing.assert_allclose(pre.dR[0], dR, atol=1e-13)  # rotation exact at any rate
        assert abs(pre.dt_total[0] - T) < 1e-15
        errs.append((np.linalg.norm(pre.dv[0] - dv), np.linalg.norm(pre.dp[0] - dp)))
    errs = np.array(errs)
    # Zero-order hold with the rotation at the step start is a first-order integrator:
    # doubling the rate halves the error (ratio -> 2).
    ratios = errs[:-1] / errs[1:]
    np.testing.assert_allclose(ratios, 2.0, rtol=0.02)
    assert errs[-1, 0] < 5e-3 and errs[-1, 1] < 1e-3


def test_static_imu_gives_no_velocity():
    rng = np.random.default_rng(3)
    R0 = lie.so3_exp(rng.normal(size=3))
    K = 40
    f = R0.T @ -G  # specific force of a body at rest
    pre = preintegrate(np.zeros((1, K, 3)), np.tile(f, (1, K, 1)), np.full((1, K), 0.005), np.ones((1, K), bool))
    R1, v1, p1 = propagate(R0[None], np.zeros((1, 3)), np.ones((1, 3)), pre, g=G)
    np.testing.assert_allclose(v1.numpy(), 0, atol=1e-13)
    np.testing.assert_allclose(p1.numpy(), 1, atol=1e-13)
    np.testing.assert_allclose(R1.numpy()[0], R0, atol=1e-15)


def test_purely_rotating_imu_at_rest_gives_no_velocity():
    """Spinning in place: the body sees f_k = R_k^T (-g); using the rotation at the step start
    cancels gravity exactly, using R_{k+1} (the known pitfall) would not."""
    rng = np.random.default_rng(4)
    R0 = lie.so3_exp(rng.normal(size=3))
    w = np.array([0.8, -0.5, 1.7])
    K, h = 100, 0.005
    Rk = R0 @ lie.so3_exp(np.arange(K)[:, None] * h * w)
    f = np.einsum("kji,j->ki", Rk, -G)
    pre = preintegrate(np.tile(w, (1, K, 1)), f[None], np.full((1, K), h), np.ones((1, K), bool))
    R1, v1, p1 = propagate(R0[None], np.zeros((1, 3)), np.zeros((1, 3)), pre, g=G)
    np.testing.assert_allclose(v1.numpy(), 0, atol=1e-12)
    np.testing.assert_allclose(p1.numpy(), 0, atol=1e-12)
    # The pitfall's velocity error is far from zero: the test can tell the two apart.
    Rk1 = R0 @ lie.so3_exp(np.arange(1, K + 1)[:, None] * h * w)
    bad = (np.einsum("kij,kj->i", Rk1, f) + G * K) * h
    assert np.linalg.norm(bad) > 1e-2


def test_propagate_matches_world_integration():
    """Eq. 4 equals integrating the same held measurements directly in the world frame."""
    rng = np.random.default_rng(5)
    K, h = 30, 0.004
    w, a = rng.normal(size=(K, 3)), rng.normal(size=(K, 3)) * 4
    R, v, p = lie.so3_exp(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
    pre = preintegrate(w[None], a[None], np.full((1, K), h), np.ones((1, K), bool))
    Rj, vj, pj = (x.numpy()[0] for x in propagate(R[None], v[None], p[None], pre, g=G))
    for k in range(K):
        acc_w = R @ a[k] + G  # gravity with the same (start-of-step) rotation
        p = p + v * h + 0.5 * acc_w * h * h
        v = v + acc_w * h
        R = R @ lie.so3_exp(w[k] * h)
    np.testing.assert_allclose(Rj, R, atol=1e-13)
    np.testing.assert_allclose(vj, v, atol=1e-12)
    np.testing.assert_allclose(pj, p, atol=1e-12)


def test_padding_and_batching_do_not_change_results():
    rng = np.random.default_rng(6)
    w, a = rng.normal(size=(2, 12, 3)), rng.normal(size=(2, 12, 3))
    dt = np.full((2, 12), 0.005)
    mask = np.ones((2, 12), bool)
    mask[1, 7:] = False
    batch = preintegrate(w, a, dt, mask).numpy()
    alone = preintegrate(w[1:, :7], a[1:, :7], dt[1:, :7], mask[1:, :7]).numpy()
    np.testing.assert_allclose(batch.dR[1], alone.dR[0], atol=1e-15)
    np.testing.assert_allclose(batch.dp[1], alone.dp[0], atol=1e-15)
    assert batch.dt_total[1] == pytest.approx(7 * 0.005)


def test_cut_intervals_splits_straddling_samples():
    t_imu = np.array([0, 10, 20, 30, 40, 50], dtype=np.int64) * 1_000_000
    iv = cut_intervals(t_imu, np.array([5, 20, 12]) * 1_000_000, np.array([27, 40, 18]) * 1_000_000)
    np.testing.assert_array_equal(iv.index[0], [0, 1, 2])   # 5-10 on 0, 10-20 on 1, 20-27 on 2
    np.testing.assert_allclose(iv.dt[0], [0.005, 0.010, 0.007], atol=1e-15)
    np.testing.assert_array_equal(iv.index[1], [2, 3, -1])  # starts on a sample, ends on one
    np.testing.assert_allclose(iv.dt[1], [0.010, 0.010, 0.0])
    np.testing.assert_array_equal(iv.index[2], [1, -1, -1])  # inside one hold
    np.testing.assert_allclose(iv.dt_total, [0.022, 0.020, 0.006], atol=1e-15)
    np.testing.assert_array_equal(iv.mask, iv.index >= 0)


def test_step_midpoints_do_not_depend_on_the_epoch():
    # 1 kHz with jitter, intervals off the samples: the interpolation fraction of every step is the
    # same whether the stamps start at 0 or at an epoch of 1.7e18 ns (float64 steps 256 ns there)
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.integers(900_000, 1_100_000, 2000)).astype(np.int64)
    s = t[5] + np.arange(0, 1_500_000_000, 100_000_000) + 12_345
    a = cut_intervals(t, s, s + 100_000_000)
    off = np.int64(1_700_000_000_000_000_000)
    b = cut_intervals(t + off, s + off, s + off + 100_000_000)
    assert np.array_equal(a.index, b.index) and np.array_equal(a.dt, b.dt)
    assert np.abs(a.frac - b.frac)[a.mask].max() < 1e-12
    # and it is the midpoint's place in its sample's span
    k = a.index[0, 1]
    assert a.frac[0, 1] == pytest.approx(0.5, abs=1e-12)  # a whole sample span inside the interval
    assert k == a.index[0, 0] + 1


def _chain(pre):
    R, v, p = np.eye(3), np.zeros(3), np.zeros(3)
    for b in range(len(pre)):  # composition of preintegrated deltas (no gravity)
        p = p + v * pre.dt_total[b] + R @ pre.dp[b]
        v = v + R @ pre.dv[b]
        R = R @ pre.dR[b]
    return R, v, p


@pytest.mark.parametrize("on_samples", [True, False])
def test_cut_intervals_then_preintegrate_chains_to_the_whole(on_samples):
    """Intervals cut on sample times chain exactly to the whole stream's preintegration; cut
    inside a hold, the split step uses the rotation at the cut for its second part, which
    moves v by at most |w| |a| h^2 per cut (the integrator's local error), never more."""
    rng = np.random.default_rng(8)
    M = 200
    t_imu = np.cumsum(rng.integers(4_000_000, 6_000_000, M)).astype(np.int64)
    w, a = rng.normal(size=(M, 3)), rng.normal(size=(M, 3))
    cuts = np.sort(rng.choice(t_imu[:-1], 6, replace=False)) if on_samples else \
        np.sort(rng.integers(t_imu[0], t_imu[-1], 6))
    iv = cut_intervals(t_imu, cuts[:-1], cuts[1:])
    R, v, p = _chain(preintegrate(iv.gather(w), iv.gather(a), iv.dt, iv.mask).numpy())
    whole = cut_intervals(t_imu, cuts[:1], cuts[-1:])
    ref = preintegrate(whole.gather(w), whole.gather(a), whole.dt, whole.mask).numpy()
    h = 6e-3
    bound = 1e-12 if on_samples else 4 * np.abs(w).max() * np.abs(a).max() * h * h * np.sqrt(3)
    np.testing.assert_allclose(R, ref.dR[0], atol=1e-12)
    np.testing.assert_allclose(v, ref.dv[0], atol=bound)
    np.testing.assert_allclose(p, ref.dp[0], atol=bound * 1.0)


@pytest.mark.parametrize("bad, match", [
    (dict(t_end_ns=np.array([5])), "t_end_ns 5 <= t_start_ns"),
    (dict(t_end_ns=np.array([99_000])), "not inside the IMU stream"),
    (dict(t_imu_ns=np.array([0, 10, 10, 30, 40])), "not strictly increasing at sample 2"),
    (dict(t_imu_ns=np.array([0.0, 10, 20, 30, 40])), "dtype float64"),
])
def test_cut_intervals_rejects_bad_input(bad, match):
    args = dict(t_imu_ns=np.array([0, 10, 20, 30, 40]), t_start_ns=np.array([5]), t_end_ns=np.array([25]))
    args.update(bad)
    with pytest.raises(InputError, match=match):
        cut_intervals(**args)


def test_gradients_reach_corrections_and_variances():
    rng = np.random.default_rng(9)
    w = torch.tensor(rng.normal(size=(2, 10, 3)), requires_grad=True)
    a = torch.tensor(rng.normal(size=(2, 10, 3)), requires_grad=True)
    gv = torch.full((2, 10, 3), 1e-4, dtype=torch.float64, requires_grad=True)
    av = torch.full((2, 10, 3), 1e-3, dtype=torch.float64, requires_grad=True)
    dt = torch.full((2, 10), 0.01, dtype=torch.float64)
    mask = torch.ones(2, 10, dtype=torch.bool)
    pre = preintegrate(w, a, dt, mask, gv, av)
    loss = lie.so3_log(pre.dR).square().sum() + pre.dp.square().sum() + pre.cov.diagonal(dim1=-2, dim2=-1).sum()
    loss.backward()
    for t in (w, a, gv, av):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    # The analytic gradient of dp with respect to one acceleration sample matches finite differences.
    f = lambda aa: preintegrate(w.detach(), aa, dt, mask).dp.sum()
    assert torch.autograd.gradcheck(f, (a.detach().clone().requires_grad_(True),))


def _gtsam_pim(w, a, dt, gv=None, av=None):
    import gtsam  # test oracle (requirements-dev.txt)
    params = gtsam.PreintegrationParams(np.zeros(3))
    params.setIntegrationCovariance(np.zeros((3, 3)))
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    for k in range(len(dt)):
        if gv is not None:  # gtsam takes densities: discrete variance * dt
            params.setGyroscopeCovariance(np.diag(gv[k] * dt[k]))
            params.setAccelerometerCovariance(np.diag(av[k] * dt[k]))
        pim.integrateMeasurement(a[k], w[k], dt[k])
    return pim


def test_agrees_with_gtsam_preintegration():
    """gtsam integrates in the tangent space; it is exact when the rotation axis is fixed
    (then Jr^-1(theta) w = w), so on such motion with arbitrary accelerations both must agree
    to 1e-8; on general motion gtsam's tangent update is first order, so the gap shrinks with dt."""
    rng = np.random.default_rng(10)
    K = 60
    dt = rng.uniform(0.002, 0.008, K)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    w = axis * rng.uniform(-2, 2, (K, 1))
    a = rng.normal(size=(K, 3)) * 5
    pim = _gtsam_pim(w, a, dt)
    pre = preintegrate(w[None], a[None], dt[None], np.ones((1, K), bool)).numpy()
    np.testing.assert_allclose(pre.dR[0], pim.deltaRij().matrix(), atol=1e-8)
    np.testing.assert_allclose(pre.dv[0], pim.deltaVij(), atol=1e-8)
    np.testing.assert_allclose(pre.dp[0], pim.deltaPij(), atol=1e-8)
    gaps = []
    w0 = rng.normal(size=(1, 3))
    for h in (4e-3, 2e-3, 1e-3):
        n = int(round(0.3 / h))
        s = np.linspace(0, 1, n)[:, None]
        wg = w0 + s * [0.5, -1.0, 0.3]   # the same smooth motion sampled faster
        ag = np.hstack([np.sin(3 * s), np.cos(2 * s), 9.81 + s])
        pim = _gtsam_pim(wg, ag, np.full(n, h))
        pre = preintegrate(wg[None], ag[None], np.full((1, n), h), np.ones((1, n), bool)).numpy()
        gaps.append(np.abs(pre.dR[0] - pim.deltaRij().matrix()).max())
    assert gaps[0] < 1e-4 and gaps[1] < gaps[0] and gaps[2] < gaps[1]


def _sequential_reference(gyro, acc, dt, mask, gvar, avar):
    """The step recursion of the module docstrings, one step at a time (deltas in numpy, the
    covariance step Sigma' = A Sigma A^T + B_w Q_w B_w^T + B_a Q_a B_a^T with covariance.step_matrices),
    as the vectorised scan must reproduce."""
    from kiss_imu.imu.covariance import step_matrices

    def propagate_covariance_step(cov, R, w, a, h, gvar, avar):
        A, Bw, Ba = step_matrices(R, w, a, h)
        return (A @ cov @ A.transpose(-1, -2) + (Bw * gvar[:, None, :]) @ Bw.transpose(-1, -2)
                + (Ba * avar[:, None, :]) @ Ba.transpose(-1, -2))
    B, K, _ = gyro.shape
    dt = np.where(mask, dt, 0.0)
    out = []
    for b in range(B):
        R, v, p, cov = np.eye(3), np.zeros(3), np.zeros(3), torch.zeros(1, 9, 9, dtype=torch.float64)
        for k in range(K):
            h = dt[b, k]
            cov = propagate_covariance_step(cov, torch.tensor(R[None]), torch.tensor(gyro[b, k][None]),
                                            torch.tensor(acc[b, k][None]), torch.tensor([h]),
                                            torch.tensor(gvar[b, k][None] * mask[b, k]),
                                            torch.tensor(avar[b, k][None] * mask[b, k]))
            Ra = R @ acc[b, k]
            p = p + v * h + 0.5 * Ra * h * h
            v = v + Ra * h
            R = R @ lie.so3_exp(gyro[b, k] * h)
        out.append((R, v, p, cov[0].numpy()))
    return out


@pytest.mark.parametrize("K", [1, 7, 64])
def test_vectorised_scan_equals_the_step_recursion(K):
    rng = np.random.default_rng(K)
    B = 3
    gyro, acc = rng.normal(size=(B, K, 3)) * 2.0, rng.normal(size=(B, K, 3)) * 5.0
    dt = rng.uniform(0.002, 0.01, (B, K))
    mask = np.ones((B, K), bool)
    mask[1, K // 2:] = False  # padded tail
    gvar, avar = rng.uniform(1e-6, 1e-4, (B, K, 3)), rng.uniform(1e-4, 1e-2, (B, K, 3))
    pre = preintegrate(gyro, acc, dt, mask, gvar, avar).numpy()
    for b, (R, v, p, cov) in enumerate(_sequential_reference(gyro, acc, dt, mask, gvar, avar)):
        np.testing.assert_allclose(pre.dR[b], R, atol=1e-13)
        np.testing.assert_allclose(pre.dv[b], v, atol=1e-12)
        np.testing.assert_allclose(pre.dp[b], p, atol=1e-12)
        np.testing.assert_allclose(pre.cov[b], cov, rtol=1e-10, atol=1e-18)
