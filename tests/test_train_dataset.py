"""Building training samples: label chaining, ground-truth states, segments, splits, windows."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pandas as pd
import pytest
import torch

from kiss_imu.errors import InputError
from kiss_imu.lie import matrix_to_quat
from kiss_imu.train.dataset import (EdgeStates, build_interval_set, chain_segments, ground_truth_states,
                                    pseudo_label_states, split_indices, split_segments)
from test_train_sim import position, rotation, simulate, velocity


def _labels(n=6, t0=1_000, step=100_000_000, valid=None):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    df = pd.DataFrame({"edge": np.arange(n), "t_i_ns": t0 + np.arange(n) * step,
                       "t_j_ns": t0 + (np.arange(n) + 1) * step, "source": "icp"})
    for k, c in enumerate(("px", "py", "pz")):
        df[c] = rng.normal(size=n)
    for k, c in enumerate(("rqx", "rqy", "rqz", "rqw")):
        df[c] = q[:, k]
    for c in ("vx", "vy", "vz"):
        df[c] = rng.normal(size=n)
    df["valid"] = True if valid is None else valid
    return df


def _nodes(n=7, t0=1_000, step=100_000_000):
    """PGO nodes at every scan time; node k at x = 0.5 + 10 k (distinct from any label)."""
    k = np.arange(n)
    return pd.DataFrame({"node": k, "t_ns": t0 + k * step, "x": 0.5 + 10.0 * k, "y": -1.0, "z": 2.0, "qx": 0.0,
                         "qy": 0.0, "qz": np.sin(0.2), "qw": np.cos(0.2), "vx": 1.0 + k, "vy": 0.0, "vz": 0.0})


NODES = _nodes()


def test_pseudo_label_states_chain_from_node0_and_previous_labels():
    df = _labels()
    st = pseudo_label_states(df, NODES)
    np.testing.assert_allclose(st.p_i[0], [0.5, -1.0, 2.0])
    np.testing.assert_allclose(st.v_i[0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(matrix_to_quat(st.R_i[0]), [0, 0, np.sin(0.2), np.cos(0.2)], atol=1e-12)
    np.testing.assert_allclose(st.p_i[1:], df[["px", "py", "pz"]].to_numpy()[:-1])
    np.testing.assert_allclose(st.R_i[1:], st.R_j[:-1])
    q = df[["rqx", "rqy", "rqz", "rqw"]].to_numpy()
    q = np.where(q[:, 3:] < 0, -q, q)
    np.testing.assert_allclose(matrix_to_quat(st.R_j), q, atol=1e-12)
    assert st.usable.all()


def test_after_an_invalid_label_the_next_edge_starts_at_the_pgo_node():
    df = _labels(valid=[True, True, False, True, True, True])
    st = pseudo_label_states(df, NODES)
    assert st.usable.tolist() == [True, True, False, True, True, True]
    assert st.dropped["label_invalid"] == 1 and st.dropped["no_start_state"] == 0
    np.testing.assert_allclose(st.p_i[3], [30.5, -1.0, 2.0])  # node 3, not the invalid label 2
    np.testing.assert_allclose(st.v_i[3], [4.0, 0.0, 0.0])
    np.testing.assert_allclose(st.p_i[4], df[["px", "py", "pz"]].to_numpy()[3])  # chained again


def test_non_contiguous_edges_and_bad_times_are_caught():
    df = _labels()
    df.loc[3:, ["t_i_ns", "t_j_ns"]] += 5  # a gap between edge 2 and 3, and no node at edge 3's start
    st = pseudo_label_states(df, NODES)
    assert st.usable.tolist() == [True, True, True, False, True, True]
    assert st.dropped["no_start_state"] == 1
    df = _labels()
    df.loc[2, "t_j_ns"] = df.loc[2, "t_i_ns"]
    with pytest.raises(InputError, match=r"lbl\.parquet: edge 2 has t_j_ns .* <= t_i_ns"):
        pseudo_label_states(df, NODES, where="lbl.parquet")


def test_nan_label_values_make_the_edge_unusable():
    df = _labels()
    df.loc[4, "px"] = np.nan
    st = pseudo_label_states(df, NODES)
    assert st.usable.tolist() == [True, True, True, True, False, True]
    assert np.isfinite(st.p_j).all() and np.isfinite(st.R_j).all()
    np.testing.assert_allclose(st.p_i[5], [50.5, -1.0, 2.0])


def test_pgo_anchor_starts_every_interval_at_the_pgo_node_and_applies_the_label_pose():
    """anchor='pgo': start = node at t_i; end = node pose composed with the label's relative
    pose (x..qw), velocity = node velocity at t_j. A missing node or invalid label drops it."""
    from kiss_imu.lie import quat_to_matrix
    df = _labels(valid=[True, True, True, False, True, True])
    rng = np.random.default_rng(5)
    rel = rng.normal(size=(6, 4))
    rel /= np.linalg.norm(rel, axis=1, keepdims=True)
    for k, c in enumerate(("qx", "qy", "qz", "qw")):
        df[c] = rel[:, k]
    for c in ("x", "y", "z"):
        df[c] = rng.normal(size=6)
    nodes = NODES.drop(index=5)  # no node at edge 4's end / edge 5's start
    st = pseudo_label_states(df, nodes, anchor="pgo")
    assert st.usable.tolist() == [True, True, True, False, False, False]
    assert st.dropped == {"label_invalid": 1, "no_start_state": 2}
    Rn = quat_to_matrix(NODES[["qx", "qy", "qz", "qw"]].to_numpy())
    for e in (0, 2):
        np.testing.assert_allclose(st.p_i[e], NODES[["x", "y", "z"]].to_numpy()[e])
        np.testing.assert_allclose(st.v_i[e], NODES[["vx", "vy", "vz"]].to_numpy()[e])
        np.testing.assert_allclose(st.R_j[e], Rn[e] @ quat_to_matrix(rel[e]), atol=1e-12)
        np.testing.assert_allclose(st.p_j[e], NODES[["x", "y", "z"]].to_numpy()[e]
                                   + Rn[e] @ df[["x", "y", "z"]].to_numpy()[e], atol=1e-12)
        np.testing.assert_allclose(st.v_j[e], NODES[["vx", "vy", "vz"]].to_numpy()[e + 1])
    with pytest.raises(ValueError, match="anchor = 'x'"):
        pseudo_label_states(df, nodes, anchor="x")


def test_ground_truth_states_match_the_analytic_trajectory():
    t0 = 1_000_000_000
    t_ns = t0 + np.arange(0, 4001) * 2_500_000  # 400 Hz for 10 s
    ts = (t_ns - t0) * 1e-9
    q = matrix_to_quat(rotation(ts))
    p = position(ts)
    gt = pd.DataFrame({"t_ns": t_ns, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
                       "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]})
    ti = t0 + np.arange(5, 95) * 100_000_000 + 1_234_567
    tj = ti + 100_000_000
    st = ground_truth_states(gt, ti, tj)
    sj = (tj - t0) * 1e-9
    assert st.usable.all()
    np.testing.assert_allclose(st.p_j, position(sj), atol=2e-5)
    np.testing.assert_allclose(st.v_j, velocity(sj), atol=2e-3)
    np.testing.assert_allclose(st.R_j, rotation(sj), atol=1e-5)
    outside = ground_truth_states(gt, np.array([t0 - 10]), np.array([t0 + 100_000_000]))
    assert not outside.usable[0] and outside.dropped["outside_ground_truth"] == 1


def test_segments_take_the_first_start_and_last_end():
    st = pseudo_label_states(_labels(valid=[True, True, True, False, True, True]), NODES)
    seg = chain_segments(st, 2)
    assert len(seg) == 5
    np.testing.assert_array_equal(seg.t_i_ns, st.t_i_ns[:5])
    np.testing.assert_array_equal(seg.t_j_ns, st.t_j_ns[1:])
    np.testing.assert_allclose(seg.p_j, st.p_j[1:])
    np.testing.assert_allclose(seg.R_i, st.R_i[:5])
    assert seg.usable.tolist() == [True, True, False, False, True]
    gap = _labels()
    gap.loc[3:, ["t_i_ns", "t_j_ns"]] += 5
    st = pseudo_label_states(gap, pd.concat([NODES, NODES.iloc[3:4].assign(t_ns=NODES.t_ns[3] + 5)])
                             .sort_values("t_ns"))
    assert st.usable.all()  # edge 3 starts at a node, but does not continue edge 2
    assert chain_segments(st, 2).usable.tolist() == [True, True, False, True, True]


@pytest.mark.parametrize("ratio,n_train", [(1.0, 80), (0.6, 48), (0.2, 16)])
def test_split_holds_out_the_tail_and_uses_the_ratio_of_the_rest(ratio, n_train):
    tr, va = split_indices(100, 0.2, ratio)
    assert len(tr) == n_train and va.tolist() == list(range(80, 100))
    assert tr.tolist() == list(range(n_train))


def test_windows_hold_the_interval_samples_after_their_context():
    seq, _ = simulate(duration_s=3.0)
    ctx = 7
    ds = build_interval_set([seq], ctx)
    assert len(ds) == len(seq.states)
    for b in (0, 5, len(ds) - 1):
        idx = ds.index[b][ds.mask[b]]
        local = idx - ds.win_start[b] - ctx
        # stream rows of the steps are the raw samples of this interval, consecutive
        assert torch.equal(idx, torch.arange(int(idx[0]), int(idx[0]) + len(idx)))
        start_sample = int(np.searchsorted(seq.t_ns, int(ds.t_start_ns[b]), side="right") - 1)
        np.testing.assert_array_equal(ds.stream[idx].numpy(), seq.imu[start_sample:start_sample + len(idx)])
        # the window opens `ctx` rows before the first step
        assert int(ds.win_start[b]) == int(idx[0]) - ctx
        assert int(local[-1]) + ctx < ds.window
        np.testing.assert_allclose(float(ds.dt[b].sum()), (int(ds.t_end_ns[b]) - int(ds.t_start_ns[b])) * 1e-9,
                                   atol=1e-12)


def test_midpoint_steps_match_the_graph_preintegration_of_the_corrected_stream():
    """With pgo.integration midpoint the loss integrates the corrected samples as the graph does
    (preintegrate_stream on the corrected stream, interpolated): a correction that is a function of
    each sample alone must give the graph's deltas exactly, the zero-order hold not."""
    from kiss_imu.imu import preintegrate, preintegrate_stream
    from kiss_imu.train.loop import corrected_steps

    seq, _ = simulate(duration_s=3.0)
    f = lambda x: 0.02 * torch.sin(3.0 * x) + torch.tensor([1e-3, -2e-3, 5e-4, 0.05, -0.03, 0.02])  # noqa: E731
    truth = preintegrate_stream(seq.t_ns, *np.split(seq.imu + f(torch.from_numpy(seq.imu)).numpy(), 2, axis=1),
                                seq.states.t_i_ns, seq.states.t_j_ns, integration="midpoint", jacobians=False)
    out = {}
    for integration in ("midpoint", "zoh"):
        ds = build_interval_set([seq], 7, integration)
        assert (ds.frac is not None) == (integration == "midpoint")
        rows = ds.win_start[:, None] + torch.arange(ds.window)
        win = ds.stream[rows]
        corrected, _ = corrected_steps(ds, f(win), torch.ones_like(win))
        pre = preintegrate(corrected[..., :3], corrected[..., 3:], ds.dt, ds.mask, integration=integration)
        out[integration] = max(float((pre.dv - torch.from_numpy(truth.dv)).abs().max()),
                               float((pre.dR - torch.from_numpy(truth.dR)).abs().max()))
        assert len(ds) == len(seq.states)
    assert out["midpoint"] < 1e-12
    assert out["zoh"] > 1e-6


def test_intervals_outside_the_imu_or_over_a_gap_are_dropped_and_counted():
    seq, _ = simulate(duration_s=3.0)
    keep = np.ones(len(seq.t_ns), bool)
    keep[200:230] = False  # 0.15 s gap at 1.0 s
    seq.t_ns, seq.imu = seq.t_ns[keep], seq.imu[keep]
    st = seq.states
    st.t_j_ns[-1] = seq.t_ns[-1] + 1  # ends after the IMU
    ds = build_interval_set([seq], 5)
    # samples are missing from one period after sample 199 to sample 200; holding sample
    # 199 for more than 5 periods (25 ms) of an interval makes it a gap interval
    gap_lo, gap_hi = seq.t_ns[199] + 5_000_000, seq.t_ns[200]
    overlap = np.minimum(st.t_j_ns, gap_hi) - np.maximum(st.t_i_ns, gap_lo)
    over_gap = int((overlap > 25_000_000).sum())
    assert over_gap == 2
    assert ds.dropped == {"outside_imu": 1, "imu_gap": over_gap}
    assert len(ds) == len(st) - 1 - over_gap
    kept_overlap = np.minimum(ds.t_end_ns.numpy(), gap_hi) - np.maximum(ds.t_start_ns.numpy(), gap_lo)
    assert (kept_overlap <= 0).all()


def _chain(n, unusable=()):
    t = np.arange(n + 1, dtype=np.int64) * 100_000_000
    eye, z = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
    ok = np.ones(n, bool)
    ok[list(unusable)] = False
    return EdgeStates(t[:-1], t[1:], eye, z, z, eye, z, z, ok, Counter())


@pytest.mark.parametrize("length", [1, 3, 5])
def test_split_by_edge_then_segments_shares_no_edge_between_train_and_validation(length):
    edges = _chain(50, unusable=[7])
    fit, tr, val, va = split_segments(edges, length, 0.2, 1.0)
    spans = lambda segs, idx: [(a, b) for a, b in zip(segs.t_i_ns[idx], segs.t_j_ns[idx])]  # noqa: E731
    last_train_end = max(b for _, b in spans(fit, tr))
    first_val_start = min(a for a, _ in spans(val, va))
    assert last_train_end <= first_val_start  # no shared edge, so no shared label
    # validation is the tail 20 % of the 49 usable edges: 10 edges, length - 1 fewer segments
    assert first_val_start == edges.t_i_ns[40] and len(va) == 10 - length + 1
    assert all(b - a == length * 100_000_000 for a, b in spans(fit, tr) + spans(val, va))
    # sliding segments made first and split afterwards would cross the boundary
    old = chain_segments(edges, length)
    ok = np.flatnonzero(old.usable)
    old_tr, old_va = split_indices(len(ok), 0.2, 1.0)
    crosses = old.t_j_ns[ok[old_tr]].max() > old.t_i_ns[ok[old_va]].min()
    assert crosses == (length > 1)
    if length == 1:  # the same samples as before for single intervals
        np.testing.assert_array_equal(fit.t_i_ns[tr], old.t_i_ns[ok[old_tr]])
        np.testing.assert_array_equal(val.t_i_ns[va], old.t_i_ns[ok[old_va]])
