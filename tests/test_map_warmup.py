"""KISS-ICP's local map warmed by a backward pass over the recording's start (lidar/map_warmup.py)."""

from collections import Counter

import numpy as np
import pytest

from scipy.spatial.transform import Rotation

from kiss_imu.config.icp import IcpParams
from kiss_imu.lidar.backend import Registration
from kiss_imu.lidar.map_warmup import backward_warm_map, warm_span, warmed_backend
from kiss_imu.lidar.odometry import clean_scan
from kiss_imu.lidar.transforms import invert

T_NS = (np.arange(400) * 100_000_000 + 7).astype(np.int64)  # 10 Hz, 40 s


def test_warm_span_closed_forms():
    assert warm_span(T_NS, 15.0) == (300, 150)  # scans 0..300 are the first 30 s, 0..150 the first 15 s
    assert warm_span(T_NS[:80], 15.0) == (79, 39)  # 7.9 s: the whole recording, its first half kept
    assert warm_span(T_NS, 0.05) == (1, 0)


def _se3(rotvec, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), t
    return T


def _pose(i):
    return _se3([0.01 * i, -0.02 * i, 0.03 * i], [0.5 * i, 0.1 * i, 0.0])


class FakeBackend:
    """Registers scan k (told apart by its first point) at a known pose; records the order."""

    def __init__(self, diverge_at=None):
        self.order, self.diverge_at = [], diverge_at

    def register(self, xyz, dt_s):
        i = int(round(xyz[0, 0] * 1000))
        assert dt_s is None  # the backward pass never lets the backend deskew at its own velocity
        self.order.append(i)
        pose = np.full((4, 4), np.nan) if i == self.diverge_at else _pose(i)
        return Registration(pose=pose, points=xyz + 1.0, n_points=len(xyz), iterations=-1, converged=True)


def _scan(i, n=200):
    xyz = np.random.default_rng(i).uniform(2, 20, (n, 3))
    xyz[0] = [i / 1000, 3.0, 3.0]
    return xyz, np.linspace(0, 0.1, n)


def test_backward_pass_order_kept_scans_and_their_frame():
    icp = IcpParams(min_points=100)
    deskewed = []

    def deskew(i, xyz, dt):
        deskewed.append(i)
        return None if i == 7 else xyz  # scan 7: no trajectory over its sweep
    few = {5}  # scan 5 has too few points in range
    scan = lambda i: _scan(i, 50 if i in few else 200)  # noqa: E731
    back = FakeBackend()
    warm = backward_warm_map(scan, T_NS, deskew, back, icp, 2.0)
    last, keep = warm_span(T_NS, 2.0)
    assert back.order == [i for i in range(last, -1, -1) if i not in few]
    assert deskewed == back.order
    assert warm.repairs == Counter(warmup_scans_too_few_points=1, warmup_sweeps_not_deskewed=1)
    assert warm.backward_scans == last + 1 and len(warm.frames) == keep  # 0..keep less scan 5
    kept = [i for i in range(keep, -1, -1) if i not in few]
    to_first = invert(_pose(0))
    for k, i in enumerate(kept):  # poses relative to scan 0, frames as the backend returned them
        np.testing.assert_allclose(warm.poses[k], to_first @ _pose(i), atol=1e-12)
        np.testing.assert_allclose(warm.frames[k], _scan(i)[0] + 1.0)
    np.testing.assert_allclose(warm.poses[-1], np.eye(4), atol=1e-12)


@pytest.mark.parametrize("case", ["diverged", "scan 0 empty", "too short"])
def test_no_warm_map_where_it_cannot_be_built(case):
    icp = IcpParams(min_points=100)
    if case == "diverged":
        warm = backward_warm_map(_scan, T_NS, None, FakeBackend(diverge_at=9), icp, 2.0)
    elif case == "scan 0 empty":
        warm = backward_warm_map(lambda i: _scan(i, 10 if i == 0 else 200), T_NS, None, FakeBackend(), icp, 2.0)
    else:
        warm = backward_warm_map(_scan, T_NS[:2], None, FakeBackend(), icp, 2.0)
    assert warm is None


def test_kiss_icp_map_is_preloaded_in_scan_zeros_frame_and_small_gicp_keeps_none():
    """The backward pass starts at its latest scan, 1 m from scan 0; the forward backend's map must
    still be in scan 0's frame: scan 0's own sweep registers at the identity (in scan 20's frame it
    would be 1 m off), and so does a still sensor's."""
    from test_icp_scene import build_scene, sweep

    scene = build_scene("rich")
    icp = IcpParams()

    class Reader:
        def __init__(self, poses):
            self.poses = poses

        def scan(self, i):
            xyz, dt, _ = sweep(scene, lambda t, P=self.poses[i]: np.broadcast_to(P, (len(np.atleast_1d(t)), 4, 4)), 0.0)
            return xyz, dt

    t_ns = T_NS[:30]
    for poses in ([_se3([0.0, 0.0, 0.002 * i], [0.05 * i, 0.0, 0.0]) for i in range(30)], [np.eye(4)] * 30):
        backend, summary = warmed_backend(Reader(poses), t_ns, None, icp, 1.0, source="drive")
        assert summary["backward_scans"] == 21 and summary["kept_scans"] == 11 and summary["map_points"] > 1000
        assert summary["repairs"] == {"warmup_sweeps_not_deskewed": 21}  # no deskewer given
        reg = backend.register(*clean_scan(*Reader(poses).scan(0), 0, Counter(), "drive"))
        np.testing.assert_allclose(reg.pose[:3, 3], 0.0, atol=0.02)  # the backward chain drifts by mm
        assert Rotation.from_matrix(reg.pose[:3, :3]).magnitude() < 3e-3
    gicp, none = warmed_backend(Reader(poses), t_ns, None, IcpParams(backend="small_gicp"), 1.0, source="still")
    assert none is None and not hasattr(gicp, "preload_map")
    cold, none = warmed_backend(Reader(poses), t_ns, None, icp, 0.0, source="still")
    assert none is None and len(cold._odom.local_map.point_cloud()) == 0
