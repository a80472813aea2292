"""The symmetric overlap score (paper eq. 7): brute-force reference, symmetry, ranking on ray-cast scans."""

from __future__ import annotations


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kiss_imu.errors import InputError
from kiss_imu.lidar.overlap import lidar_pose_from_imu, overlap, prepare, voxel_downsample, voxel_set
from kiss_imu.lidar.transforms import invert, lidar_to_imu, pose_to_matrix
from test_icp_scene import build_scene, sweep, trajectory


def _random_pose(rng, t_scale=1.0, angle=0.5):
    axis = rng.normal(size=3)
    q = Rotation.from_rotvec(angle * rng.uniform() * axis / np.linalg.norm(axis)).as_quat()
    return pose_to_matrix(np.r_[rng.normal(scale=t_scale, size=3), q])


def _brute_force(a_pts, b_pts, T_a_b, d):
    """Eq. 7 from the full distance matrix, no KD-tree, no shared code path."""
    b_in_a = (T_a_b[:3, :3] @ b_pts.T).T + T_a_b[:3, 3]
    D = np.linalg.norm(a_pts[:, None, :] - b_in_a[None, :, :], axis=2)  # (|A|, |B|), same metric both ways
    frac_b = np.mean(D.min(axis=0) <= d)  # points of B (mapped into A) with a neighbour in A
    frac_a = np.mean(D.min(axis=1) <= d)  # points of A with a neighbour in B
    return 0.5 * (frac_b + frac_a)


def _brute_voxels(xyz, v):
    """First point of every voxel by a plain Python dict."""
    seen = {}
    for k, p in enumerate(xyz):
        seen.setdefault(tuple(np.floor(p / v).astype(int)), k)
    return xyz[sorted(seen.values())]


def test_voxel_downsample_matches_dict_reference():
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-5, 5, size=(3000, 3))
    np.testing.assert_array_equal(voxel_downsample(xyz, 0.7), _brute_voxels(xyz, 0.7))
    # A huge coordinate spread (beyond the packed-key range) takes the fallback path, same answer.
    far = np.r_[xyz, [[1e17, -1e17, 3e16]]]
    np.testing.assert_array_equal(voxel_downsample(far, 0.7), _brute_voxels(far, 0.7))


def _rows(x):
    return x[np.lexsort(x.T[::-1])]


def test_voxel_set_is_the_same_points_as_the_dict_reference():
    # The C++ path (KISS-ICP's voxeliser) returns the same first-per-voxel points in another order;
    # negative coordinates and points on voxel faces check its floor convention.
    rng = np.random.default_rng(4)
    xyz = np.r_[rng.uniform(-5, 5, size=(3000, 3)), np.round(rng.uniform(-5, 5, size=(500, 3)) / 0.5) * 0.5]
    got = voxel_set(xyz, 0.5)
    assert len(got) == len(_brute_voxels(xyz, 0.5)) < len(xyz)
    np.testing.assert_array_equal(_rows(got), _rows(_brute_voxels(xyz, 0.5)))
    far = np.r_[xyz, [[1e17, -1e17, 3e16]]]  # beyond int32 voxel keys: numpy path
    np.testing.assert_array_equal(_rows(voxel_set(far, 0.5)), _rows(_brute_voxels(far, 0.5)))


@pytest.mark.parametrize("seed", range(5))
def test_overlap_equals_brute_force_on_small_clouds(seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-3, 3, size=(400, 3))
    T = _random_pose(rng, 0.3, 0.3)
    # b: part of a seen from another pose, with noise, plus points that overlap nothing
    b = (invert(T)[:3, :3] @ a[:250].T).T + invert(T)[:3, 3] + rng.normal(scale=0.05, size=(250, 3))
    b = np.r_[b, rng.uniform(10, 12, size=(100, 3))]
    pa, pb = prepare(a, 0.25), prepare(b, 0.25)
    for d in (0.05, 0.15, 0.4):
        got = overlap(pa, pb, T, d)
        want = _brute_force(pa.points, pb.points, T, d)
        assert got == pytest.approx(want, abs=1e-12)
    assert 0.0 < overlap(pa, pb, T, 0.15) < 1.0


@pytest.mark.parametrize("seed", range(5))
def test_overlap_is_symmetric(seed):
    rng = np.random.default_rng(10 + seed)
    a, b = rng.uniform(-4, 4, size=(800, 3)), rng.uniform(-4, 4, size=(600, 3))
    T = _random_pose(rng, 0.5, 1.0)
    pa, pb = prepare(a, 0.3), prepare(b, 0.3)
    s_ab, s_ba = overlap(pa, pb, T, 0.35), overlap(pb, pa, invert(T), 0.35)
    # invert(invert(T)) equals T to rounding, which may move a point across the bound at most.
    assert abs(s_ab - s_ba) <= 1.0 / min(pa.n, pb.n)
    assert 0.05 < s_ab < 0.95  # a non-trivial case


def test_overlap_limits():
    rng = np.random.default_rng(5)
    a = prepare(rng.uniform(-5, 5, size=(2000, 3)), 0.2)
    assert overlap(a, a, np.eye(4), 0.01) == 1.0
    far = np.eye(4)
    far[0, 3] = 100.0
    assert overlap(a, a, far, 1.0) == 0.0
    empty = prepare(np.empty((0, 3)), 0.2)
    assert overlap(a, empty, np.eye(4), 0.3) == 0.0


def test_overlap_rejects_bad_input():
    a = prepare(np.zeros((5, 3)), 0.2)
    with pytest.raises(InputError, match="distance = -1"):
        overlap(a, a, np.eye(4), -1.0)
    with pytest.raises(InputError, match=r"finite 4x4"):
        overlap(a, a, np.full((4, 4), np.nan), 0.3)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        prepare(np.zeros((5, 2)), 0.2)
    with pytest.raises(InputError, match="voxel_size = 0"):
        prepare(np.zeros((5, 3)), 0.0)


def test_imu_pose_helper_converts_to_the_lidar_frame():
    rng = np.random.default_rng(8)
    T_il = _random_pose(rng, 0.3, 2.0)           # LiDAR in the IMU frame
    T_w_l = [_random_pose(rng, 5.0, 3.0) for _ in range(2)]  # LiDAR poses in the world
    T_w_i = [T @ invert(T_il) for T in T_w_l]    # IMU poses in the world
    imu_rel = invert(T_w_i[0]) @ T_w_i[1]
    lidar_rel = invert(T_w_l[0]) @ T_w_l[1]
    np.testing.assert_allclose(lidar_pose_from_imu(imu_rel, T_il), lidar_rel, atol=1e-12)
    np.testing.assert_allclose(lidar_to_imu(lidar_rel, T_il), imu_rel, atol=1e-12)


def test_true_pose_ranks_above_perturbed_on_feature_rich_scans():
    # Ray-cast pairs 0.1 s apart along the trajectory (deskewed scans: one pose per sweep), scored
    # with the default params at the true relative pose and 0.3 m / 1 deg away in random directions.
    from kiss_imu.config.icp import OverlapParams

    ov = OverlapParams()
    scene = build_scene("rich")
    rng = np.random.default_rng(1)
    times = np.arange(0.0, 6.0, 0.3)
    Ts = trajectory(np.r_[times, times + 0.1])
    scans = [prepare(sweep(scene, lambda t, T=T: np.repeat(T[None], len(t), 0), 0.0, n_az=1800,
                           noise=0.01, rng=rng)[0], ov.voxel_size, ov.max_range) for T in Ts]
    n = len(times)
    wins, trials, true_scores = 0, 0, []
    for k in range(n):
        T = invert(Ts[k]) @ Ts[n + k]
        s_true = overlap(scans[k], scans[n + k], T, ov.distance)
        true_scores.append(s_true)
        u = rng.normal(size=3)
        T_t = T.copy()
        T_t[:3, 3] += 0.3 * u / np.linalg.norm(u)
        a = rng.normal(size=3)
        T_r = T.copy()
        T_r[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(np.deg2rad(1.0) * a / np.linalg.norm(a)).as_matrix()
        for T_bad in (T_t, T_r):
            wins += s_true > overlap(scans[k], scans[n + k], T_bad, ov.distance)
            trials += 1
    assert wins >= 0.95 * trials, (wins, trials)
    assert np.median(true_scores) > 0.9
