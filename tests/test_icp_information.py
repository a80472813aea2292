"""Per-edge point-to-plane information of the icp stage: Jacobian, consistency, frames, artifact columns."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
import small_gicp
from scipy.spatial.transform import Rotation

from kiss_imu import lie
from kiss_imu.config.icp import IcpParams, OverlapParams
from kiss_imu.errors import ArtifactError
from kiss_imu.io.artifacts import write_table
from kiss_imu.lidar.backend import Registration
from kiss_imu.lidar.degeneracy import plane_cloud
from kiss_imu.lidar.information import (INFO_COLUMNS, INLIERS_COLUMN, SIGMA_COLUMN, info_from_upper,
                                        info_lidar_to_imu, info_upper, information_from_residuals,
                                        information_from_table, point_to_plane_information,
                                        point_to_plane_jacobian, se3_adjoint)
from kiss_imu.lidar.odometry import EDGE_SCHEMA, run_odometry
from kiss_imu.lidar.transforms import invert
from test_icp import T_IL
from test_icp_scene import sequence


def _random_pose(rng, angle=0.6, dist=2.0):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * angle / np.sqrt(3)).as_matrix()
    T[:3, 3] = rng.normal(size=3) * dist
    return T


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _residuals(T, p, q, n):
    return np.einsum("ij,ij->i", n, p @ T[:3, :3].T + T[:3, 3] - q)


def _fd_jacobian(f, h=1e-6):
    """Central differences of f(xi) (N,) over xi in R^6."""
    cols = []
    for a in range(6):
        d = np.zeros(6)
        d[a] = h
        cols.append((f(d) - f(-d)) / (2 * h))
    return np.stack(cols, axis=1)


# -- Jacobian and frames -----------------------------------------------------------------------

def test_jacobian_equals_finite_differences_of_a_right_perturbation():
    rng = np.random.default_rng(0)
    T = _random_pose(rng)
    p = rng.normal(size=(50, 3)) * 10
    n = _unit(rng.normal(size=(50, 3)))
    q = p @ T[:3, :3].T + T[:3, 3] + rng.normal(size=(50, 3)) * 0.05
    fd = _fd_jacobian(lambda xi: _residuals(T @ lie.se3_exp(xi), p, q, n))
    J = point_to_plane_jacobian(T, p, n)
    np.testing.assert_allclose(J, fd, atol=1e-6)
    # ... and not the left perturbation Exp(xi) T (which differs at a non-identity pose)
    fd_left = _fd_jacobian(lambda xi: _residuals(lie.se3_exp(xi) @ T, p, q, n))
    assert np.abs(J - fd_left).max() > 0.1


def test_numpy_adjoint_is_lies_and_moves_a_right_perturbation():
    rng = np.random.default_rng(1)
    for _ in range(5):
        T, xi = _random_pose(rng), rng.normal(size=6) * 0.3
        A = se3_adjoint(T)
        np.testing.assert_allclose(A, lie.se3_adjoint(T), atol=1e-14)
        # [rot, trans] order: T Exp(xi) T^-1 = Exp(Ad(T) xi)
        np.testing.assert_allclose(T @ lie.se3_exp(xi) @ invert(T), lie.se3_exp(A @ xi), atol=1e-12)


def test_imu_frame_information_equals_a_direct_imu_frame_perturbation():
    """info_imu from the mapping == J_imu^T J_imu / s^2 with J_imu by finite differences of T_imu Exp(d)."""
    rng = np.random.default_rng(2)
    for _ in range(3):
        X, T_l = _random_pose(rng, 1.0, 0.5), _random_pose(rng, 0.1, 0.3)  # a random extrinsic
        p = rng.normal(size=(200, 3)) * 8
        n = _unit(rng.normal(size=(200, 3)))
        q = p @ T_l[:3, :3].T + T_l[:3, 3] + rng.normal(size=(200, 3)) * 0.02
        inf_l = information_from_residuals(T_l, p, q, n, sigma_floor=1e-3)
        assert inf_l.valid and inf_l.sigma > 1e-3
        T_imu = X @ T_l @ invert(X)

        def r_imu(d):  # the residual as a function of the IMU-frame pose's right perturbation
            return _residuals(invert(X) @ (T_imu @ lie.se3_exp(d)) @ X, p, q, n)

        J_imu = _fd_jacobian(r_imu)
        direct = J_imu.T @ J_imu / inf_l.sigma**2
        mapped = info_lidar_to_imu(inf_l.info, X)
        np.testing.assert_allclose(mapped, direct, rtol=1e-6, atol=1e-6 * np.abs(direct).max())
        assert np.abs(mapped - inf_l.info).max() > 1e-2 * np.abs(direct).max()  # the mapping did something


# -- consistency on synthetic scenes -----------------------------------------------------------

def _planes(rng, kinds, sigma=0.01, jitter=0.1):
    """Points of the floor z=0 and the walls x=0, y=-10 on a 1 m grid at half-metre coordinates (so one
    per 1 m voxel), jittered by +-`jitter` along the plane and noisy by `sigma` (isotropic).

    Two draws see the same surface spots up to the jitter, as consecutive LiDAR sweeps do. The planes
    stay 3 m apart, so neither a normal's neighbours nor a correspondence reach another plane.
    """
    g17, g5 = np.arange(17) + 0.5, np.arange(5) + 0.5
    out = []
    for kind in kinds:
        if kind == "floor":
            a, b = np.meshgrid(g17 + 3, g17 - 7, indexing="ij")
            pts = np.c_[a.ravel(), b.ravel(), 0 * a.ravel()]
            tang = (0, 1)
        else:
            a, b = np.meshgrid(g17, g5 + 2, indexing="ij")
            a, b = a.ravel(), b.ravel()
            pts = np.c_[0 * a, a - 7, b] if kind == "wall_x" else np.c_[a + 3, 0 * a - 10, b]
            tang = (1, 2) if kind == "wall_x" else (0, 2)
        pts[:, tang] += rng.uniform(-jitter, jitter, (len(pts), 2))
        out.append(pts)
    pts = np.concatenate(out)
    return pts + rng.normal(size=pts.shape) * sigma


def _register(target_pts, source_pts, T0, k, gate):
    """small_gicp point-to-plane ICP (independent of our code), target normals from k neighbours."""
    tgt = small_gicp.PointCloud(target_pts)
    tree = small_gicp.KdTree(tgt, num_threads=1)
    small_gicp.estimate_normals(tgt, tree, num_neighbors=k, num_threads=1)
    res = small_gicp.align(tgt, small_gicp.PointCloud(source_pts), tree, T0, registration_type="PLANE_ICP",
                           max_correspondence_distance=gate, max_iterations=100, rotation_epsilon=1e-9,
                           translation_epsilon=1e-9, num_threads=1)
    return np.asarray(res.T_target_source)


def test_nees_of_registrations_under_the_information_is_near_the_dof():
    """Monte Carlo over point noise and the initial pose: mean NEES / dof within a factor 1.5 of 1.

    Registration (small_gicp PLANE_ICP) and information use the same voxel sets (one point per
    1 m voxel), so the residuals are independent and the model should be consistent (measured:
    1.07 all, 1.17 rotation, 1.06 translation over the 60 trials).
    """
    rng = np.random.default_rng(3)
    icp = IcpParams()
    k, gate, voxel = icp.degeneracy_neighbors, 0.3, icp.degeneracy_voxel
    T_true = _random_pose(rng, 0.05, 0.15)  # scan j in scan i: a 0.1 s pair
    nees, nees_r, nees_t = [], [], []
    for _ in range(60):
        tgt = plane_cloud(_planes(rng, ["floor", "wall_x", "wall_y"]), voxel, k)
        src_world = plane_cloud(_planes(rng, ["floor", "wall_x", "wall_y"]), voxel, k).points
        src = src_world @ T_true[:3, :3] - T_true[:3, :3].T @ T_true[:3, 3]  # in scan j's frame
        T0 = T_true @ lie.se3_exp(np.r_[rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.05])  # known pose noise
        T_est = _register(tgt.points, src, T0, k, gate)
        inf = point_to_plane_information(tgt, src, T_est, gate, sigma_floor=1e-4)
        assert inf.valid and 0.01 < inf.sigma < 0.02  # ~ sqrt(2) x 1 cm: both scans' noise
        eps = lie.se3_log(invert(T_est) @ T_true)  # T_true = T_est Exp(eps)
        C = np.linalg.inv(inf.info)
        nees.append(eps @ inf.info @ eps / 6)
        nees_r.append(eps[:3] @ np.linalg.solve(C[:3, :3], eps[:3]) / 3)
        nees_t.append(eps[3:] @ np.linalg.solve(C[3:, 3:], eps[3:]) / 3)
    for v in (nees, nees_r, nees_t):
        assert 1 / 1.5 < np.mean(v) < 1.5, (np.mean(nees), np.mean(nees_r), np.mean(nees_t))
    # ... while an information 10x too large (or small) would not pass
    assert not 1 / 1.5 < 10 * np.mean(nees) < 1.5 and not 1 / 1.5 < 0.1 * np.mean(nees) < 1.5


def test_one_plane_collapses_the_information_along_its_free_directions():
    rng = np.random.default_rng(4)
    k = IcpParams().degeneracy_neighbors
    T = _random_pose(rng, 0.3, 0.2)

    def info_of(kinds):
        tgt = plane_cloud(_planes(rng, kinds), 1.0, k)
        src = plane_cloud(_planes(rng, kinds), 1.0, k).points @ T[:3, :3] - T[:3, :3].T @ T[:3, 3]
        inf = point_to_plane_information(tgt, src, T, 0.3, 0.01)
        assert inf.valid  # noisy normals keep H numerically full rank
        # rotations in metres of arc at the RMS range, so that eigenvalues compare across blocks
        D = np.r_[np.full(3, 1 / np.sqrt(np.mean(np.einsum("ij,ij->i", src, src)))), np.ones(3)]
        return inf.info * D[:, None] * D[None, :]

    one, three = info_of(["floor"]), info_of(["floor", "wall_x", "wall_y"])
    # Free motions of the floor in scan j's frame (right perturbation): rotation about its normal
    # m = R^T z, translation along the plane.
    m = T[:3, :3].T @ np.r_[0.0, 0.0, 1.0]
    u1 = _unit(np.cross(m, [1.0, 0.0, 0.0]))
    F = np.zeros((6, 3))
    F[:3, 0], F[3:, 1], F[3:, 2] = m, u1, np.cross(m, u1)
    w, V = np.linalg.eigh(one)
    # the three smallest eigenvalues' eigenvectors span the free directions ...
    assert np.linalg.svd(F.T @ V[:, :3], compute_uv=False).min() > 0.99
    # ... and collapse: below 1e-3 of the constrained ones, and of the three-plane scene's smallest
    w3 = np.linalg.eigvalsh(three)
    assert w[2] < 1e-3 * w[3] and w[2] < 1e-3 * w3[0], (w, w3)
    assert w3[0] > 0.01 * w3[5]  # the three planes constrain every direction (measured: 0.023)


def test_too_few_inliers_or_a_rank_deficient_hessian_give_nan():
    rng = np.random.default_rng(5)
    T = np.eye(4)
    p = rng.normal(size=(6, 3))
    n = _unit(rng.normal(size=(6, 3)))
    few = information_from_residuals(T, p, p, n, 0.01)
    assert not few.valid and few.inliers == 6 and np.isnan(few.sigma)
    # exactly planar, noise-free normals: rank 3
    p = np.c_[rng.uniform(-5, 5, (100, 2)), np.zeros(100)]
    flat = information_from_residuals(T, p, p + rng.normal(size=(100, 3)) * 0.01, np.tile([0.0, 0, 1], (100, 1)), 0.01)
    assert not flat.valid and flat.inliers == 100 and np.isfinite(flat.sigma)


def test_the_floor_bounds_the_information():
    rng = np.random.default_rng(6)
    p = rng.normal(size=(100, 3)) * 5
    n = _unit(rng.normal(size=(100, 3)))
    q = p + n * rng.normal(size=(100, 1)) * 1e-4  # a near-perfect fit
    a = information_from_residuals(np.eye(4), p, q, n, 0.01)
    b = information_from_residuals(np.eye(4), p, q, n, 1e-5)
    assert a.sigma < 2e-4 and a.sigma == b.sigma  # sigma is reported before the floor
    np.testing.assert_allclose(a.info * 0.01**2, b.info * a.sigma**2)


# -- the artifact columns --------------------------------------------------------------------

class _GivenPoses:
    """A backend returning the true poses and the scans as they come; scan `tiny` is a 3-point cluster."""

    def __init__(self, poses, tiny):
        self.k, self.poses, self.tiny = 0, poses, tiny

    def register(self, xyz, dt_s):
        pts = xyz[:3] if self.k == self.tiny else xyz
        pose = self.poses[self.k]
        self.k += 1
        return Registration(pose=pose, points=pts, n_points=len(pts), iterations=-1, converged=True)

    def predict(self):
        return self.poses[self.k]


@pytest.fixture(scope="module")
def scans():
    return sequence("rich", n_scans=6, n_az=900, seed=9)


@pytest.mark.parametrize("workers", [0, 1])
def test_columns_round_trip_and_equal_a_direct_computation(scans, tmp_path, workers):
    s, t_end, T_true = scans
    icp, ov = IcpParams(), OverlapParams()
    poses = invert(T_true[0]) @ T_true  # LiDAR poses in the first scan's frame
    t_ns = np.round(t_end * 1e9).astype(np.int64)
    res = run_odometry(((i, x, d) for i, (x, d) in enumerate(s)), t_ns, T_IL, icp, ov,
                       backend=_GivenPoses(poses, tiny=4), workers=workers)
    names = res.edges.schema.names
    assert names == EDGE_SCHEMA.names and names[-23:] == [*INFO_COLUMNS, SIGMA_COLUMN, INLIERS_COLUMN]
    assert INFO_COLUMNS[:7] == ["info_00", "info_01", "info_02", "info_03", "info_04", "info_05", "info_11"]
    assert len(INFO_COLUMNS) == 21 and INFO_COLUMNS[-1] == "info_55"
    df = pq.read_table(write_table(res.edges, tmp_path / "e.parquet")).to_pandas()
    info = information_from_table(df)
    np.testing.assert_array_equal(info, information_from_table(res.edges))
    assert info.shape == (5, 6, 6)
    # edges 0-2: scans with points; expected from the same functions on the same scans
    planes = [plane_cloud(x, icp.degeneracy_voxel, icp.degeneracy_neighbors) for x, _ in s]
    for e in range(3):
        T_l = invert(poses[e]) @ poses[e + 1]
        inf = point_to_plane_information(planes[e], planes[e + 1].points, T_l, ov.distance,
                                         icp.information_sigma_floor)
        np.testing.assert_array_equal(info[e], info_from_upper(info_upper(info_lidar_to_imu(inf.info, T_IL))))
        assert df[SIGMA_COLUMN][e] == inf.sigma and df[INLIERS_COLUMN][e] == inf.inliers > 100
        assert np.linalg.eigvalsh(info[e])[0] > 0
        np.testing.assert_array_equal(info[e], info[e].T)
    # the 3-point scan 4: its two edges have no information, and are not flagged for it
    assert np.isnan(info[3:]).all() and (df[INLIERS_COLUMN][3:] <= 3).all()
    assert df["ok"].all() and res.summary()["edges_without_information"] == 2
    assert df[INLIERS_COLUMN].dtype == np.int32


def test_information_from_table_names_missing_columns():
    import pandas as pd
    with pytest.raises(ArtifactError, match="info_00"):
        information_from_table(pd.DataFrame({"edge": [0]}))


def test_upper_triangle_round_trip():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(4, 6, 6))
    S = A + np.swapaxes(A, 1, 2)
    u = info_upper(S)
    assert u.shape == (4, 21)
    np.testing.assert_array_equal(info_from_upper(u), S)
    np.testing.assert_array_equal(u[:, 1], S[:, 0, 1])  # info_01
    np.testing.assert_array_equal(u[:, 6], S[:, 1, 1])  # info_11
