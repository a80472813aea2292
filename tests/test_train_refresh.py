"""Pseudo-label refresh: with an exact IMU, PGO repairs corrupted ICP edges, the overlap
selection switches exactly those to PGO, and the chained states follow the truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kiss_imu.graph.sequence import Solver
from kiss_imu.information import ImuNoise

from kiss_imu import graph
from kiss_imu.config.train import NetworkParams
from kiss_imu.lidar import prepare
from kiss_imu.lidar.overlap import overlap
from kiss_imu.model.network import build_network
from kiss_imu.train.refresh import RefreshInputs, RefreshSettings, refresh_sequence
from test_train_sim import simulate
from test_train_stage import tree  # noqa: F401  (fixture: a temporary data/ tree)

torch.set_num_threads(1)


def _world(rng):
    """Ground plane plus walls and pillars around the analytic trajectory."""
    pts = [np.c_[rng.uniform(-15, 20, (4000, 2)), rng.normal(-1.5, 0.01, 4000)]]
    for x0 in (-10, 14):
        pts.append(np.c_[np.full(1500, x0) + rng.normal(0, 0.01, 1500), rng.uniform(-12, 12, 1500),
                         rng.uniform(-1.5, 3, 1500)])
    for _ in range(25):
        c = rng.uniform([-9, -10], [13, 10])
        pts.append(np.c_[c + rng.normal(0, 0.15, (120, 2)), rng.uniform(-1.5, 3, 120)])
    return np.vstack(pts)


def _rel(R, p):
    T = np.zeros((len(R) - 1, 4, 4))
    Rt = np.swapaxes(R[:-1], 1, 2)
    T[:, :3, :3] = Rt @ R[1:]
    T[:, :3, 3] = np.einsum("nij,nj->ni", Rt, p[1:] - p[:-1])
    T[:, 3, 3] = 1
    return T


# ICP factors weak (sigma 1 rad / 1 m) beside the exact IMU: the PGO follows the IMU, so that its
# poses are exact where ICP is corrupted and the overlap scores tell the two apart.
SOLVER = Solver(icp_fallback_sigma_rot=1.0, icp_fallback_sigma_trans=1.0, variance_estimation=0)


def _case():
    """A simulated sequence, exact-IMU network, ICP corrupted on `bad`; labels in use: ICP but edge 33."""
    rng = np.random.default_rng(0)
    seq, _ = simulate(duration_s=5.0)
    st = seq.states
    t = np.r_[st.t_i_ns, st.t_j_ns[-1]]
    R = np.concatenate([st.R_i, st.R_j[-1:]])
    p = np.concatenate([st.p_i, st.p_j[-1:]])
    v = np.concatenate([st.v_i, st.v_j[-1:]])
    world = _world(rng)
    scans = [prepare((world - p[k]) @ R[k], 0.2, max_range=15.0) for k in range(len(t))]
    true_T = _rel(R, p)
    icp_T = true_T.copy()
    bad = np.array([5, 17, 28])
    icp_T[bad, :3, 3] += [0.35, -0.2, 0.1]  # a registration that slid along the scene
    def score(k, T):  # the scans are in the IMU frame here, without point times (no deskewing)
        return overlap(scans[k], scans[k + 1], T, 0.3), scans[k].n + scans[k + 1].n

    s_icp = np.array([score(k, icp_T[k])[0] for k in range(len(icp_T))])
    n_icp = np.array([score(k, icp_T[k])[1] for k in range(len(icp_T))])
    # the labels in use came from ICP everywhere except edge 33 (PGO)
    old = np.array(["icp"] * len(icp_T))
    old[33] = "pgo"
    noisy = p + rng.normal(0, 0.02, p.shape)  # warm start off by 2 cm, node 0 (the anchor) exact
    noisy[0] = p[0]
    init = graph.States(R.copy(), noisy, v.copy())
    inp = RefreshInputs("sim", seq.t_ns, seq.imu, t, icp_T, np.ones(len(icp_T), bool), s_icp, n_icp, score,
                        init, old, ImuNoise(1e-5, 1e-6, 1e-4, 1e-5, 1e-3, 1e-2))  # an exact IMU
    net = build_network(NetworkParams(context=10), seed=0)
    with torch.no_grad():  # an exact IMU: the network must not change it
        for q in (net.sigma_head.weight, net.sigma_head.bias, net.sigma_skip.weight):
            q.zero_()
    return net, inp, st, R, p, icp_T, s_icp, bad, old


def test_refresh_switches_corrupted_icp_edges_to_pgo_and_counts_switches():
    net, inp, st, R, p, icp_T, s_icp, bad, old = _case()
    # z = 0: the paper's plain comparison. ICP is exact off the corrupted edges: PGO takes
    # those, and elsewhere a few near-ties only (PGO, nearly exact too, scoring higher by < 0.01).
    res = refresh_sequence(net, inp, RefreshSettings(selection_z=0.0, solver=SOLVER,
                                                    label_source="select"))
    pgo0 = np.flatnonzero(res.sources == "pgo")
    extra = np.setdiff1d(pgo0, bad)
    assert set(bad) <= set(pgo0) and len(extra) <= 0.1 * len(icp_T)
    assert (np.abs(res.s_pgo[extra] - s_icp[extra]) < 0.01).all()
    # with a margin, ties go to PGO: strictly more edges, the z = 0 ones included
    res_z = refresh_sequence(net, inp, RefreshSettings(selection_z=2.0, solver=SOLVER,
                                                      label_source="select"))
    pgo2 = np.flatnonzero(res_z.sources == "pgo")
    assert set(pgo2) > set(pgo0)
    assert (res.s_pgo[bad] > s_icp[bad] + 0.05).all()
    assert res.switched == int((res.sources != old).sum())
    assert res.switched >= len(bad)
    # chained labels stay on the truth (the ICP chain alone drifts by the corruptions)
    err = np.linalg.norm(res.states.p_j - st.p_j, axis=1).max()
    icp_p = _chain_positions(R[0], p[0], icp_T)
    assert err < 0.01 < 0.2 < np.linalg.norm(icp_p - st.p_j, axis=1).max()
    # the state at t_i is the previous label's t_j state
    np.testing.assert_allclose(res.states.p_i[1:], res.states.p_j[:-1])
    np.testing.assert_allclose(res.states.v_j[3], (res.states.p_j[3] - res.states.p_i[3])
                               / ((res.states.t_j_ns[3] - res.states.t_i_ns[3]) * 1e-9), atol=1e-9)


def test_refresh_obeys_labels_source():
    """pgo: every label the refreshed graph's relative pose; icp: every label the ICP edge (the
    corrupted ones too), chained from node 0 (label_anchor chain)."""
    net, inp, st, R, p, icp_T, s_icp, bad, old = _case()
    for src in ("pgo", "icp"):
        res = refresh_sequence(net, inp, RefreshSettings(solver=SOLVER, label_source=src))
        assert (res.sources == src).all()
        assert res.switched == int((old != src).sum())
        X = res.pgo
        if src == "pgo":
            T = _rel(X.R, X.p)
        else:
            T = icp_T
        want = _chain_positions(X.R[0], X.p[0], T)
        np.testing.assert_allclose(res.states.p_j, want, atol=1e-9)
    # the ICP chain carries the corruptions: 0.35 m off after edge 5 already
    assert np.linalg.norm(res.states.p_j[bad[0]] - st.p_j[bad[0]]) > 0.3


def _chain_positions(R0, p0, T):
    """Positions at every t_j chained from node 0 along relative poses (the ICP-only labels)."""
    R, p, out = R0, p0, []
    for Tk in T:
        p = p + R @ Tk[:3, 3]
        R = R @ Tk[:3, :3]
        out.append(p)
    return np.array(out)


def _refresh_tree(tree, **train):
    """The tree fixture with scans, ICP edges (corrupted on `bad`) and PGO nodes for a label refresh:
    (params with refresh_every = 1 and the overlap rule, edge poses T, bad edges, node times t)."""
    import pandas as pd

    import layout
    from kiss_imu.io.artifacts import write_json, write_table
    from kiss_imu.io.scans import ScanWriter
    from kiss_imu.lie import matrix_to_quat
    from test_train_stage import _params

    _, labels, ext = tree
    params = _params(refresh_every=1, **train)
    # The plain comparison (z = 0): these ICP edges are exact off the corrupted ones, so with a
    # margin every tie would go to PGO and the count below would not tell the corrupted edges apart.
    params = params.model_copy(update={"labels": params.labels.model_copy(update={"source": "select", "selection_z": 0.0})})
    seq, _ = simulate(duration_s=6.0, acc_bias=(0.05, 0, 0), name="s1")
    st = seq.states
    t = np.r_[st.t_i_ns, st.t_j_ns[-1]]
    R = np.concatenate([st.R_i, st.R_j[-1:]])
    p = np.concatenate([st.p_i, st.p_j[-1:]])
    v = np.concatenate([st.v_i, st.v_j[-1:]])
    rng = np.random.default_rng(3)
    world = _world(rng)
    writer = ScanWriter(ext)
    for k in range(len(t)):
        body = (world - p[k]) @ R[k]
        body = body[np.linalg.norm(body, axis=1) < 15.0]
        writer.write(body, t[k] - np.linspace(90_000_000, 0, len(body)).astype(np.int64), int(t[k]))
    writer.close()
    write_json({"T_imu_lidar": np.eye(4).reshape(-1).tolist()}, ext / "extract.json")
    T = _rel(R, p)
    bad = [5, 17, 28]
    T[bad, :3, 3] += [0.35, -0.2, 0.1]
    q = matrix_to_quat(T[:, :3, :3])
    write_table(pd.DataFrame({"edge": np.arange(len(T), dtype=np.int32), "t_i_ns": t[:-1], "t_j_ns": t[1:],
                              "x": T[:, 0, 3], "y": T[:, 1, 3], "z": T[:, 2, 3], "qx": q[:, 0], "qy": q[:, 1],
                              "qz": q[:, 2], "qw": q[:, 3], "ok": True}), layout.refined_icp_path(params, "s1"))
    qn = matrix_to_quat(R)
    write_table(pd.DataFrame({"node": np.arange(len(t), dtype=np.int32), "t_ns": t, "x": p[:, 0], "y": p[:, 1],
                              "z": p[:, 2], "qx": qn[:, 0], "qy": qn[:, 1], "qz": qn[:, 2], "qw": qn[:, 3],
                              "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2]}), layout.refined_pgo_path(params, "s1"))
    return params, T, bad, t


def test_train_stage_refreshes_labels_and_records_the_switch_share(tree):
    """stages/train.py with refresh_every = 1: the second epoch trains on refreshed labels
    and curves.csv records the share of labels that switched (the corrupted ICP edges)."""
    import pandas as pd

    import layout
    import train as train_stage
    from kiss_imu.io.artifacts import write_table

    params, T, bad, t = _refresh_tree(tree)
    ext = tree[2]
    train_stage.main(params, ["d", "plain"])
    curves = pd.read_csv(layout.model_dir("d", "plain") / "curves.csv")
    assert curves["refreshed"].tolist() == [False, True]
    assert np.isnan(curves["label_switch_share"][0])
    switched = curves["label_switch_share"][1] * len(T)
    # an integer count of edges, at least the corrupted ones (overlap ties decide the rest)
    assert abs(switched - round(switched)) < 1e-6 and len(bad) <= round(switched) < len(T)
    assert np.isfinite(curves["val_loss"]).all()
    # The pgo stage trims the edges outside the IMU stream: the refresh keeps the edges it kept
    # (before, node and edge counts had to match exactly and any trimmed recording failed).
    nodes = pd.read_parquet(layout.refined_pgo_path(params, "s1")).iloc[2:]
    write_table(nodes.assign(node=np.arange(len(nodes), dtype=np.int32)), layout.refined_pgo_path(params, "s1"))
    imu = pd.read_parquet(ext / "imu.parquet")
    inp = train_stage.refresh_inputs(params, "s1", (imu["t_ns"].to_numpy(), imu.iloc[:, 1:].to_numpy()))
    np.testing.assert_array_equal(inp.node_t_ns, t[2:])
    np.testing.assert_allclose(inp.icp_T, T[2:], atol=1e-12)
    assert len(inp.sources) == len(T) - 2 and len(inp.s_icp) == len(T) - 2
    # one scoring path: the refresh scores as the select stage does (deskewed, the same voxels)
    from kiss_imu.io.scans import ScanReader
    from kiss_imu.labels.sequence import select_sequence

    edges = pd.read_parquet(layout.refined_icp_path(params, "s1")).iloc[2:].reset_index(drop=True)
    o = params.overlap
    sel, _ = select_sequence(ScanReader(ext), edges, nodes, np.eye(4), o.voxel_size, o.distance, o.max_range,
                             params.labels.deskew_overlap, 0.0, source="select")
    assert params.labels.deskew_overlap and np.isfinite(inp.s_icp).all()
    np.testing.assert_array_equal(inp.s_icp, sel["s_icp"].to_numpy())
    rel = np.linalg.inv(inp.pgo.poses()[:-1]) @ inp.pgo.poses()[1:]
    np.testing.assert_allclose([inp.score(k, rel[k])[0] for k in range(len(rel))], sel["s_pgo"], atol=1e-12)


class _Interrupt(Exception):
    pass


def test_a_run_interrupted_after_a_refresh_resumes_to_the_same_outputs(tree, monkeypatch):
    """Three epochs, refreshed at epochs 2 and 3, interrupted after epoch 2: the resumed run's second
    refresh starts from the first one's PGO solution and sources, as the uninterrupted run's does.
    Before, it started from the select stage's PGO solution and counted switches against its sources."""
    import pandas as pd

    import layout
    import train as train_stage

    params, *_ = _refresh_tree(tree, epochs=3)
    out = layout.model_dir("d", "plain")
    train_stage.main(params, ["d", "plain"])
    fresh = {n: (out / n).read_bytes() for n in ("model.pt", "metrics.json", "curves.csv")}
    for n in fresh:
        (out / n).unlink()
    fit = train_stage.fit

    def interrupted(*a, **kw):
        def stop(epoch):
            if epoch == 2:
                raise _Interrupt
        return fit(*a, **kw, on_epoch_end=stop)

    monkeypatch.setattr(train_stage, "fit", interrupted)
    with pytest.raises(_Interrupt):
        train_stage.main(params, ["d", "plain"])
    assert (out / "checkpoint.pt").exists() and not (out / "model.pt").exists()
    monkeypatch.setattr(train_stage, "fit", fit)
    train_stage.main(params, ["d", "plain"])
    curves = pd.read_csv(out / "curves.csv")
    assert curves["refreshed"].tolist() == [False, True, True]
    assert {n: (out / n).read_bytes() for n in fresh} == fresh
    assert not (out / "checkpoint.pt").exists()
