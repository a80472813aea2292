"""IMU-aided deskewing (kiss_imu.lidar.deskew, imu_deskew): sweeps with known motion, the static-start
gyro bias, the constant-velocity fallback and its count, and registration on a swaying body."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from kiss_imu.config.icp import IcpParams, OverlapParams
from kiss_imu.lidar.accuracy import edge_errors, summarise
from kiss_imu.lidar.deskew import trajectory_motion
from kiss_imu.lidar.imu_deskew import FALLBACK_REPAIR, GyroDeskew, TrajectoryDeskew
from kiss_imu.lidar.odometry import run_odometry
from kiss_imu.lidar.transforms import invert, matrix_to_pose, pose_to_matrix

T0_NS = 1_700_000_000_000_000_000
G = np.array([0.0, 0.0, -9.81])
T_IL = pose_to_matrix(np.r_[[0.12, -0.05, 0.30], Rotation.from_euler("zyx", [30, 2, -3], degrees=True).as_quat()])
POSE = ["x", "y", "z", "qx", "qy", "qz", "qw"]


class Motion:
    """A body (IMU frame) pose R(t), p(t) in the world with its exact rate, velocity and specific force."""

    def __init__(self, rot, pos):
        self.rot, self.pos = rot, pos  # t (N,) -> (N, 3, 3), (N, 3)

    def rate(self, t, h=1e-6):  # body rate by central difference (error O(h^2))
        return Rotation.from_matrix(np.swapaxes(self.rot(t - h), 1, 2) @ self.rot(t + h)).as_rotvec() / (2 * h)

    def vel(self, t, h=1e-6):
        return (self.pos(t + h) - self.pos(t - h)) / (2 * h)

    def specific_force(self, t, h=1e-4):
        a_w = (self.pos(t + h) - 2 * self.pos(t) + self.pos(t - h)) / h ** 2
        return np.einsum("nji,nj->ni", self.rot(t), a_w - G)

    def imu(self, t0, t1, rate_hz=400.0, bias_g=np.zeros(3), bias_a=np.zeros(3)):
        t = np.arange(t0, t1, 1.0 / rate_hz)
        g, a = self.rate(t) + bias_g, self.specific_force(t) + bias_a
        return pd.DataFrame({"t_ns": T0_NS + np.round(t * 1e9).astype(np.int64), "gx": g[:, 0], "gy": g[:, 1],
                             "gz": g[:, 2], "ax": a[:, 0], "ay": a[:, 1], "az": a[:, 2]})

    def state(self, t, bias_g=np.zeros(3), bias_a=np.zeros(3)):
        t = np.atleast_1d(float(t))
        return {"R": self.rot(t)[0], "p": self.pos(t)[0], "v": self.vel(t)[0], "bg": bias_g, "ba": bias_a}


def _observe(motion: Motion, X: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World points X seen from the LiDAR at times t (one time per point)."""
    R, p = motion.rot(t), motion.pos(t)
    x_imu = np.einsum("nji,nj->ni", R, X - p)
    return (x_imu - T_IL[:3, 3]) @ T_IL[:3, :3]


def _sweep(motion, t_start, t_end, n=4000, seed=0):
    """Points 2-20 m away (a 400 Hz gyro's sampling limits the rotation to ~30 urad on the sway below:
    0.6 mm at 20 m)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3)) * [1, 1, 0.2]
    X = motion.pos(np.array([t_end]))[0] + d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(2, 20, (n, 1))
    t = np.sort(rng.uniform(t_start, t_end, n))
    t[-1] = t_end
    return _observe(motion, X, t), t - t_start, _observe(motion, X, np.full(n, t_end))


def _ns(t):
    return T0_NS + np.round(np.asarray(t) * 1e9).astype(np.int64)


def test_gyro_deskew_is_exact_for_a_constant_rate_and_velocity():
    R0 = Rotation.from_euler("zyx", [40, 5, -8], degrees=True).as_matrix()
    w, v = np.array([0.3, -0.2, 1.5]), np.array([1.2, 0.4, 0.1])
    m = Motion(lambda t: R0 @ Rotation.from_rotvec(np.outer(t, w)).as_matrix(), lambda t: np.outer(t, v))
    bias = np.array([0.01, -0.02, 0.005])
    t_end = np.array([0.0, 0.1, 0.2])
    t_start = t_end - 0.1
    xyz, dt, truth = _sweep(m, t_start[2], t_end[2])
    d = GyroDeskew(m.imu(-0.15, 0.25, bias_g=bias), _ns(t_start), _ns(t_end), T_IL, 0.05, 0.05, 0.02)
    d.bias = bias  # as a static start would have measured it
    # The edge ending at this scan (1 -> 2), in the IMU frame: with it the constant world velocity is
    # exact in this frame. (The odometry passes the previous edge, 0 -> 1: the next test.)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = m.rot(t_end), m.pos(t_end)
    out = d(2, xyz, dt, invert(T[1]) @ T[2])
    # Raw points are off by up to tens of cm; the deskewed ones match the view from the last point's
    # pose (time rounding to 1 ns is all that is left).
    assert np.abs(xyz - truth).max() > 0.3
    assert np.abs(out - truth).max() < 1e-6
    d.bias = np.zeros(3)  # the same sweep without the bias: a measurable error (the test can fail)
    assert np.abs(d(2, xyz, dt, invert(T[1]) @ T[2]) - truth).max() > 1e-3


def test_gyro_deskew_takes_the_previous_edges_velocity_over_its_own_period():
    # Scan times 0, 0.1, 0.3 s (the scan at 0.2 s dropped): the odometry gives scan 2 the edge 0 -> 1,
    # 0.1 s long, while scan 2 is 0.2 s after scan 1. Straight constant velocity, no rotation: exact.
    R0 = Rotation.from_euler("zyx", [40, 5, -8], degrees=True).as_matrix()
    v = np.array([1.2, 0.4, 0.1])
    m = Motion(lambda t: np.broadcast_to(R0, (len(np.atleast_1d(t)), 3, 3)), lambda t: np.outer(t, v))
    t_end = np.array([0.0, 0.1, 0.3])
    t_start = t_end - 0.1
    xyz, dt, truth = _sweep(m, t_start[2], t_end[2])
    d = GyroDeskew(m.imu(-0.15, 0.35), _ns(t_start), _ns(t_end), T_IL, 0.05, 0.05, 0.02)
    d.bias = np.zeros(3)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = m.rot(t_end), m.pos(t_end)
    out = d(2, xyz, dt, invert(T[0]) @ T[1])
    assert np.linalg.norm(xyz - truth, axis=1).max() > 0.1
    assert np.abs(out - truth).max() < 1e-6  # divided by the 0.2 s gap instead: off by 6 cm


def _swaying():
    """A trotting-like body: forward 1 m/s, 2 Hz yaw/roll sway, 4 Hz bounce."""
    def rot(t):
        t = np.asarray(t, float)
        return Rotation.from_euler("zyx", np.c_[0.2 * t + 0.08 * np.sin(2 * np.pi * 2 * t),
                                                0.03 * np.sin(2 * np.pi * 4 * t + 0.3),
                                                0.05 * np.sin(2 * np.pi * 2 * t + 1.0)]).as_matrix()

    def pos(t):
        t = np.asarray(t, float)
        return np.c_[1.0 * t, 0.03 * np.sin(2 * np.pi * 2 * t), 0.5 + 0.02 * np.sin(2 * np.pi * 4 * t)]
    return Motion(rot, pos)


def test_trajectory_deskew_follows_a_swaying_body_to_under_a_millimetre():
    m = _swaying()
    bg, ba = np.array([0.004, -0.01, 0.02]), np.array([0.05, -0.03, 0.1])
    imu = m.imu(-0.1, 1.1, bias_g=bg, bias_a=ba)
    t_end = np.arange(0.0, 1.01, 0.1)
    t_start = t_end - 0.1
    nodes = pd.DataFrame({"t_ns": _ns(t_end)})
    for k, name in enumerate(POSE):
        T = np.tile(np.eye(4), (len(t_end), 1, 1))
        T[:, :3, :3], T[:, :3, 3] = m.rot(t_end), m.pos(t_end)
        nodes[name] = matrix_to_pose(T)[:, k]
    for c, vals in (("v", m.vel(t_end)), ("bg", np.tile(bg, (len(t_end), 1))), ("ba", np.tile(ba, (len(t_end), 1)))):
        for a, col in zip("xyz", vals.T):
            nodes[f"{c}{a}"] = col
    d = TrajectoryDeskew(imu, nodes, _ns(t_start), _ns(t_end), T_IL, 0.05)
    gyro_only = GyroDeskew(imu, _ns(t_start), _ns(t_end), T_IL, 0.05, 0.05, 0.02)
    gyro_only.bias = bg
    for i in (0, 5, 7):  # the first scan has no previous state: integrated backwards from its own
        xyz, dt, truth = _sweep(m, t_start[i], t_end[i], seed=i)
        err = np.linalg.norm(d(i, xyz, dt, None) - truth, axis=1)
        assert err.max() < 1e-3, (i, err.max())
        if i:  # constant velocity cannot follow the sway: millimetres to centimetres
            T_prev = invert(pose_to_matrix(nodes[POSE].to_numpy()[i - 1])) @ pose_to_matrix(nodes[POSE].to_numpy()[i])
            assert np.linalg.norm(gyro_only(i, xyz, dt, T_prev) - truth, axis=1).max() > 3e-3
    # The motion itself: knot poses relative to the last scan's, against the truth.
    t_ref = t_end[7]
    ref = m.state(t_ref)
    taus = np.linspace(-0.1, 0.0, 23)
    win = d.imu.window(_ns(t_ref - 0.1), _ns(t_ref), _ns(t_ref))
    motion = trajectory_motion(win[0], win[1], win[2], -0.1, {**m.state(t_end[6], bg, ba), "tau": -0.1},
                               {**ref, "bg": bg, "ba": ba})
    R, p = motion.pose_at(taus)
    R_true = np.einsum("ji,njk->nik", ref["R"], m.rot(t_ref + taus))
    p_true = (m.pos(t_ref + taus) - ref["p"]) @ ref["R"]
    assert np.abs(p - p_true).max() < 2e-5
    assert np.linalg.norm(Rotation.from_matrix(np.swapaxes(R_true, 1, 2) @ R).as_rotvec(), axis=1).max() < 3e-5
    # A graph state the trajectory does not have: no deskew (the odometry falls back and counts it).
    assert TrajectoryDeskew(imu, nodes.iloc[:3], _ns(t_start), _ns(t_end), T_IL, 0.05)(5, xyz, dt, None) is None


def test_static_start_measures_the_gyro_bias_and_then_holds_it():
    m = Motion(lambda t: np.tile(np.eye(3), (len(np.atleast_1d(t)), 1, 1)), lambda t: np.zeros((len(np.atleast_1d(t)), 3)))
    bias = np.array([0.012, -0.007, 0.003])
    imu = m.imu(-0.2, 2.0, bias_g=bias)
    rng = np.random.default_rng(0)
    imu[["gx", "gy", "gz"]] += rng.normal(0, 1e-3, (len(imu), 3))
    t_end = np.arange(0.0, 1.5, 0.1)
    t = imu["t_ns"].to_numpy()
    mean_to = lambda k: imu.loc[(t >= _ns(t_end[0] - 0.1)) & (t <= _ns(t_end[k])), ["gx", "gy", "gz"]].mean().to_numpy()  # noqa: E731
    d = GyroDeskew(imu, _ns(t_end - 0.1), _ns(t_end), T_IL, 0.05, 0.05, 0.02)
    # Taken to start still: the first sweep is deskewed with the mean rate over itself.
    np.testing.assert_allclose(d.bias, mean_to(0), atol=1e-15)
    d.observe(0, None)
    for i in range(1, 8):
        d.observe(i, np.eye(4))
        np.testing.assert_allclose(d.bias, mean_to(i + 1), atol=1e-15)  # for the next sweep
    assert np.abs(d.bias - bias).max() < 5e-4
    moving = np.eye(4)
    moving[0, 3] = 0.1  # 1 m/s: the static start is over, it ended with edge 7
    d.observe(8, moving)
    np.testing.assert_allclose(d.bias, mean_to(7), atol=1e-15)
    held = d.bias.copy()
    d.observe(9, np.eye(4))
    np.testing.assert_array_equal(d.bias, held)
    # Moving from the first edge: no static start, no bias.
    d = GyroDeskew(imu, _ns(t_end - 0.1), _ns(t_end), T_IL, 0.05, 0.05, 0.02)
    d.observe(0, None)
    d.observe(1, moving)
    np.testing.assert_array_equal(d.bias, np.zeros(3))


def test_gyro_deskew_answers_none_outside_the_imu_and_across_a_gap():
    m = _swaying()
    imu = m.imu(0.0, 0.5)
    t_end = np.arange(0.1, 1.0, 0.1)
    d = GyroDeskew(imu, _ns(t_end - 0.1), _ns(t_end), T_IL, 0.05, 0.05, 0.02)
    xyz, dt, _ = _sweep(m, t_end[2] - 0.1, t_end[2])
    assert d(2, xyz, dt, None) is not None
    xyz, dt, _ = _sweep(m, t_end[6] - 0.1, t_end[6])
    assert d(6, xyz, dt, None) is None  # after the IMU's end
    gap = imu[(imu["t_ns"] < _ns(0.22)) | (imu["t_ns"] > _ns(0.29))]
    d = GyroDeskew(gap, _ns(t_end - 0.1), _ns(t_end), T_IL, 0.05, 0.05, 0.02)
    xyz, dt, _ = _sweep(m, t_end[2] - 0.1, t_end[2])
    assert d(2, xyz, dt, None) is None  # a 70 ms gap inside the sweep


# -- registration ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def swaying_sequence():
    from test_icp_scene import build_scene, sweep
    m = _swaying()
    scene = build_scene("rich")

    def lidar_pose(t):  # the scene helper moves the LiDAR: its pose is the body's times the extrinsic
        t = np.atleast_1d(np.asarray(t, float))
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, :3, :3], T[:, :3, 3] = m.rot(t), m.pos(t)
        return T @ T_IL
    rng = np.random.default_rng(5)
    scans, t_end = [], []
    for k in range(16):
        xyz, dts, te = sweep(scene, lidar_pose, k * 0.1, 0.1, n_az=900, noise=0.005, rng=rng)
        scans.append((xyz, dts))
        t_end.append(te)
    t_end = np.asarray(t_end)
    return m, scans, t_end


def _edges(m, scans, t_end, deskew, deskewer=None):
    t_ns = _ns(t_end)
    res = run_odometry(((i, x, d) for i, (x, d) in enumerate(scans)), t_ns, T_IL, IcpParams(deskew=deskew),
                       OverlapParams(), workers=0, deskewer=deskewer)
    T = np.tile(np.eye(4), (len(t_end), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = m.rot(t_end), m.pos(t_end)
    gt = pd.DataFrame(matrix_to_pose(T), columns=POSE)
    gt.insert(0, "t_ns", t_ns)
    return res, summarise(edge_errors(res.edges.to_pandas(), gt))


def test_imu_deskew_beats_constant_velocity_on_a_swaying_body_and_counts_its_fallbacks(swaying_sequence):
    m, scans, t_end = swaying_sequence
    t_start = _ns(t_end - np.array([d.max() for _, d in scans]))
    _, cv = _edges(m, scans, t_end, "constant_velocity")
    imu = m.imu(-0.2, 1.0)  # ends before the last 6 scans
    res, gy = _edges(m, scans, t_end, "imu", GyroDeskew(imu, t_start, _ns(t_end), T_IL, 0.05, 0.05, 0.02))
    assert res.repairs[FALLBACK_REPAIR] == int(np.sum(_ns(t_end) > imu["t_ns"].iloc[-1] + 5 * 10**7))
    assert res.repairs[FALLBACK_REPAIR] >= 5
    res, full = _edges(m, scans, t_end, "imu", GyroDeskew(m.imu(-0.2, 2.0), t_start, _ns(t_end), T_IL,
                                                          0.05, 0.05, 0.02))
    assert res.repairs[FALLBACK_REPAIR] == 0
    assert full["rot_median_rad"] < 0.5 * cv["rot_median_rad"], (full, cv)
    assert full["trans_median_m"] < cv["trans_median_m"], (full, cv)
