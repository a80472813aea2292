"""APE, association and the paper's RPE protocol against closed forms and hand-computed cases."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kiss_imu.errors import InputError
from deadreckon_reference import so3_exp
from kiss_imu.eval.metrics import (Trajectory, ape, ape_errors, associate, cut_intervals,
                                   ground_truth_states, interval_errors, umeyama_se3)

G = 9.81


def _gt_constant_accel(t_ns, p0, v0, a_w, yaw):
    t = (t_ns - t_ns[0]) * 1e-9
    xyz = p0 + v0 * t[:, None] + 0.5 * a_w * t[:, None] ** 2
    q = np.tile(Rotation.from_euler("z", yaw).as_quat(), (len(t), 1))
    return Trajectory(t_ns, xyz, q, "gt")


def test_associate_matches_brute_force_nearest():
    rng = np.random.default_rng(3)
    t_ref = np.cumsum(rng.integers(5_000_000, 15_000_000, 300)).astype(np.int64)
    t_est = np.cumsum(rng.integers(20_000_000, 60_000_000, 80)).astype(np.int64)
    i_ref, i_est = associate(t_ref, t_est, 0.004)
    expected = []
    for k, t in enumerate(t_est):  # the estimate is shorter: each of its poses gets a partner
        d = np.abs(t_ref - t)
        j = int(np.argmin(d))  # argmin takes the first (earlier) stamp on ties
        if d[j] <= 4_000_000:
            expected.append((j, k))
    assert list(zip(i_ref.tolist(), i_est.tolist())) == expected
    assert 10 < len(expected) < 80  # the case exercises both matched and unmatched poses


def test_ape_origin_alignment_closed_form():
    rng = np.random.default_rng(0)
    n = 200
    t = np.arange(n, dtype=np.int64) * 10_000_000
    gt = Trajectory(t, rng.normal(size=(n, 3)).cumsum(axis=0), Rotation.random(n, random_state=1).as_quat(), "gt")
    # Estimate = gt in another frame, plus known errors e_k (e_0 = 0) expressed in that frame.
    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    tr = np.array([5.0, -3.0, 2.0])
    e = rng.normal(scale=0.1, size=(n, 3))
    e[0] = 0
    est_xyz = (gt.xyz + e) @ R.T + tr
    est_q = (Rotation.from_matrix(R) * Rotation.from_quat(gt.quat)).as_quat()
    est = Trajectory(t, est_xyz, est_q, "est")
    assert ape(gt, est, "origin") == pytest.approx(np.linalg.norm(e, axis=1).mean(), abs=1e-9)
    assert ape(gt, Trajectory(t, gt.xyz @ R.T + tr, est_q, "rigid"), "origin") < 1e-9


def test_ape_origin_uses_first_pose_rotation():
    # A constant heading error of 90 deg about z turns a straight x-line into a y-line:
    # after first-pose alignment the estimate coincides with gt, error 0; without, sqrt(2) x.
    t = np.arange(50, dtype=np.int64) * 100_000_000
    x = np.linspace(0, 4.9, 50)
    gt = Trajectory(t, np.c_[x, 0 * x, 0 * x], np.tile([0, 0, 0, 1.0], (50, 1)), "gt")
    qz = Rotation.from_euler("z", 90, degrees=True).as_quat()
    est = Trajectory(t, np.c_[0 * x, x, 0 * x], np.tile(qz, (50, 1)), "est")
    assert ape(gt, est, "origin") < 1e-12
    assert ape(gt, est, "none") == pytest.approx(np.sqrt(2) * x.mean(), rel=1e-12)


def test_umeyama_recovers_rigid_transform():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(100, 3))
    R = Rotation.from_rotvec([0.5, 0.1, -2.0]).as_matrix()
    t = np.array([1.0, 2.0, 3.0])
    R_est, t_est = umeyama_se3(src, src @ R.T + t)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t_est, t, atol=1e-12)
    # With a constant offset on every pose, SE3 alignment removes it entirely, origin alignment does not.
    t_ns = np.arange(100, dtype=np.int64) * 10_000_000
    q = np.tile([0, 0, 0, 1.0], (100, 1))
    gt = Trajectory(t_ns, src, q, "gt")
    est_xyz = src + np.array([0.0, 0.0, 0.5])
    est_xyz[0] = src[0]
    est = Trajectory(t_ns, est_xyz, q, "est")
    assert ape(gt, est, "origin") == pytest.approx(0.5 * 99 / 100, abs=1e-12)
    assert ape(gt, est, "se3") < ape(gt, est, "origin")


def test_rpe_acc_bias_hand_computed():
    # Constant world acceleration, heading 90 deg, accelerometer bias b (body): each 0.2 s
    # interval starts from truth, so its endpoint error is |b| T^2 / 2 = 0.1 * 0.04 / 2 = 0.002 m.
    t = np.arange(0, 2001, dtype=np.int64) * 1_000_000  # 1 kHz, 2 s
    a_w = np.array([0.3, -0.2, 0.1])
    yaw = np.pi / 2
    gt = _gt_constant_accel(t, np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, 0.0]), a_w, yaw)
    R = Rotation.from_euler("z", yaw).as_matrix()
    f_body = R.T @ (a_w - np.array([0, 0, -G]))
    b = np.array([0.06, 0.0, 0.08])
    acc = np.tile(f_body + b, (len(t), 1))
    res = interval_errors(t, np.zeros((len(t), 3)), acc, gt, 0.2, G, 0.05)
    assert len(res.errors) == 10
    np.testing.assert_allclose(res.errors, 0.5 * 0.1 * 0.2**2, rtol=1e-6)
    # With the true specific force, the protocol has no error (Euler steps are exact here).
    exact = interval_errors(t, np.zeros((len(t), 3)), np.tile(f_body, (len(t), 1)), gt, 0.2, G, 0.05)
    assert exact.mean < 1e-9
    # Drift over 1 s: same protocol, longer intervals: |b| h^2 / 2.
    drift = interval_errors(t, np.zeros((len(t), 3)), acc, gt, 1.0, G, 0.05)
    np.testing.assert_allclose(drift.errors, 0.5 * 0.1 * 1.0**2, rtol=1e-6)


def test_rpe_gyro_bias_hand_computed_discrete_sum():
    # Level and static; gyro bias w about x tilts gravity into y. With theta_k = w k dt
    # (sin theta = theta to 1e-6 relative), step k adds v_k dt + a_k dt^2/2 with
    # a_k = -g theta_k: p_y(K) = -g w dt^3 sum_{k<K} (k(k-1)/2 + k/2) = -g w dt^3 (K-1)K(2K-1)/12.
    dt_ns, K = 1_000_000, 200
    t = np.arange(0, 4 * K + 1, dtype=np.int64) * dt_ns
    gt = Trajectory(t, np.zeros((len(t), 3)), np.tile([0, 0, 0, 1.0], (len(t), 1)), "gt")
    w = 0.01
    gyro = np.tile([w, 0.0, 0.0], (len(t), 1))
    acc = np.tile([0.0, 0.0, G], (len(t), 1))
    res = interval_errors(t, gyro, acc, gt, K * dt_ns * 1e-9, G, 0.05, integration="zoh")  # the sum above
    dt = dt_ns * 1e-9
    # sum_{k=0}^{K-1} [ (sum_{j<k} theta_j) + theta_k / 2 ] dt^2 with theta_j = w j dt
    s = sum(sum(range(k)) + k / 2 for k in range(K))
    hand = G * w * dt**3 * s
    assert s == (K - 1) * K * (2 * K - 1) / 12  # the closed form of the sum
    assert len(res.errors) == 4
    np.testing.assert_allclose(res.errors, hand, rtol=1e-5)
    # and the continuous limit g w T^3 / 6 within the Euler discretisation error (~1.5 dt / T)
    assert hand == pytest.approx(G * w * (K * dt) ** 3 / 6, rel=0.01)


def test_ground_truth_velocity_from_positions_is_exact_for_quadratics():
    t = np.arange(0, 101, dtype=np.int64) * 10_000_000
    v0, a = np.array([1.0, -2.0, 0.5]), np.array([0.2, 0.1, -0.3])
    gt = _gt_constant_accel(t, np.zeros(3), v0, a, 0.0)
    tq = np.array([0, 155_000_000, 1_000_000_000], dtype=np.int64)
    s = ground_truth_states(gt, tq)
    np.testing.assert_allclose(s.v, v0 + a * (tq[:, None] * 1e-9), atol=2e-3)  # linear interp between grid velocities
    np.testing.assert_allclose(s.v[[0, 2]], (v0 + a * (tq[[0, 2], None] * 1e-9)), atol=1e-10)
    with pytest.raises(InputError, match="outside the ground truth"):
        ground_truth_states(gt, np.array([2_000_000_000]))


def test_cut_intervals_lengths_gaps_and_tail():
    t = np.arange(0, 105, dtype=np.int64) * 10_000_000  # 100 Hz, 1.04 s
    t = np.delete(t, np.arange(50, 58))  # 80 ms gap inside the third interval
    iv = cut_intervals(t, 0.2, 0.05)
    assert iv.skipped_gap == 1
    lengths = (t[iv.end] - t[iv.start]) * 1e-9
    np.testing.assert_allclose(lengths, 0.2, atol=1e-12)
    assert len(iv.start) == 4  # 5 full intervals, one skipped; the 0.04 s after the last one left out
    assert (iv.skipped_short, iv.skipped_coverage) == (0, 0)
    assert np.all(iv.start[1:] >= iv.end[:-1])


def test_cut_intervals_counts_the_short_piece_at_a_gap_edge():
    t = np.arange(0, 121, dtype=np.int64) * 10_000_000  # 100 Hz, 1.2 s
    t = np.delete(t, np.arange(46, 75))  # no samples in (0.45, 0.75) s: the 0.6 s boundary lands on 0.45 s
    iv = cut_intervals(t, 0.2, 0.05)
    lengths = np.round((t[iv.end] - t[iv.start]) * 1e-9, 9).tolist()
    assert lengths == [0.2, 0.2, 0.2, 0.2] and (t[iv.start] * 1e-9).round(9).tolist() == [0, 0.2, 0.8, 1.0]
    assert (iv.skipped_gap, iv.skipped_short) == (1, 1)  # 0.45-0.8 spans the gap, 0.4-0.45 is a piece
    assert iv.counts() == {"used": 4, "skipped_gap": 1, "skipped_short": 1, "skipped_coverage": 0}


@pytest.mark.parametrize("rate_hz, jitter_ns", [(398.7, 0), (333.0, 0), (400.0, 300_000), (100.0, 0)])
def test_cut_intervals_keeps_every_whole_interval_at_any_rate(rate_hz, jitter_ns):
    # A rate that does not divide the interval rounds some boundaries down a sample: those are
    # whole intervals all the same (they once were dropped unseen, biasing RPE to the longer ones).
    period = int(round(1e9 / rate_hz))
    t = np.arange(0, 20 * 10**9 + 1, period, dtype=np.int64)
    if jitter_ns:
        t = np.sort(t + np.random.default_rng(3).integers(-jitter_ns, jitter_ns + 1, len(t)))
    iv = cut_intervals(t, 0.2, 0.05)
    assert len(iv.start) == (t[-1] - t[0]) // 200_000_000
    assert iv.skipped_gap == iv.skipped_short == 0
    np.testing.assert_array_equal(iv.start[1:], iv.end[:-1])
    lengths = t[iv.end] - t[iv.start]
    assert np.abs(lengths - 200_000_000).max() <= period + 2 * jitter_ns


def test_rpe_at_a_rate_that_does_not_divide_the_interval_is_the_closed_form():
    # Static IMU with an accelerometer bias b: each interval's error is |b| L^2 / 2, L its length.
    t = np.arange(0, 60 * 10**9 + 1, int(round(1e9 / 398.7)), dtype=np.int64)
    n, b = len(t), np.array([0.05, 0.0, 0.0])
    gt = Trajectory(t, np.zeros((n, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), "static")
    res = interval_errors(t, np.zeros((n, 3)), np.tile([0.0, 0.0, G], (n, 1)) + b, gt, 0.2, G, 0.05)
    targets = np.arange(t[0], t[-1] + 1, 200_000_000)
    bounds = np.unique(np.abs(t[None, :] - targets[:, None]).argmin(axis=1))  # nearest sample, brute force
    L = np.diff(t[bounds]) * 1e-9
    assert len(res.errors) == len(L) == 299
    np.testing.assert_allclose(res.mean, np.mean(0.05 * L**2 / 2), rtol=1e-9)


def test_interval_errors_skips_intervals_outside_ground_truth():
    t = np.arange(0, 1001, dtype=np.int64) * 1_000_000
    gt = _gt_constant_accel(t[200:801], np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    res = interval_errors(t, np.zeros((len(t), 3)), np.tile([0, 0, G], (len(t), 1)), gt, 0.2, G, 0.05)
    assert len(res.errors) == 3 and res.intervals.skipped_coverage == 2
    assert res.mean < 1e-12


def test_so3_exp_matches_scipy():
    phi = np.random.default_rng(2).normal(size=(50, 3))
    phi[0] = 1e-10
    np.testing.assert_allclose(so3_exp(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)


def test_bad_trajectories_are_named():
    q = np.tile([0, 0, 0, 1.0], (3, 1))
    with pytest.raises(InputError, match=r"est: timestamps must increase strictly; t\[2\]"):
        Trajectory(np.array([0, 5, 5]), np.zeros((3, 3)), q, "est")
    with pytest.raises(InputError, match="quaternion 1 has norm 2"):
        Trajectory(np.array([0, 1, 2]), np.zeros((3, 3)), q * [[1], [2], [1]], "est")
    gt = Trajectory(np.array([0, 1, 2]), np.zeros((3, 3)), q, "gt")
    far = Trajectory(np.array([10**12, 10**12 + 1]), np.zeros((2, 3)), q[:2], "far")
    with pytest.raises(InputError, match="only 0 poses associate"):
        ape_errors(gt, far)


def test_preintegration_module_agrees_with_an_independent_integrator():
    # Two independent implementations of eq. 3 + 4: a step-by-step world-frame reference and
    # kiss_imu.imu's preintegrate + propagate, on random IMU data and start states.
    from deadreckon_reference import dead_reckon
    from kiss_imu.imu import cut_intervals as imu_cut, preintegrate, propagate
    rng = np.random.default_rng(9)
    n = 400
    t = np.cumsum(rng.integers(4_000_000, 6_000_000, n)).astype(np.int64)
    gyro = rng.normal(scale=0.8, size=(n, 3))
    acc = rng.normal(scale=3.0, size=(n, 3)) + [0, 0, G]
    start = np.array([0, 37, 150, 300])
    end = np.array([40, 77, 250, 399])
    R0 = Rotation.random(4, random_state=3).as_matrix()
    v0, p0 = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    g = np.array([0.0, 0.0, -G])
    R1, v1, p1 = dead_reckon(t, gyro, acc, start, end, R0, v0, p0, g)
    iv = imu_cut(t, t[start], t[end])
    pre = preintegrate(iv.gather(gyro), iv.gather(acc), iv.dt, iv.mask)
    R2, v2, p2 = (x.numpy() for x in propagate(R0, v0, p0, pre, tuple(g)))
    np.testing.assert_allclose(R1, R2, atol=1e-10)
    np.testing.assert_allclose(v1, v2, atol=1e-9)
    np.testing.assert_allclose(p1, p2, atol=1e-9)
    # The midpoint step, as the graph and the metrics take it with pgo.integration midpoint.
    R1, v1, p1 = dead_reckon(t, gyro, acc, start, end, R0, v0, p0, g, midpoint=True)
    pre = preintegrate(iv.gather(gyro, True), iv.gather(acc, True), iv.dt, iv.mask, integration="midpoint")
    R2, v2, p2 = (x.numpy() for x in propagate(R0, v0, p0, pre, tuple(g)))
    np.testing.assert_allclose(R1, R2, atol=1e-10)
    np.testing.assert_allclose(v1, v2, atol=1e-9)
    np.testing.assert_allclose(p1, p2, atol=1e-9)


def test_interval_errors_integrate_with_the_step_they_are_given():
    """RPE with integration midpoint equals the independent midpoint dead reckoning from the
    ground-truth start states; with zoh the hold's, and the two differ."""
    from deadreckon_reference import dead_reckon
    rng = np.random.default_rng(4)
    n, dt_ns = 300, 10_000_000
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * dt_ns
    ang = np.cumsum(rng.normal(scale=0.02, size=(n, 3)), 0)
    gt = Trajectory(t, np.cumsum(rng.normal(scale=0.01, size=(n, 3)), 0), Rotation.from_rotvec(ang).as_quat())
    gyro = rng.normal(scale=0.5, size=(n, 3))
    acc = rng.normal(scale=2.0, size=(n, 3)) + [0, 0, G]
    errs = {}
    for integration in ("midpoint", "zoh"):
        res = interval_errors(t, gyro, acc, gt, 0.2, G, 0.05, integration=integration)
        s, e = res.intervals.start, res.intervals.end
        s0, s1 = ground_truth_states(gt, t[s]), ground_truth_states(gt, t[e])
        _, _, p = dead_reckon(t, gyro, acc, s, e, s0.R, s0.v, s0.p, np.array([0.0, 0.0, -G]),
                              midpoint=integration == "midpoint")
        np.testing.assert_allclose(res.errors, np.linalg.norm(p - s1.p, axis=1), rtol=1e-9, atol=1e-12)
        errs[integration] = res.errors
    assert np.abs(errs["midpoint"] - errs["zoh"]).max() > 1e-4
