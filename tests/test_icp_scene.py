"""A small ray-cast world for the LiDAR tests (open3d RaycastingScene), and checks of it.

Scenes: `rich` (ground, a walled yard, boxes and pillars of several sizes and yaws) and
`corridor` (ground, ceiling and two long parallel walls: translation along x is unobservable).
`sweep` casts one spinning 16-beam sweep from a moving sensor: every point is expressed in the
sensor frame at its own firing time, as a real LiDAR reports it.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from kiss_imu import lie

HEIGHT = 1.0  # sensor height above the ground (m)


def _box(size, centre, yaw=0.0) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(-np.asarray(size, dtype=float) / 2.0)
    m.rotate(Rotation.from_euler("z", yaw).as_matrix(), center=(0, 0, 0))
    m.translate(np.asarray(centre, dtype=float))
    return m


def build_scene(kind: str = "rich") -> o3d.t.geometry.RaycastingScene:
    meshes = [_box((400, 400, 0.2), (0, 0, -HEIGHT - 0.1))]
    if kind == "rich":
        meshes += [_box((80, 0.5, 6), (10, 22, 2)), _box((80, 0.5, 6), (10, -22, 2)),
                   _box((0.5, 44, 6), (-25, 0, 2)), _box((0.5, 44, 6), (45, 0, 2))]
        rng = np.random.default_rng(7)
        for _ in range(40):
            size = rng.uniform([0.5, 0.5, 0.5], [4, 4, 4])
            centre = np.r_[rng.uniform(-20, 40), rng.uniform(-18, 18), size[2] / 2 - HEIGHT]
            if abs(centre[1]) < 3.5 and -5 < centre[0] < 30:
                continue  # keep the driving lane free
            meshes.append(_box(size, centre, rng.uniform(0, np.pi)))
    elif kind == "corridor":
        meshes += [_box((600, 0.3, 5), (0, 2.5, 1.5)), _box((600, 0.3, 5), (0, -2.5, 1.5)),
                   _box((600, 6, 0.3), (0, 0, 3.0))]
    else:
        raise ValueError(kind)
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return scene


def trajectory(t: np.ndarray, speed: float = 1.5, yaw_rate: float = 0.25, tilt: float = 0.004) -> np.ndarray:
    """Smooth LiDAR poses in the world (4x4 per time): forward drive, weaving yaw, roll/pitch of `tilt` rad.

    Ground rings are fixed in the sensor frame, so ICP on 16 beams under-reads roll/pitch rates
    ("ring locking"); `tilt` = 0.004 rad is a wheeled robot on smooth ground (see docs/icp.md).
    """
    t = np.asarray(t, dtype=np.float64)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    yaw = (yaw_rate / 0.8) * np.sin(0.8 * t)
    T[:, :3, :3] = Rotation.from_euler("zyx", np.c_[yaw, tilt * np.sin(2.0 * t), 0.75 * tilt * np.sin(3.1 * t)]).as_matrix()
    T[:, 0, 3] = speed * t
    T[:, 1, 3] = 0.4 * np.sin(0.5 * t)
    T[:, 2, 3] = 0.03 * np.sin(1.7 * t)
    return T


def beam_dirs(n_beams: int = 16, n_az: int = 900, fov_deg=(-15.0, 15.0)) -> np.ndarray:
    """Unit ray directions (n_az, n_beams, 3) of a spinning LiDAR in its own frame, azimuth-major."""
    el = np.deg2rad(np.linspace(*fov_deg, n_beams))
    az = 2 * np.pi * np.arange(n_az) / n_az
    A, E = np.meshgrid(az, el, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)


def sweep(scene, pose_fn, t_start: float, period: float = 0.1, n_beams: int = 16, n_az: int = 900,
          noise: float = 0.0, rng: np.random.Generator | None = None, max_range: float = 100.0):
    """One sweep: (xyz in the sensor frame at each point's time, dt_s from the sweep start, t_end)."""
    d = beam_dirs(n_beams, n_az)
    dt_az = period * np.arange(n_az) / n_az
    T = pose_fn(t_start + dt_az)  # (n_az, 4, 4)
    dw = np.einsum("aij,abj->abi", T[:, :3, :3], d)
    origin = np.broadcast_to(T[:, None, :3, 3], dw.shape)
    rays = np.concatenate([origin, dw], axis=-1).reshape(-1, 6).astype(np.float32)
    r = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    if noise:
        r = r + rng.normal(0.0, noise, r.shape)
    dts = np.repeat(dt_az, n_beams)
    keep = np.isfinite(r) & (r < max_range)
    xyz = d.reshape(-1, 3)[keep] * r[keep, None]
    return xyz, dts[keep], t_start + dt_az[-1]


def sequence(kind: str = "rich", n_scans: int = 20, period: float = 0.1, noise: float = 0.01, seed: int = 0,
             pose_fn=trajectory, n_az: int = 900):
    """Scans (list of (xyz, dt_s)), their end times (s) and the true LiDAR poses at those times."""
    scene = build_scene(kind)
    rng = np.random.default_rng(seed)
    scans, t_end = [], []
    for k in range(n_scans):
        xyz, dts, te = sweep(scene, pose_fn, k * period, period, n_az=n_az, noise=noise, rng=rng)
        scans.append((xyz, dts))
        t_end.append(te)
    t_end = np.asarray(t_end)
    return scans, t_end, pose_fn(t_end)


def constant_twist(xi: np.ndarray, T0: np.ndarray | None = None):
    """Pose function T(t) = T0 exp(t xi), xi = (v, omega) in the body frame: constant body velocity."""
    T0 = np.eye(4) if T0 is None else T0
    xi_rt = np.r_[xi[3:], xi[:3]]  # kiss_imu.lie orders twists [rot, trans]
    return lambda t: T0 @ lie.se3_exp(np.asarray(t, dtype=np.float64)[:, None] * xi_rt)


# -- checks of the helper itself -----------------------------------------------------------

def test_ground_ranges_match_closed_form():
    # A static sensor HEIGHT above an empty ground: a beam at elevation e < 0 hits at HEIGHT/sin(-e).
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_box((400, 400, 0.2), (0, 0, -HEIGHT - 0.1))))
    xyz, dts, _ = sweep(scene, constant_twist(np.zeros(6)), 0.0, n_az=90)
    r = np.linalg.norm(xyz, axis=1)
    sin_e = -xyz[:, 2] / r
    assert len(xyz) == 90 * 8  # the 8 downward beams of 16 in [-15, 15] deg hit, the others miss
    np.testing.assert_allclose(r, HEIGHT / sin_e, rtol=1e-5)
    np.testing.assert_allclose(xyz[:, 2], -HEIGHT, atol=2e-5)
    assert dts.min() == 0.0 and np.all(np.diff(dts) >= 0)


def test_points_are_in_the_sensor_frame_at_their_own_time():
    # Moving sensor: mapping each point with the pose at its time puts it back on the ground plane.
    scene = build_scene("corridor")
    pose_fn = constant_twist(np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.5]))
    xyz, dts, _ = sweep(scene, pose_fn, 0.3, n_az=180)
    T = pose_fn(0.3 + dts)
    world = np.einsum("nij,nj->ni", T[:, :3, :3], xyz) + T[:, :3, 3]
    # Every point re-projected with the pose at its own time lies on one of the corridor's inner
    # faces: ground z = -1, ceiling underside z = 2.85, walls |y| = 2.35.
    def off_surface(w):
        return np.min(np.abs(np.c_[w[:, 2] + HEIGHT, w[:, 2] - 2.85, np.abs(w[:, 1]) - 2.35]), axis=1)
    assert len(world) > 2000 and off_surface(world).max() < 1e-4
    # With the pose at the sweep start instead, points fired later are off by the motion since.
    T0 = pose_fn(np.full(len(dts), 0.3))
    wrong = np.einsum("nij,nj->ni", T0[:, :3, :3], xyz) + T0[:, :3, 3]
    assert np.percentile(off_surface(wrong), 90) > 0.05


# -- the project's simulator (kiss_imu.sim), as the pipeline's default data uses it -----------

def sim_sequence(key: str, preset: str = "tiny", n_scans: int | None = None, **overrides):
    """Sweeps of simulator sequence `key` of conf/dataset/<preset>.yaml, straight from kiss_imu.sim.

    `overrides` replace keys of that sequence's entry (e.g. scene="open").

    Returns scans [(xyz, dt_s)], t_end_ns (last point of each sweep), true IMU poses in the
    world at those times (4x4), T_imu_lidar (4x4) and per-scan `degenerate` flags.
    """
    from pathlib import Path

    import yaml

    from kiss_imu.config.sim import SimulationParams
    from kiss_imu.lidar.transforms import pose_to_matrix
    from itertools import islice

    from kiss_imu.sim.simulate import build, sweeps

    conf = Path(__file__).resolve().parent.parent / "conf"
    sim = yaml.safe_load((conf / "simulation" / "default.yaml").read_text())
    seqs = yaml.safe_load((conf / "dataset" / f"{preset}.yaml").read_text())["simulation"]["sequences"]
    sim["sequences"] = {key: {**seqs[key], **overrides}}
    m = build(SimulationParams.model_validate(sim), key)
    scans, t_end = [], []
    for sw in islice(sweeps(m), n_scans):  # the sweeps the bag would hold (n_scans None: all)
        hit = sw.hit
        t_pt = np.broadcast_to(sw.column_ns[None, :], hit.shape)[hit]
        scans.append((sw.xyz[hit], (t_pt - t_pt.min()) * 1e-9))
        t_end.append(int(t_pt.max()))
    t_end = np.asarray(t_end, dtype=np.int64)
    st = m.traj.state(t_end / 1e9)
    T_w_imu = np.tile(np.eye(4), (len(t_end), 1, 1))
    T_w_imu[:, :3, :3] = st.rot.as_matrix()
    T_w_imu[:, :3, 3] = st.p
    return scans, t_end, T_w_imu, pose_to_matrix(np.asarray(m.platform.T_imu_lidar)), m.scene.degenerate(st.p[:, :2])
