"""Information matrices of eq. 11 (adaptive) and eq. 6 (fixed: multipliers on model information)
against closed forms, and whole-sequence graphs built with them."""

import numpy as np
import pytest

from kiss_imu.errors import InputError
from kiss_imu.eval.outages import in_spans, spans_ns, withheld_edges
from kiss_imu.information import ImuNoise
from kiss_imu.information.builders import adaptive_icp_information, icp_information, positive_definite
from kiss_imu.information.builders import imu_information as adaptive_imu_information

# An exact simulated IMU: tiny densities, so the graph trusts it
EXACT = ImuNoise(1e-5, 1e-6, 1e-4, 1e-5, 1e-3, 1e-2)


def _random_cov(rng, n):
    A = rng.normal(size=(n, 9, 9)) * np.repeat([1e-3, 1e-2, 1e-2], 3)[None, :, None]
    return A @ np.swapaxes(A, 1, 2) + 1e-8 * np.eye(9)


def _random_info(rng, n, d=6):
    A = rng.normal(size=(n, d, d))
    return A @ np.swapaxes(A, 1, 2) + np.eye(d)


def test_fixed_icp_information_multiplies_each_edges_information():
    rng = np.random.default_rng(3)
    edge = _random_info(rng, 4)
    edge[3] = np.nan  # an edge without information stays without (no factor)
    info = icp_information(edge, 2.0)
    np.testing.assert_allclose(info[:3], 2.0 * edge[:3])
    assert np.isnan(info[3]).all()
    with pytest.raises(InputError, match="w_icp = -1"):
        icp_information(edge, -1)


def test_icp_information_scales_with_overlap_and_kappa():
    rng = np.random.default_rng(4)
    edge = _random_info(rng, 4)
    info, rep = adaptive_icp_information(edge, np.array([0.5, 1.0, np.nan, 0.0]), kappa_r=4.0, kappa_p=9.0)
    # s D^1/2 Omega D^1/2: a pure-rotation residual costs 4 s times as much, a pure-translation one 9 s
    x_r, x_t = np.r_[1.0, -2.0, 0.5, 0, 0, 0], np.r_[0, 0, 0, 0.3, 0.1, -1.0]
    for k, s in ((0, 0.5), (1, 1.0)):
        assert x_r @ info[k] @ x_r == pytest.approx(4.0 * s * (x_r @ edge[k] @ x_r), rel=1e-12)
        assert x_t @ info[k] @ x_t == pytest.approx(9.0 * s * (x_t @ edge[k] @ x_t), rel=1e-12)
    assert np.all(info[2] == 0) and np.all(info[3] == 0)
    assert rep.nan_overlap == 1
    with pytest.raises(InputError, match=r"'overlap' row 1 = 1.5; expected a fraction in \[0, 1\]"):
        adaptive_icp_information(edge[:2], np.array([0.2, 1.5]), 1.0, 1.0, source="icp.parquet")


def test_imu_block_information_is_tau_times_block_inverse():
    rng = np.random.default_rng(0)
    cov = _random_cov(rng, 5)
    info, rep = adaptive_imu_information(cov, tau_R=2.0, tau_v=3.0, tau_p=0.5, mode="block")
    assert rep.floored_covariances == 0
    r = rng.normal(size=(5, 9))
    cost = np.einsum("ni,nij,nj->n", r, info, r)
    # Independent: eq. 11's three Mahalanobis terms, each with its block of Sigma, by solve.
    expected = sum(tau * np.einsum("ni,ni->n", r[:, sl], np.linalg.solve(cov[:, sl, sl], r[:, sl, None])[..., 0])
                   for tau, sl in ((2.0, slice(0, 3)), (3.0, slice(3, 6)), (0.5, slice(6, 9))))
    np.testing.assert_allclose(cost, expected, rtol=1e-9)
    assert np.all(info[:, :3, 3:] == 0)  # blocks are decoupled


def test_imu_full_information_is_chi_square_calibrated():
    rng = np.random.default_rng(1)
    cov = _random_cov(rng, 1)[0]
    info, _ = adaptive_imu_information(cov[None], 1.0, 1.0, 1.0, mode="full")
    L = np.linalg.cholesky(cov)
    r = rng.normal(size=(40000, 9)) @ L.T  # residuals drawn from N(0, Sigma)
    m = np.einsum("ni,ij,nj->n", r, info[0], r).mean()
    assert m == pytest.approx(9.0, abs=0.1)  # E[chi^2_9] = 9 (std of the mean 0.02)
    # tau scales each component's row and column by sqrt(tau): costs of a pure-velocity residual scale by tau_v.
    info2, _ = adaptive_imu_information(cov[None], 1.0, 4.0, 1.0, mode="full")
    x = np.zeros(9)
    x[3:6] = [1e-2, -2e-2, 5e-3]
    assert x @ info2[0] @ x == pytest.approx(4.0 * (x @ info[0] @ x), rel=1e-9)


def test_block_and_full_agree_for_block_diagonal_covariance():
    rng = np.random.default_rng(2)
    cov = _random_cov(rng, 3)
    for a in range(3):
        for b in range(3):
            if a != b:
                cov[:, 3 * a:3 * a + 3, 3 * b:3 * b + 3] = 0
    block, _ = adaptive_imu_information(cov, 2.0, 3.0, 4.0, "block")
    full, _ = adaptive_imu_information(cov, 2.0, 3.0, 4.0, "full")
    np.testing.assert_allclose(block, full, rtol=1e-8, atol=1e-6)


def test_singular_covariance_is_floored_and_counted():
    cov = np.zeros((2, 9, 9))
    cov[1] = np.eye(9) * 1e-4
    info, rep = adaptive_imu_information(cov, 1.0, 1.0, 1.0, "block", min_variance=1e-6)
    assert rep.floored_covariances == 3  # the three blocks of edge 0
    np.testing.assert_allclose(np.diag(info[0]), 1e6)
    np.testing.assert_allclose(np.diag(info[1]), 1e4)
    with pytest.raises(InputError, match="expected shape"):
        adaptive_imu_information(np.zeros((2, 6, 6)), 1.0, 1.0, 1.0)
    bad = cov.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(InputError, match="edge 1 has a non-finite covariance"):
        adaptive_imu_information(bad, 1.0, 1.0, 1.0)


def test_positive_definite_marks_the_informations_that_can_carry_a_factor():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    pd = A @ A.T + 0.1 * np.eye(6)
    skew = np.triu(np.ones((6, 6)), 1)
    indefinite = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -1e-9])
    with_nan = pd.copy()
    with_nan[2, 3] = np.nan
    # (symmetric part positive definite although the matrix is not symmetric, PD, NaN, indefinite, singular)
    infos = np.stack([pd + skew - skew.T, pd, with_nan, indefinite, np.zeros((6, 6))])
    assert positive_definite(infos).tolist() == [True, True, False, False, False]
    # each finite one's answer agrees with a Cholesky factorisation of its symmetric part
    for info, ok in zip(infos, positive_definite(infos)):
        if not np.isfinite(info).all():
            assert not ok
            continue
        try:
            np.linalg.cholesky(0.5 * (info + info.T))
            assert ok
        except np.linalg.LinAlgError:
            assert not ok
    assert positive_definite(np.empty((0, 6, 6))).shape == (0,)


def test_outage_spans_withhold_overlapping_edges():
    t0 = 1_000_000_000
    spans = spans_ns([(1.0, 0.5), (3.0, 1.0)], t0)
    np.testing.assert_array_equal(spans, [[2_000_000_000, 2_500_000_000], [4_000_000_000, 5_000_000_000]])
    t_i = t0 + np.arange(0, 50, dtype=np.int64) * 100_000_000
    t_j = t_i + 100_000_000
    w = withheld_edges(t_i, t_j, spans)
    # edges [t0+k*0.1, t0+(k+1)*0.1] intersect [t0+1.0, t0+1.5) for k = 9..14, [t0+3, t0+4) for k = 29..39:
    # edge 9 ends at t0+1.0, a scan inside the span; edge 15 starts at t0+1.5, the first scan after it
    assert np.nonzero(w)[0].tolist() == list(range(9, 15)) + list(range(29, 40))
    assert in_spans(np.array([2_000_000_000, 2_500_000_000, 4_999_999_999]), spans).tolist() == [True, False, True]
    assert not withheld_edges(t_i, t_j, spans_ns([], t0)).any()


# --- whole-sequence PGO with these weights, against simulated ground truth -------------------

G = 9.81


def _circle(T=10.0, rate=200, w=0.3, r=5.0):
    from scipy.spatial.transform import Rotation
    from kiss_imu.eval.metrics import Trajectory
    t = np.arange(int(T * rate) + 1, dtype=np.int64) * (10**9 // rate)
    yaw = w * t * 1e-9
    p = np.c_[r * np.sin(yaw), r * (1 - np.cos(yaw)), 0 * yaw]
    R = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    a_w = np.c_[-r * w * w * np.sin(yaw), r * w * w * np.cos(yaw), 0 * yaw]
    acc = np.einsum("nji,nj->ni", R, a_w - np.array([0, 0, -G]))  # specific force in the body frame
    gyro = np.tile([0.0, 0.0, w], (len(t), 1))
    k = np.arange(0, len(t) - 1, 20)  # 10 Hz scans
    i, j = k[:-1], k[1:]
    T_rel = np.tile(np.eye(4), (len(i), 1, 1))
    T_rel[:, :3, :3] = np.swapaxes(R[i], 1, 2) @ R[j]
    T_rel[:, :3, 3] = np.einsum("nji,nj->ni", R[i], p[j] - p[i])
    gt = Trajectory(t, p, Rotation.from_matrix(R).as_quat(), "gt")
    return t, gyro, acc, gt, t[i], t[j], T_rel


def _ape(res, gt):
    from scipy.spatial.transform import Rotation
    from kiss_imu.eval.metrics import Trajectory, ape
    return ape(gt, Trajectory(res.t_ns, res.p, Rotation.from_matrix(res.R).as_quat(), "est"))


def test_adaptive_pgo_downweights_low_overlap_edges():
    from kiss_imu.eval.fusion import Edges, Solver, Weights, fuse
    t, gyro, acc, gt, t_i, t_j, T_rel = _circle()
    rng = np.random.default_rng(4)
    bad = rng.random(len(t_i)) < 0.25
    T_bad = T_rel.copy()
    T_bad[bad, :3, 3] += rng.normal(scale=0.15, size=(int(bad.sum()), 3))  # 15 cm registration failures
    overlap = np.where(bad, 0.02, 0.9)
    edges = Edges(t_i, t_j, T_bad, overlap, np.ones(len(t_i), bool))
    eta = np.tile([1e-8] * 3 + [1e-6] * 3, (len(t), 1))
    solver = Solver(variance_estimation=0, robust="none")  # what is tested: the overlap weighting alone
    fixed = fuse(t, gyro, acc, edges, EXACT, Weights("fixed"), solver=solver)
    adaptive = fuse(t, gyro, acc, edges, EXACT, Weights("adaptive"), eta=eta, solver=solver)
    clean = fuse(t, gyro, acc, Edges(t_i, t_j, T_rel, overlap, edges.ok), EXACT, Weights("adaptive"), eta=eta,
                 solver=solver)
    assert len(fixed.t_ns) == len(t_i) + 1 and fixed.icp_used == len(t_i)
    a_fixed, a_adapt, a_clean = _ape(fixed, gt), _ape(adaptive, gt), _ape(clean, gt)
    assert a_clean < 0.05  # perfect ICP + exact IMU reproduce the simulated circle
    assert a_adapt < 0.5 * a_fixed  # overlap-scaled ICP trust removes most of the damage


def test_outage_withholds_edges_and_imu_carries_through():
    from kiss_imu.eval.fusion import Edges, Solver, Weights, fuse
    t, gyro, acc, gt, t_i, t_j, T_rel = _circle()
    edges = Edges(t_i, t_j, T_rel, np.full(len(t_i), 0.8), np.ones(len(t_i), bool))
    spans = spans_ns([(3.0, 2.0)], int(t[0]))
    mask = withheld_edges(t_i, t_j, spans)
    assert mask.sum() == 21  # 2 s of 10 Hz scans missing (3.0 .. 4.9 s) break the 21 edges that use them
    unit = ImuNoise(1e-4, 1e-5, 1e-3, 1e-4, 0.02, 0.05)
    res = fuse(t, gyro + [0.0, 0.0, 0.01], acc, edges, unit, Weights("fixed"), withheld=mask)
    assert res.icp_withheld == 21 and res.icp_used == len(t_i) - 21
    # The 0.01 rad/s gyro bias is a state of the graph: estimated from the ICP edges around the
    # outage, it no longer drifts the yaw through it.
    assert abs(res.states.bg[:, 2].mean() - 0.01) < 1e-3
    assert _ape(res, gt) < 0.05


def test_per_sensor_overrides_swap_one_half_of_the_weights():
    """Constant overlap s0 and kappa_r = kappa_p = k make eq. 11's ICP information s0 k I6, i.e.
    fixed weights with w_icp = s0 k: the ICP override must reproduce the all-adaptive solution."""
    from kiss_imu.eval.fusion import Edges, Solver, Weights, fuse
    t, gyro, acc, gt, t_i, t_j, T_rel = _circle()
    rng = np.random.default_rng(5)
    T_noisy = T_rel.copy()
    T_noisy[:, :3, 3] += rng.normal(scale=0.02, size=(len(t_i), 3))
    edges = Edges(t_i, t_j, T_noisy, np.full(len(t_i), 0.8), np.ones(len(t_i), bool))
    eta = np.tile([1e-6] * 3 + [1e-4] * 3, (len(t), 1))
    solver = Solver(variance_estimation=0)
    run = lambda w: fuse(t, gyro, acc, edges, EXACT, w, eta=eta, solver=solver)  # noqa: E731
    both = run(Weights("adaptive", kappa_r=2.0, kappa_p=2.0))
    icp_fixed = run(Weights("adaptive", icp="fixed", w_icp=0.8 * 2.0))
    np.testing.assert_allclose(icp_fixed.p, both.p, atol=1e-9)
    # the IMU override: adaptive IMU under a 'fixed' mode is the same graph as the ICP override above
    imu_adaptive = run(Weights("fixed", imu="adaptive", w_icp=0.8 * 2.0))
    np.testing.assert_allclose(imu_adaptive.p, icp_fixed.p, atol=1e-12)
    # and a fixed IMU half (the unit's model instead of the densities) really changes the solution
    imu_fixed = run(Weights("adaptive", imu="fixed", kappa_r=2.0, kappa_p=2.0))
    assert np.abs(imu_fixed.p - both.p).max() > 1e-3
    with pytest.raises(InputError, match=r"weights\.icp = 'learned'"):  # refused where it is built
        Weights("adaptive", icp="learned")


def test_fusion_on_an_imu_that_starts_late_and_ends_early():
    """Real bags often start the IMU after the first scan: evaluate must trim the uncovered edges at
    both ends (counted), as the pgo stage does, not fail; the rest is fused as before."""
    from kiss_imu.eval.fusion import Edges, Solver, Weights, fuse
    t, gyro, acc, gt, t_i, t_j, T_rel = _circle()
    edges = Edges(t_i, t_j, T_rel, np.full(len(t_i), 0.8), np.ones(len(t_i), bool))
    keep = (t >= t_i[0] + 150_000_000) & (t <= t_j[-1] - 250_000_000)  # 0.15 s late, 0.25 s early
    res = fuse(t[keep], gyro[keep], acc[keep], edges, EXACT, Weights("fixed"), solver=Solver(variance_estimation=0))
    assert res.repairs["edges_trimmed_start"] == 2 and res.repairs["edges_trimmed_end"] == 3
    np.testing.assert_array_equal(res.t_ns, np.r_[t_i[2], t_j[2:-3]])
    assert _ape(res, gt) < 0.01
    with pytest.raises(InputError, match="no edge lies inside the IMU stream"):
        fuse(t[:5], gyro[:5], acc[:5], edges, EXACT, Weights("fixed"))
