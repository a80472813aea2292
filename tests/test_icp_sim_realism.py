"""KISS-ICP on the simulator's default scenes: per-pair motion without scale bias (regression).

The scenes of conf/simulation/default.yaml once had so few trees and bushes that the ground rings,
which move with the sensor, dominated KISS-ICP's point-to-point matching and pulled every pair
toward zero motion: wheeled pairs came out 3-18 % short. Here the simulator's own sweeps (no bag
round trip: that path has its own tests) of the first 10 s of the tiny preset's sequences are
registered and compared with the simulator's exact poses at each scan's last point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kiss_imu.config.compose import compose_params
from kiss_imu.config.params import validate_params
from kiss_imu.lidar.odometry import run_odometry
from kiss_imu.lidar.transforms import invert, pose_to_matrix
from kiss_imu.sim import simulate

CONF = Path(__file__).resolve().parents[1] / "conf"
N_SWEEPS = 100  # 10 s at 10 Hz: 2 s rest, ramp, then cruising


@pytest.fixture(scope="module")
def params():
    return validate_params(compose_params(CONF, ["dataset=tiny"]), "conf dataset=tiny")


def odometry_vs_truth(params, key: str, first: int = 0, n: int = N_SWEEPS):
    """(ICP edges, true relative poses (n-1, 4, 4), truth state at the scan ends, scene)."""
    m = simulate.build(params.simulation, key)
    T_il = pose_to_matrix(np.asarray(m.platform.T_imu_lidar))
    scans, t_end = [], []
    rng = simulate.stream(m.seq.seed, 99)
    for i, k in enumerate(range(first, first + n)):
        sw = m.lidar.sweep(k, m.traj, m.scene, rng)
        t = np.broadcast_to(sw.column_ns[None], sw.hit.shape)[sw.hit]
        scans.append((i, sw.xyz[sw.hit], (t - t.min()) * 1e-9))
        t_end.append(int(t.max()))
    t_end = np.asarray(t_end)
    edges = run_odometry(iter(scans), t_end, T_il, params.icp, params.overlap).edges.to_pandas()
    st = m.traj.state(t_end / 1e9)
    T_w = np.tile(np.eye(4), (n, 1, 1))
    T_w[:, :3, :3], T_w[:, :3, 3] = st.rot.as_matrix(), st.p
    return edges, invert(T_w[:-1]) @ T_w[1:], st, m.scene


def pair_stats(edges, T_gt, mask):
    t_icp = pose_to_matrix(edges[["x", "y", "z", "qx", "qy", "qz", "qw"]].to_numpy())[:, :3, 3]
    t_gt = T_gt[:, :3, 3]
    n_gt = np.linalg.norm(t_gt, axis=1)
    ratio = np.linalg.norm(t_icp, axis=1)[mask] / n_gt[mask]
    along = np.einsum("ij,ij->i", t_icp, t_gt)[mask] / n_gt[mask] ** 2  # noise-free scale estimate
    err = np.linalg.norm(t_icp - t_gt, axis=1)[mask]
    return np.median(ratio), np.median(along), np.median(err)


def test_wheeled_garden_pairs_have_no_scale_bias(params):
    edges, T_gt, st, scene = odometry_vs_truth(params, "wheeled_train")
    moving = np.linalg.norm(T_gt[:, :3, 3], axis=1) > 0.05
    rich = moving & ~scene.degenerate(st.p[1:, :2]) & ~st.turning[1:]
    assert rich.sum() >= 50
    ratio, along, err = pair_stats(edges, T_gt, rich)
    # The old sparse garden gave 0.94 here (median error 2.8 cm).
    assert abs(ratio - 1.0) < 0.02, ratio
    assert abs(along - 1.0) < 0.02, along
    assert err < 0.02, err
    assert edges["ok"].all()


def test_quadruped_forest_pairs_have_no_scale_bias(params):
    edges, T_gt, st, scene = odometry_vs_truth(params, "quadruped_train")
    moving = np.linalg.norm(T_gt[:, :3, 3], axis=1) > 0.05
    rich = moving & ~scene.degenerate(st.p[1:, :2])
    assert rich.sum() >= 40
    ratio, along, err = pair_stats(edges, T_gt, rich)
    # Gait sway still costs KISS-ICP a few cm per pair (realistic), but not a 24 % longer path
    # as with 0.3 deg total sway in the sparser forest.
    assert abs(along - 1.0) < 0.1, along
    assert abs(ratio - 1.0) < 0.1, ratio
    assert err < 0.05, err


def test_open_stretch_stays_degenerate(params):
    # wheeled_open's last 6 s have no object within the open radius (and a thinned garden
    # beyond): registration must stay ill-posed there, the point of the sequence. With the
    # dense garden and a 20 m radius KISS-ICP read 0.97 of the motion here.
    key = "wheeled_open"
    lo = params.simulation.sequences[key].degenerate_s[0]
    first = int(np.ceil(lo * 10.0)) + 10  # 1 s into the open stretch
    edges, T_gt, st, scene = odometry_vs_truth(params, key, first=first, n=30)
    assert scene.degenerate(st.p[:, :2]).all()
    moving = np.linalg.norm(T_gt[:, :3, 3], axis=1) > 0.05
    assert moving.sum() >= 25
    _, along, err = pair_stats(edges, T_gt, moving)
    assert along < 0.6, along
    assert err > 0.05, err
