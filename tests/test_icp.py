"""LiDAR odometry: transforms, deskewing, accuracy against ray-cast ground truth, failure flags."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from kiss_imu.config.icp import IcpParams, OverlapParams
from kiss_imu.errors import InputError, ParamsError
from kiss_imu.io.artifacts import write_table
from kiss_imu.lidar.accuracy import edge_errors, summarise
from kiss_imu.lidar.degeneracy import degeneracy, fast_normals, normals
from kiss_imu.lidar.odometry import make_backend, run_odometry
from kiss_imu.lidar.transforms import deskew, invert, matrix_to_pose, pose_to_matrix
from test_icp_scene import sequence

POSE = ["x", "y", "z", "qx", "qy", "qz", "qw"]
# LiDAR 20 cm above and ahead of the IMU, mounted rotated 90 deg about z and slightly tilted.
T_IL = pose_to_matrix(np.r_[0.12, -0.05, 0.2, Rotation.from_euler("xyz", [0.02, -0.03, np.pi / 2]).as_quat()])


def _twist_hat(xi):
    """4x4 matrix of a twist (rho, omega), for scipy's matrix exponential (an independent oracle)."""
    M = np.zeros((4, 4))
    M[:3, :3] = np.array([[0, -xi[5], xi[4]], [xi[5], 0, -xi[3]], [-xi[4], xi[3], 0]])
    M[:3, 3] = xi[:3]
    return M


# -- transforms ------------------------------------------------------------------------------

def test_pose_rows_round_trip_with_positive_qw():
    rng = np.random.default_rng(1)
    q = Rotation.random(50, random_state=2).as_quat()
    rows = np.c_[rng.normal(size=(50, 3)), q]
    back = matrix_to_pose(pose_to_matrix(rows))
    assert np.all(back[:, 6] >= 0)
    np.testing.assert_allclose(back[:, :3], rows[:, :3], atol=1e-14)
    np.testing.assert_allclose(np.abs(np.sum(back[:, 3:] * q, axis=1)), 1.0, atol=1e-12)


def test_deskew_recovers_a_static_scene_seen_under_constant_velocity():
    # Sensor pose at normalised time s: T(s) = T_end exp((s - 1) xi); a world point P is observed at
    # T(s)^-1 P. Deskewing with delta = exp(xi) must give T_end^-1 P for every point.
    rng = np.random.default_rng(2)
    xi = np.array([1.2, -0.1, 0.05, 0.02, -0.03, 0.4])  # one sweep: 1.2 m, 0.4 rad of yaw
    T_end = scipy.linalg.expm(_twist_hat(rng.normal(size=6)))
    P = rng.uniform(-20, 20, size=(500, 3))
    s = rng.uniform(0, 1, size=500)
    T_s = np.stack([T_end @ scipy.linalg.expm(_twist_hat((sk - 1.0) * xi)) for sk in s])
    observed = np.einsum("nij,nj->ni", invert(T_s)[:, :3, :3], P) + invert(T_s)[:, :3, 3]
    want = P @ invert(T_end)[:3, :3].T + invert(T_end)[:3, 3]
    np.testing.assert_allclose(deskew(observed, s, scipy.linalg.expm(_twist_hat(xi))), want, atol=1e-9)
    assert np.abs(observed - want).max() > 1.0  # the case is not trivial


# -- accuracy against ray-cast ground truth -----------------------------------------------------

def _gt_imu(t_end, T_lidar):
    """Ground truth as gt.parquet has it: IMU poses in the world at the scan times."""
    gt = pd.DataFrame(matrix_to_pose(T_lidar @ invert(T_IL)), columns=POSE)
    gt.insert(0, "t_ns", np.round(t_end * 1e9).astype(np.int64))
    return gt


def _run(scans, t_end, icp=None, ov=None):
    it = ((i, xyz, dt) for i, (xyz, dt) in enumerate(scans))
    return run_odometry(it, np.round(t_end * 1e9).astype(np.int64), T_IL, icp or IcpParams(), ov or OverlapParams())


@pytest.fixture(scope="module")
def rich():
    return sequence("rich", n_scans=25, n_az=1800, seed=4)


@pytest.mark.parametrize("icp", [IcpParams(), IcpParams(backend="small_gicp", gicp_type="GICP"),
                                 IcpParams(backend="small_gicp", gicp_type="VGICP")],
                         ids=["kiss_icp", "small_gicp-GICP", "small_gicp-VGICP"])
def test_edges_match_ground_truth_on_a_feature_rich_sequence(rich, icp):
    scans, t_end, T_true = rich
    res = _run(scans, t_end, icp)
    edges = res.edges.to_pandas()
    assert len(edges) == len(scans) - 1 and edges["ok"].all() and (edges["fail_reason"] == "").all()
    np.testing.assert_array_equal(edges["t_j_ns"], np.round(t_end[1:] * 1e9).astype(np.int64))
    stats = summarise(edge_errors(edges, _gt_imu(t_end, T_true)))
    # The bar per 0.1 s pair: median <= 3 cm and 0.2 deg (the robot moves 15 cm per pair).
    assert stats["trans_median_m"] <= 0.03, stats
    assert np.rad2deg(stats["rot_median_rad"]) <= 0.2, stats
    assert stats["trans_p95_m"] <= 0.10, stats
    assert edges["overlap"].median() > 0.9
    if icp.backend == "small_gicp":
        assert (edges["iterations"] >= 1).all()
    else:
        assert (edges["iterations"] == -1).all()  # KISS-ICP's API does not report them


def test_degeneracy_indicator_separates_a_corridor_from_a_rich_scene(rich):
    scans, t_end, _ = rich
    corridor, tc, _ = sequence("corridor", n_scans=8, n_az=1800, seed=5)
    r_rich, r_corr = _run(scans[:8], t_end[:8]), _run(corridor, tc)
    d_rich = r_rich.edges.column("degeneracy").to_numpy()
    d_corr = r_corr.edges.column("degeneracy").to_numpy()
    assert np.isfinite(d_rich).all() and np.isfinite(d_corr).all()
    assert d_corr.max() < 0.2 * d_rich.min(), (d_corr, d_rich)
    # Below min_degeneracy the edge is flagged: sliding along the corridor axis is unobservable.
    assert d_corr.max() < IcpParams().min_degeneracy < d_rich.min()
    assert r_corr.failures == {"degenerate": 7} and not r_rich.failures
    assert set(r_corr.edges.column("fail_reason").to_pylist()) == {"degenerate"}


def test_degeneracy_closed_forms():
    # lambda_min of (1/N) sum n n^T: 0 when a translation keeps every point on its plane, 1/3 for
    # normals spread evenly over directions (a sphere, a box's six equal faces).
    rng = np.random.default_rng(6)
    plane = np.c_[rng.uniform(-20, 20, (4000, 2)), np.full(4000, -1.0)]
    u = rng.normal(size=(4000, 3))
    sphere = 10.0 * u / np.linalg.norm(u, axis=1, keepdims=True)  # rotations are free, translations are not
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            f = rng.uniform(-4, 4, (1500, 3))
            f[:, axis] = sign * 4.0 + (0.5 if axis == 0 else 0.0)
            faces.append(f)
    room = np.concatenate(faces)
    # A corridor along x: walls y = +-2, floor and ceiling; nothing stops sliding along x.
    corridor = np.concatenate([np.c_[rng.uniform(-20, 20, 2000), np.full(2000, s), rng.uniform(-1, 1.5, 2000)]
                               for s in (-2.0, 2.0)]
                              + [np.c_[rng.uniform(-20, 20, 2000), rng.uniform(-2, 2, 2000), np.full(2000, z)]
                                 for z in (-1.0, 1.5)])
    assert degeneracy(plane, 0.5, 10) < 1e-6
    assert degeneracy(corridor, 0.5, 10) < 0.01  # PCA noise only (icp.min_degeneracy 0.08)
    assert degeneracy(sphere, 0.5, 10) == pytest.approx(1 / 3, abs=0.02)
    assert degeneracy(room, 0.5, 10) == pytest.approx(1 / 3, abs=0.03)


def test_fast_normals_equal_the_numpy_pca_reference():
    rng = np.random.default_rng(7)
    pts = rng.uniform(-5, 5, size=(2000, 3)) * [1, 1, 0.05]  # a slab: normals close to +-z
    pts = np.r_[pts, rng.uniform(-5, 5, size=(500, 3))]
    a, b = fast_normals(pts, 10), normals(pts, 10)
    good = np.linalg.norm(a, axis=1) > 0.5
    assert good.mean() > 0.95
    np.testing.assert_allclose(np.abs(np.sum(a[good] * b[good], axis=1)), 1.0, atol=1e-6)


# -- failures are flagged and counted ------------------------------------------------------------

def test_too_few_points_is_flagged_and_bridged_by_constant_velocity(rich):
    scans, t_end, T_true = rich
    scans = list(scans[:10])
    scans[5] = (scans[5][0][:10], scans[5][1][:10])
    res = _run(scans, t_end[:10])
    edges = res.edges.to_pandas()
    # Scan 5 is not registered: both its edges (4: scans 4-5, 5: scans 5-6) are flagged.
    assert res.failures == {"too_few_points": 2}
    assert (edges.loc[[4, 5], "fail_reason"] == "too_few_points").all() and not edges.loc[[4, 5], "ok"].any()
    assert edges.drop(index=[4, 5])["ok"].all()
    err = edge_errors(edges, _gt_imu(t_end[:10], T_true[:10]))
    assert err.loc[[4, 5], "trans_err_m"].max() < 0.05  # bridged by the prediction, still flagged
    assert res.summary()["failed"] == 2


@pytest.mark.parametrize("icp", [IcpParams(), IcpParams(backend="small_gicp", gicp_type="GICP")],
                         ids=["kiss_icp", "small_gicp-GICP"])
def test_a_skipped_scan_leaves_the_motion_model_at_one_period(rich, icp):
    # After scan 5 (too few points) is skipped, scan 6 registers across two periods. The backend's
    # constant-velocity model must still predict one period ahead: it seeds scan 7's registration
    # and its deskewing. Without the skip it predicted two (3-4x the error of a run without a gap).
    scans, t_end, T_true = rich
    T7 = invert(T_true[0]) @ T_true[7]  # the true pose of the next scan in the first scan's frame

    def prediction_error(thin_scan_5):
        s = list(scans[:7])
        if thin_scan_5:
            s[5] = (s[5][0][:10], s[5][1][:10])
        backend = make_backend(icp)
        res = run_odometry(((i, xyz, dt) for i, (xyz, dt) in enumerate(s)), np.round(t_end[:7] * 1e9).astype(np.int64),
                           T_IL, icp, OverlapParams(), backend=backend)
        assert res.failures == ({"too_few_points": 2} if thin_scan_5 else {})
        return np.linalg.norm(backend.predict()[:3, 3] - T7[:3, 3])

    plain = prediction_error(False)
    assert plain < 0.1  # the robot moves 15 cm per scan; the constant-velocity guess is good to ~5 cm
    assert prediction_error(True) < 1.5 * plain


def test_motion_faster_than_the_platform_is_flagged(rich):
    scans, t_end, _ = rich
    res = _run(scans[:6], t_end[:6], IcpParams(max_speed=0.5))  # the robot drives at 1.5 m/s
    assert res.failures["implausible_translation"] == 5
    assert not any(res.edges.column("ok").to_pylist())
    res = _run(scans[:6], t_end[:6], IcpParams(max_rotation_rate=0.01))  # it turns at up to 0.25 rad/s
    assert res.failures["implausible_rotation"] >= 4


def test_constant_point_times_are_repaired_not_fatal(rich):
    scans, t_end, _ = rich
    scans = list(scans[:5])
    scans[3] = (scans[3][0], np.zeros(len(scans[3][1])))  # KISS-ICP would abort the process on these
    res = _run(scans, t_end[:5])
    assert res.repairs == {"scans_without_point_times_not_deskewed": 1}
    assert all(res.edges.column("ok").to_pylist())


def test_kiss_icp_environment_overrides_are_refused(monkeypatch, rich):
    monkeypatch.setenv("KISS_ICP_DATA__MAX_RANGE", "5")
    scans, t_end, _ = rich
    with pytest.raises(ParamsError, match="KISS_ICP_DATA__MAX_RANGE"):
        _run(scans[:2], t_end[:2])


def test_bad_inputs_are_named():
    xyz = np.zeros((200, 3))
    with pytest.raises(InputError, match="scan times must increase"):
        run_odometry([], np.array([0, 100, 100]), T_IL, IcpParams(), OverlapParams())
    with pytest.raises(InputError, match=r"scan 0: expected xyz \(N, 3\)"):
        run_odometry([(0, xyz, np.zeros(3))], np.array([0, 100]), T_IL, IcpParams(), OverlapParams())
    with pytest.raises(ValueError, match="min_range"):  # pydantic's ValidationError
        IcpParams(min_range=5.0, max_range=2.0)


def test_edges_are_byte_identical_across_runs(rich, tmp_path):
    scans, t_end, _ = rich
    paths = []
    for k in range(2):
        paths.append(write_table(_run(scans[:8], t_end[:8]).edges, tmp_path / f"e{k}.parquet"))
    assert paths[0].read_bytes() == paths[1].read_bytes()


# -- edge_errors against a closed form ------------------------------------------------------------

def test_edge_errors_recover_injected_errors():
    # Ground truth with constant world velocity and a fixed-axis constant rotation rate: linear
    # position and slerp interpolation are exact, so errors come out as injected.
    def T_of(t):
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, :3, :3] = Rotation.from_rotvec(np.outer(t, [0.1, -0.2, 0.5])).as_matrix()
        T[:, :3, 3] = np.outer(t, [1.0, 0.3, -0.1]) + [5, 6, 7]
        return T
    t_gt = np.arange(0, 3.0, 0.013)
    gt = pd.DataFrame(matrix_to_pose(T_of(t_gt)), columns=POSE)
    gt.insert(0, "t_ns", np.round(t_gt * 1e9).astype(np.int64))
    t_i = np.arange(0.05, 2.5, 0.1)
    t_i = np.round(t_i * 1e9).astype(np.int64) * 1e-9
    t_j = t_i + 0.1
    T_rel = invert(T_of(t_i)) @ T_of(t_j)
    rng = np.random.default_rng(9)
    trans = rng.uniform(0, 0.1, len(t_i))
    ang = rng.uniform(0, 0.02, len(t_i))
    E = np.tile(np.eye(4), (len(t_i), 1, 1))
    u = rng.normal(size=(len(t_i), 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    E[:, :3, 3] = trans[:, None] * u
    E[:, :3, :3] = Rotation.from_rotvec(ang[:, None] * u[::-1]).as_matrix()
    edges = pd.DataFrame(matrix_to_pose(T_rel @ E), columns=POSE)
    edges.insert(0, "edge", np.arange(len(t_i)))
    edges.insert(1, "t_i_ns", np.round(t_i * 1e9).astype(np.int64))
    edges.insert(2, "t_j_ns", np.round(t_j * 1e9).astype(np.int64))
    err = edge_errors(edges, gt)
    np.testing.assert_allclose(err["trans_err_m"], trans, atol=1e-7)
    np.testing.assert_allclose(err["rot_err_rad"], ang, atol=1e-8)
    with pytest.raises(InputError, match="ground truth spans"):
        edge_errors(edges.assign(t_j_ns=edges["t_j_ns"] + 10**10), gt)


# -- the project's simulator --------------------------------------------------------------------

@pytest.fixture(scope="module")
def sim_train():
    from test_icp_scene import sim_sequence
    return sim_sequence("wheeled_train", n_scans=100)


@pytest.mark.parametrize("icp", [IcpParams(), IcpParams(backend="small_gicp")], ids=["kiss_icp", "small_gicp"])
def test_edges_match_the_simulators_truth(sim_train, icp):
    scans, t_end, T_w_imu, T_il, degenerate = sim_train
    assert not degenerate.any()  # garden scene, objects in range throughout
    res = run_odometry(((i, x, d) for i, (x, d) in enumerate(scans)), t_end, T_il, icp, OverlapParams())
    edges = res.edges.to_pandas()
    gt = pd.DataFrame(matrix_to_pose(T_w_imu), columns=POSE)
    gt.insert(0, "t_ns", t_end)
    err = edge_errors(edges, gt)
    moving = err[err["gt_trans_m"] > 0.05]  # after the initial rest
    assert len(moving) > 60 and edges["ok"].all()
    stats = summarise(moving)
    assert stats["trans_median_m"] <= 0.03, stats
    assert np.rad2deg(stats["rot_median_rad"]) <= 0.2, stats


def test_degeneracy_indicator_is_low_where_the_simulator_sees_only_ground(sim_train):
    from test_icp_scene import sim_sequence
    # The same drive in the simulator's `open` scene: a nearly featureless field.
    scans_o, t_o, _, T_il, degenerate = sim_sequence("wheeled_train", n_scans=30, scene="open")
    assert degenerate.all()
    scans, t_end, _, _, rich_flags = sim_train
    assert not rich_flags[:30].any()
    it = ((i, x, d) for i, (x, d) in enumerate(scans[:30]))
    d_rich = run_odometry(it, t_end[:30], T_il, IcpParams(), OverlapParams()).edges.column("degeneracy").to_numpy()
    it = ((i, x, d) for i, (x, d) in enumerate(scans_o))
    d_open = run_odometry(it, t_o, T_il, IcpParams(), OverlapParams()).edges.column("degeneracy").to_numpy()
    assert np.median(d_open) < 0.2 * np.median(d_rich), (np.median(d_open), np.median(d_rich))
    assert np.mean(d_open < IcpParams().min_degeneracy) > 0.9 and (d_rich > IcpParams().min_degeneracy).all()


def test_small_gicp_deskew_normalises_times_over_the_whole_sweep():
    """The range crop may keep points of one time only: deskewing must not divide 0 by 0."""
    from kiss_imu.lidar.gicp_backend import SmallGicpBackend

    rng = np.random.default_rng(2)
    near = np.c_[rng.uniform(-8, 8, (3000, 2)), rng.uniform(-1, 2, 3000)]
    far = np.array([[150.0, 0.0, 0.0], [0.0, 150.0, 0.0]])  # cropped by max_range 100 m
    xyz = np.r_[near, far]
    dt = np.r_[np.full(len(near), 0.05), [0.0, 0.1]]
    backend = SmallGicpBackend(IcpParams(backend="small_gicp"))
    for _ in range(2):  # the second scan is registered against the first
        reg = backend.register(xyz, dt)
        assert np.isfinite(reg.points).all() and len(reg.points) == len(near)
    assert np.isfinite(reg.pose).all() and reg.n_points > 100


def test_a_non_finite_kiss_icp_alignment_is_a_diverged_scan_and_stays_out_of_the_map(rich):
    # A non-finite KISS-ICP pose used to reach local_map.update, which aborts the whole process
    # inside Sophus ("R is not orthogonal"). Now the scan is flagged diverged, bridged by the
    # prediction, and neither its points nor its pose enter the map or the motion model.
    scans, t_end, T_true = rich
    icp = IcpParams()
    T7 = invert(T_true[0]) @ T_true[7]

    def run(nan_at):
        backend = make_backend(icp)
        registration = backend._odom.registration
        calls = []

        class NanAt:  # KISS-ICP's own registration, but the n-th call returns a non-finite pose
            def align_points_to_map(self, **k):
                calls.append(1)
                T = registration.align_points_to_map(**k)
                return np.full((4, 4), np.nan) if len(calls) == nan_at else T

        backend._odom.registration = NanAt()
        res = run_odometry(((i, xyz, dt) for i, (xyz, dt) in enumerate(scans[:7])),
                           np.round(t_end[:7] * 1e9).astype(np.int64), T_IL, icp, OverlapParams(), backend=backend)
        cloud = np.asarray(backend._odom.local_map.point_cloud())
        return res, np.linalg.norm(backend.predict()[:3, 3] - T7[:3, 3]), cloud

    plain_res, plain, plain_cloud = run(None)
    assert plain_res.failures == {} and plain < 0.1
    res, err, cloud = run(6)  # the 6th call registers scan 5
    edges = res.edges.to_pandas()
    assert edges.loc[[4, 5], "fail_reason"].str.contains("diverged").all() and not edges.loc[[4, 5], "ok"].any()
    assert edges.drop(index=[4, 5])["ok"].all()
    assert np.isfinite(cloud).all() and len(cloud) > 0.5 * len(plain_cloud)
    errors = edge_errors(edges, _gt_imu(t_end[:7], T_true[:7]))
    assert errors.loc[[4, 5], "trans_err_m"].max() < 0.05  # bridged by the prediction
    assert err < 1.5 * plain + 0.02


def test_a_non_finite_small_gicp_alignment_is_a_diverged_scan(rich):
    # small_gicp can return a non-finite transform. The scan is then not registered: it must be
    # flagged diverged and bridged by the prediction like a scan with too few points. Before, it
    # was placed at the previous pose (a zero-motion edge) and became the next scan's target there.
    import small_gicp

    scans, t_end, T_true = rich
    icp = IcpParams(backend="small_gicp", gicp_type="GICP")
    T7 = invert(T_true[0]) @ T_true[7]

    class NanAt:  # small_gicp, but the n-th alignment (scan n; scan 0 has no target) is non-finite
        def __init__(self, n):
            self.n, self.calls = n, 0

        def __getattr__(self, name):
            return getattr(small_gicp, name)

        def align(self, *a, **k):
            res = small_gicp.align(*a, **k)
            self.calls += 1
            if self.calls != self.n:
                return res
            return SimpleNamespace(T_target_source=np.full((4, 4), np.nan), iterations=res.iterations,
                                   converged=res.converged)

    def run(nan_at):
        backend = make_backend(icp)
        backend._sg = NanAt(nan_at)
        res = run_odometry(((i, xyz, dt) for i, (xyz, dt) in enumerate(scans[:7])),
                           np.round(t_end[:7] * 1e9).astype(np.int64), T_IL, icp, OverlapParams(), backend=backend)
        return res, np.linalg.norm(backend.predict()[:3, 3] - T7[:3, 3])

    plain_res, plain = run(None)
    assert plain_res.failures == {} and plain < 0.1
    res, err = run(5)
    edges = res.edges.to_pandas()
    assert edges.loc[[4, 5], "fail_reason"].str.contains("diverged").all() and not edges.loc[[4, 5], "ok"].any()
    # small_gicp said it converged: the edge carries the backend's own flag, not a made-up failure
    assert not edges.loc[[4, 5], "fail_reason"].str.contains("not_converged").any(), edges.loc[[4, 5], "fail_reason"]
    assert edges.drop(index=[4, 5])["ok"].all()
    errors = edge_errors(edges, _gt_imu(t_end[:7], T_true[:7]))
    assert errors.loc[[4, 5], "trans_err_m"].max() < 0.05  # bridged by the prediction, not a zero-motion edge
    assert err < 1.5 * plain
