"""lidar_only: the ICP edges chained from the first node, against independent computations."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.eval.lidar_only import chain_poses, constant_velocity_bridge, lidar_only, start_attitude
from kiss_imu.graph import initial_states
from kiss_imu.imu import cut_intervals, preintegrate

G = 9.81


def _truth(n=237, seed=3):
    """Ground-truth world poses of the IMU frame at n nodes (random smooth-ish motion), 10 Hz."""
    rng = np.random.default_rng(seed)
    t = 2_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    rotvec = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:, :3, 3] = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0) + [5.0, -2.0, 1.0]
    return t, T


def _relative(T):
    """Edge k: pose of node k+1 in node k, inverted and composed with plain 4x4 algebra."""
    return np.stack([np.linalg.inv(T[k]) @ T[k + 1] for k in range(len(T) - 1)])


def _loop_chain(rel, start):
    out = [start]
    for X in rel:
        out.append(out[-1] @ X)
    return np.stack(out)


def test_chain_reproduces_ground_truth_up_to_the_start_pose():
    _, T = _truth()
    rel = _relative(T)
    P = chain_poses(rel)
    # started at identity: the truth seen from its first pose
    expect = np.linalg.inv(T[0]) @ T
    np.testing.assert_allclose(P, expect, atol=1e-10)
    # started at the true first pose: the truth itself; and the same as a plain loop
    np.testing.assert_allclose(chain_poses(rel, T[0]), T, atol=1e-10)
    np.testing.assert_allclose(chain_poses(rel, T[0]), _loop_chain(rel, T[0]), atol=1e-10)
    for n in (1, 2, 3, 8, 9):  # powers of two and around them: the doubling scan's edges
        np.testing.assert_allclose(chain_poses(rel[:n]), _loop_chain(rel[:n], np.eye(4)), atol=1e-12)


def test_failed_edges_are_chained_and_counted():
    t, T = _truth(50)
    rel = _relative(T)
    ok = np.ones(len(rel), bool)
    ok[[4, 17, 18]] = False
    R0 = T[0, :3, :3]
    res = lidar_only(t[:-1], t[1:], rel, ok, R0)
    assert res.failed_edges_chained == 3 and res.edges_chained == 49 and res.edges_bridged == 0
    np.testing.assert_array_equal(res.t_ns, t)
    # identity start position: the truth minus its first position
    np.testing.assert_allclose(res.p, T[:, :3, 3] - T[0, :3, 3], atol=1e-10)
    np.testing.assert_allclose(res.R, T[:, :3, :3], atol=1e-10)
    # a failed edge's stored pose (here: a wrong one) is what is chained
    bad = rel.copy()
    bad[17, :3, 3] += [0.5, 0.0, 0.0]
    res_bad = lidar_only(t[:-1], t[1:], bad, ok, R0)
    np.testing.assert_allclose(res_bad.p[18] - res.p[18], R0 @ _loop_chain(rel, np.eye(4))[17][:3, :3] @ [0.5, 0, 0],
                               atol=1e-10)


def test_withheld_edges_bridged_at_constant_velocity():
    t, _ = _truth(40)
    # constant twist in the body frame: a helix; the bridge is exact there
    xi = np.array([0.01, -0.02, 0.05, 0.3, 0.05, 0.01])
    step = lie.se3_exp(xi)
    rel = np.tile(step, (39, 1, 1))
    rel[30:] = np.eye(4)  # what the sensor saw after the outage does not matter here
    w = np.zeros(39, bool)
    w[10:20] = True
    Tb, n, still = constant_velocity_bridge(rel, t[:-1], t[1:], w)
    assert (n, still) == (10, 0)
    np.testing.assert_allclose(Tb[10:20], np.tile(step, (10, 1, 1)), atol=1e-12)
    np.testing.assert_array_equal(Tb[~w], rel[~w])
    # an edge twice as long moves twice as far; a span at the start has no velocity: held still
    t2 = t.copy()
    t2[12:] += 100_000_000
    Tb2, _, _ = constant_velocity_bridge(rel, t2[:-1], t2[1:], w)
    np.testing.assert_allclose(Tb2[11], step @ step, atol=1e-12)
    w0 = np.zeros(39, bool)
    w0[:3] = True
    Tb0, n0, still0 = constant_velocity_bridge(rel, t[:-1], t[1:], w0)
    assert (n0, still0) == (0, 3) and np.allclose(Tb0[:3], np.eye(4))
    res = lidar_only(t[:-1], t[1:], rel, np.ones(39, bool), np.eye(3), w)
    assert res.edges_bridged == 10 and res.edges_chained == 29 and res.failed_edges_chained == 0
    np.testing.assert_allclose(res.p[:31], chain_poses(np.tile(step, (30, 1, 1)))[:, :3, 3], atol=1e-10)


def test_start_attitude_is_the_graphs_initialisation():
    """Static start, tilted IMU: R_w0 takes the measured specific force onto +z, as initial_states does."""
    rate = 200
    t_imu = 1_000_000_000 + np.arange(6 * rate + 1, dtype=np.int64) * (10**9 // rate)
    R_wb = Rotation.from_euler("xy", [0.1, -0.2]).as_matrix()
    acc = np.tile(R_wb.T @ [0, 0, G], (len(t_imu), 1))
    gyro = np.zeros((len(t_imu), 3))
    k = np.arange(0, len(t_imu) - 1, 20)
    ti, tj = t_imu[k[:-1]], t_imu[k[1:]]
    rel = np.tile(np.eye(4), (len(ti), 1, 1))
    ok = np.ones(len(ti), bool)
    R0 = start_attitude(t_imu, gyro, acc, ti, tj, rel, ok, G, 1.0)
    np.testing.assert_allclose(R0 @ acc[0], [0, 0, G], atol=1e-9)
    iv = cut_intervals(t_imu, ti, tj)
    pre = preintegrate(iv.gather(gyro), iv.gather(acc), iv.dt, iv.mask).numpy()
    init = initial_states(np.concatenate([ti[:1], tj]), rel, ok, pre, (0, 0, -G), 1.0)
    np.testing.assert_array_equal(R0, init.R[0])


def test_inputs_are_checked():
    t, T = _truth(6)
    rel = _relative(T)
    bad = rel.copy()
    bad[2, 0, 3] = np.nan
    with pytest.raises(InputError, match="edge 2 has a non-finite pose"):
        lidar_only(t[:-1], t[1:], bad, np.ones(5, bool), np.eye(3))
    ti = t[:-1].copy()
    ti[3] += 1
    with pytest.raises(InputError, match="edge 3 starts at"):
        lidar_only(ti, t[1:], rel, np.ones(5, bool), np.eye(3))
    with pytest.raises(InputError, match=r"expected \(E,4,4\)"):
        chain_poses(rel[:, :3])


def test_evaluate_chains_only_the_edges_the_graphs_keep(tmp_path):
    """An IMU that starts 0.15 s after the first scan and ends 0.25 s before the last: the graphs
    trim the uncovered edges, and the reference is scored over the same poses (trims counted)."""
    from kiss_imu.config import validate_params
    from kiss_imu.eval.fusion import Edges, Solver, Weights, fuse
    from kiss_imu.eval.variants import lidar_only_entry
    from kiss_imu.information import ImuNoise
    from kiss_imu.io.tum import read_tum

    seq = {"dataset": "d", "role": "test", "root": "data/raw/s", "bag": "recording",
           "lidar": {"topic": "/points"}, "imu": {"topic": "/imu"}}
    params = validate_params({"sequences": {"s": seq, "r": dict(seq, role="train")},
                              "datasets": {"d": {"platform": "wheeled"}},
                              "dataset_names": ["d"]})
    t_nodes, T = _truth(40)
    rel = _relative(T)
    rate = 100
    t_imu = np.arange(t_nodes[0], t_nodes[-1] + 1, 10**9 // rate, dtype=np.int64)
    keep = (t_imu >= t_nodes[0] + 150_000_000) & (t_imu <= t_nodes[-1] - 250_000_000)
    t_imu = t_imu[keep]
    imu = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, G], (len(t_imu), 1))  # level and still: only the start attitude
    edges = Edges(t_nodes[:-1], t_nodes[1:], rel, np.full(len(rel), 0.8), np.ones(len(rel), bool))
    entry = lidar_only_entry(tmp_path, t_imu, imu, edges, np.zeros(len(rel), bool), np.zeros((0, 2), np.int64),
                             None, params)
    assert entry["repairs"] == {"edges_trimmed_start": 2, "edges_trimmed_end": 3}
    t_lo, p_lo, q_lo = read_tum(tmp_path / "lidar_only.tum")
    graph = fuse(t_imu, imu[:, :3], imu[:, 3:], edges, ImuNoise.from_params(params.datasets["d"].imu_noise),
                 Weights("fixed"),
                 solver=Solver(variance_estimation=0))
    np.testing.assert_array_equal(t_lo, graph.t_ns)
    np.testing.assert_array_equal(t_lo, t_nodes[2:-3])
    # and it is the chain of the kept edges: relative poses as the ICP edges say
    R_lo = Rotation.from_quat(q_lo).as_matrix()
    for k in (0, 10, len(t_lo) - 2):
        dR = R_lo[k].T @ R_lo[k + 1]
        dp = R_lo[k].T @ (p_lo[k + 1] - p_lo[k])
        np.testing.assert_allclose(dR, rel[k + 2, :3, :3], atol=1e-6)
        np.testing.assert_allclose(dp, rel[k + 2, :3, 3], atol=1e-6)
    assert entry["counts"]["nodes"] == len(t_nodes) - 5
    # the start attitude takes only such edges: an untrimmed set is refused, not guessed at
    with pytest.raises(InputError, match="2 edges at the start and 3 at the end lie outside the IMU stream"):
        start_attitude(t_imu, imu[:, :3], imu[:, 3:], edges.t_i_ns, edges.t_j_ns, rel, edges.ok, G, 1.0)
