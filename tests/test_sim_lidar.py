"""Rays hit the mesh where the geometry says; each column is cast from the pose at its own time."""

import numpy as np
from scipy.spatial.transform import Rotation

from kiss_imu.config.sim import LidarParams, MotionOverrides, PlatformParams, SceneParams
from kiss_imu.sim.lidar import SpinningLidar
from kiss_imu.sim.scenes import Scene, build_scene
from kiss_imu.sim.terrain import Terrain
from kiss_imu.sim.trajectory import Motion, Trajectory

EXT = [0.1, 0.05, 0.3, *Rotation.from_euler("ZYX", [10.0, -3.0, 2.0], degrees=True).as_quat()]
LIDAR = LidarParams(layout="velodyne", beams=16, vfov_deg=(-15.0, 15.0), columns=360, range_noise_m=0.0,
                    dropout=0.0, max_range_m=200.0)


def straight_run():
    rng = np.random.default_rng(4)
    flat = Terrain.random(rng, 0.0, 40.0, 0.0)
    plat = PlatformParams(kind="wheeled", turns_per_min=0.0, meander_deg=0.0, speed_mps=2.0)
    return Trajectory(Motion.resolve(plat, MotionOverrides()), 10.0, 2.0, flat, rng)


def plane_and_wall(heading: float, wall_at: float) -> Scene:
    """Ground z = 0 and a wall facing the robot at distance `wall_at` along its heading."""
    u, n = np.array([np.cos(heading), np.sin(heading), 0]), np.array([-np.sin(heading), np.cos(heading), 0])
    g = 300.0
    ground = np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]], float)
    c = wall_at * u
    wall = np.array([c - 80 * n - [0, 0, 1], c + 80 * n - [0, 0, 1], c + 80 * n + [0, 0, 30], c - 80 * n + [0, 0, 30]])
    v = np.vstack([ground, wall])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return Scene(v, f, np.zeros((0, 2)), np.array([-g, -g]), np.array([g, g]), 10.0)


def world_points(lidar, sweep, traj, ts):
    """Map each column's points to world with the pose at time(s) ts."""
    st = traj.state(ts)
    r_wl = (st.rot * lidar.r_il).as_matrix()
    o = st.p + st.rot.apply(lidar.t_il)
    return np.einsum("cij,bcj->bci", r_wl, sweep.xyz) + o[None]


def test_static_ranges_match_the_analytic_plane():
    traj = straight_run()
    scene = plane_and_wall(traj.yaw0, 1000.0)  # wall out of range: ground only
    lidar = SpinningLidar(LIDAR, EXT)
    sw = lidar.sweep(0, traj, scene, np.random.default_rng(0))  # t in [0, 0.1] s: at rest
    st = traj.state(np.array([0.0]))
    r_wl = (st.rot[0] * lidar.r_il).as_matrix()
    origin_z = (st.p[0] + st.rot[0].apply(lidar.t_il))[2]
    dz = np.einsum("ij,bcj->bci", r_wl, lidar.dirs)[..., 2]
    expected = np.where(dz < 0, -origin_z / np.where(dz < 0, dz, -1), np.nan)  # ray-plane intersection
    down = dz < -0.01
    assert down.sum() > 100
    np.testing.assert_allclose(sw.range_m[down], expected[down], rtol=2e-5)
    assert np.isnan(sw.range_m[dz > 0.01]).all()  # upward beams see sky


def test_moving_sweep_lands_on_the_geometry_only_with_per_column_poses():
    traj = straight_run()
    scene = plane_and_wall(traj.yaw0, 30.0)
    lidar = SpinningLidar(LIDAR, EXT)
    k = 50  # t = 5.0 .. 5.1 s, cruising at 2 m/s towards the wall
    sw = lidar.sweep(k, traj, scene, np.random.default_rng(0))
    u = np.array([np.cos(traj.yaw0), np.sin(traj.yaw0), 0.0])
    hit = sw.hit
    pw = world_points(lidar, sw, traj, sw.column_ns / 1e9)[hit]
    resid = np.minimum(np.abs(pw[:, 2]), np.abs(pw @ u - 30.0))  # distance to ground or wall
    assert hit.sum() > 1000 and (np.abs(pw @ u - 30.0) < 1e-3).sum() > 100
    assert resid.max() < 2e-3
    # One pose for the whole sweep (no motion distortion) would misplace the wall by up to v * 0.1 s.
    p0 = world_points(lidar, sw, traj, np.full(len(sw.column_ns), sw.column_ns[0] / 1e9))[hit]
    on_wall = np.abs(pw @ u - 30.0) < 1e-3
    assert np.abs(p0[on_wall] @ u - 30.0).max() > 0.1


def test_noise_and_dropout_statistics():
    traj = straight_run()
    scene = plane_and_wall(traj.yaw0, 1000.0)
    clean = SpinningLidar(LIDAR, EXT).sweep(0, traj, scene, np.random.default_rng(0))
    noisy_p = LIDAR.model_copy(update={"range_noise_m": 0.03, "dropout": 0.2})
    noisy = SpinningLidar(noisy_p, EXT).sweep(0, traj, scene, np.random.default_rng(1))
    both = clean.hit & noisy.hit
    np.testing.assert_allclose((noisy.range_m - clean.range_m)[both].std(), 0.03, rtol=0.1)
    np.testing.assert_allclose(1 - noisy.hit.sum() / clean.hit.sum(), 0.2, atol=0.03)


def test_built_scene_keeps_objects_off_the_path_and_open_stretch_is_degenerate():
    rng = np.random.default_rng(2)
    params = SceneParams(kind="garden", trees_per_ha=200.0, bushes_per_ha=200.0, walls=3, margin_m=20.0)
    terrain = Terrain.random(rng, 0.4, 40.0, 0.05)
    path = np.column_stack([np.linspace(0, 80, 400), np.zeros(400)])
    scene = build_scene(params, terrain, path, path[300:], rng)
    # Casting straight down from above the path hits the ground (no object on the path).
    o = np.column_stack([path, np.full(len(path), 30.0)])
    t, _ = scene.cast(o, np.tile([0.0, 0.0, -1.0], (len(path), 1)))
    far = path[:, 0] < 40.0  # over 20 m (open_radius_m) from the open stretch: full ground bumps
    np.testing.assert_allclose((30.0 - t)[far], terrain.height(path[far]), atol=0.02)
    # In the open stretch the ground is smooth: only the ridden long-wavelength relief remains.
    np.testing.assert_allclose((30.0 - t)[300:], terrain.ride.height(path[300:]), atol=0.01)
    assert np.abs(terrain.bumps.height(path[300:])).max() > 0.03  # so the check above can fail
    deg = scene.degenerate(path)
    assert deg[310:].all() and not deg[:200].any()
