"""An IMU dropout inside the scans: the edges over it get no IMU factor (a held sample is not a
measurement), their ICP factors bridge it, and an edge with neither is an error."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph.sequence import Edges, Solver, Weights, solve_sequence
from kiss_imu.imu import gap_intervals
from kiss_imu.information import ImuNoise

RATE = 200
STEP = 10**9 // RATE
GAP = (1_020_000_000, 1_480_000_000)  # samples strictly inside are lost: a 0.46 s dropout
NOISE = ImuNoise(1e-4, 1e-5, 1e-3, 1e-4, 1e-3, 1e-2)


def _turning_in_place(T=3.0):
    """A platform that stands still and turns about the vertical at a varying rate (1 rad/s peak
    inside the dropout): the specific force is gravity, exact; edges at 10 Hz, exact."""
    t = np.arange(int(T * RATE) + 1, dtype=np.int64) * STEP
    s = t * 1e-9
    yaw = 0.5 * (1 - np.cos(2.0 * s))  # rate sin(2 s): varies across the gap
    R = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    gyro = np.c_[0 * s, 0 * s, np.sin(2.0 * s)]
    acc = np.einsum("nji,j->ni", R, np.array([0.0, 0.0, 9.81]))
    k = np.arange(0, len(t), RATE // 10)
    Tn = np.tile(np.eye(4), (len(k), 1, 1))
    Tn[:, :3, :3] = R[k]
    Z = np.linalg.inv(Tn[:-1]) @ Tn[1:]
    info = np.broadcast_to(np.diag([1e6] * 3 + [1e4] * 3), (len(Z), 6, 6)).copy()
    edges = Edges(t[k][:-1], t[k][1:], Z, np.full(len(Z), 0.8), np.ones(len(Z), bool), info)
    keep = ~((t > GAP[0]) & (t < GAP[1]))
    return t[keep], gyro[keep], acc[keep], edges, R[k]


def test_gap_intervals_marks_the_edges_a_dropout_overlaps():
    t, *_, edges, _ = _turning_in_place()
    gap = gap_intervals(t, edges.t_i_ns, edges.t_j_ns)
    # edges [1.0, 1.1] .. [1.4, 1.5] s each hold one sample for 0.08-0.1 s, over 5 sample periods
    assert np.flatnonzero(gap).tolist() == [10, 11, 12, 13, 14]
    full = np.arange(0, 3 * 10**9 + 1, STEP, dtype=np.int64)
    assert not gap_intervals(full, edges.t_i_ns, edges.t_j_ns).any()


def test_edges_over_a_dropout_follow_their_icp_factors():
    t, gyro, acc, edges, R_true = _turning_in_place()
    solver = Solver(robust="none", variance_estimation=0, icp_errors="edge")
    res = solve_sequence(t, gyro, acc, edges, NOISE, Weights("fixed"), solver=solver)
    assert res.repairs["imu_gap_edges"] == 5 and res.summary["imu_factors"] == len(edges) - 5
    # relative yaw over the dropout against the truth: ICP's (exact) edges, not the held sample
    from kiss_imu.imu import preintegrate_stream
    truth = R_true[10].T @ R_true[15]
    got = np.linalg.norm(lie.so3_log((res.states.R[10].T @ res.states.R[15]).T @ truth))
    # what the held samples give over the same span: the rotation the dropped factors would pull towards
    held = preintegrate_stream(t, gyro, acc, edges.t_i_ns[10:11], edges.t_j_ns[14:15], eta=NOISE.eta)
    held_err = np.linalg.norm(lie.so3_log(np.asarray(held.dR[0]).T @ truth))
    assert held_err > 0.01 and got < 1e-3 * held_err
    # such a factor would be far from the truth in its own sigma: > 100 sigma on edge 12 alone
    pre = preintegrate_stream(t, gyro, acc, edges.t_i_ns[12:13], edges.t_j_ns[12:13], eta=NOISE.eta)
    err = np.linalg.norm(lie.so3_log(np.asarray(pre.dR[0]).T @ (R_true[12].T @ R_true[13])))
    assert err / np.sqrt(pre.cov[0, 2, 2]) > 100


def test_an_edge_over_a_dropout_without_an_icp_factor_is_an_error():
    t, gyro, acc, edges, _ = _turning_in_place()
    withheld = np.zeros(len(edges), bool)
    withheld[12] = True
    with pytest.raises(InputError, match=r"rec: edge 12 \(1 in all\) spans an IMU gap and has no usable ICP factor"):
        solve_sequence(t, gyro, acc, edges, NOISE, Weights("fixed"), withheld=withheld,
                       solver=Solver(robust="none", variance_estimation=0, icp_errors="edge"), source="rec")
