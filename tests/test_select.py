"""Pseudo-label selection on synthetic scans: overlap scoring (with deskewing), choice,
supervisory states and the label-error metric."""

import numpy as np
import pandas as pd
import pytest

from kiss_imu import lie
from kiss_imu.graph.sequence import nodes_frame
from kiss_imu.graph.factors import States
from kiss_imu.io.scans import ScanReader, ScanWriter
from kiss_imu.labels import choose, label_errors, summarize_label_errors, supervisory_states
from kiss_imu.errors import InputError
from kiss_imu.labels.selection import score_edge, score_margin
from kiss_imu.lidar.overlap import prepare
from kiss_imu.labels.sequence import select_sequence

XI = np.array([0.0, 0.0, 1.5, 2.0, 0.0, 0.0])  # constant body twist of the IMU [rot, trans]
PERIOD = 0.1
T0 = np.eye(4)
T0[:3, 3] = [-1.5, -0.5, 1.2]
T_IMU_LIDAR = lie.se3_exp(np.array([0.02, -0.03, 0.1, 0.1, 0.05, 0.2]))
DEGENERATE = [3, 4, 5, 6]


def _world(rng, n=40000):
    """Points on a room's floor, ceiling and walls plus four boxes."""
    pts = []
    for _ in range(n):
        f = rng.integers(6)
        u, v = rng.uniform(-1, 1, 2)
        pts.append([(u * 4, v * 3, 0.0), (u * 4, v * 3, 2.5), (-4.0, v * 3, 1.25 + u * 1.25),
                    (4.0, v * 3, 1.25 + u * 1.25), (u * 4, -3.0, 1.25 + v * 1.25), (u * 4, 3.0, 1.25 + v * 1.25)][f])
    pts = np.array(pts)
    for c in ([2, 1.5], [-2.5, 1.8], [1, -2], [-1, 0.6]):
        b = rng.uniform(-0.5, 0.5, (3000, 3))
        face = rng.integers(3, size=3000)
        b[np.arange(3000), face] = np.sign(b[np.arange(3000), face]) * 0.5
        pts = np.vstack([pts, b + [c[0], c[1], 0.5]])
    return pts


def T_wi(t):
    return T0 @ lie.se3_exp(np.asarray(t)[..., None] * XI)


def _write_scans(tmp_path, rng, n_scans):
    world = _world(rng)
    w = ScanWriter(tmp_path)
    for s in range(n_scans):
        t_end = PERIOD * (s + 1)
        sel = rng.choice(len(world), 20000, replace=False)
        t = np.sort(rng.uniform(t_end - PERIOD + 1e-3, t_end, sel.size))
        t[-1] = t_end
        T_wl = T_wi(t) @ T_IMU_LIDAR
        T_lw = np.linalg.inv(T_wl)
        xyz = np.einsum("nij,nj->ni", T_lw[:, :3, :3], world[sel]) + T_lw[:, :3, 3]
        w.write(xyz.astype(np.float32), np.round(t * 1e9).astype(np.int64), int(round(t_end * 1e9)))
    w.close()
    return ScanReader(tmp_path)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    rng = np.random.default_rng(30)
    n = 11
    reader = _write_scans(tmp_path_factory.mktemp("extract"), rng, n)
    t_end = reader.index["t_end_ns"].to_numpy()
    T_true = lie.se3_exp(PERIOD * XI)
    rows = []
    for e in range(n - 1):
        noise = np.array([0, 0, 0.03, 0.25, 0.0, 0.0]) if e in DEGENERATE else rng.normal(size=6) * 0.001
        T = T_true @ lie.se3_exp(noise)
        q = lie.matrix_to_quat(T[:3, :3])
        rows.append(dict(edge=e, t_i_ns=t_end[e], t_j_ns=t_end[e + 1], x=T[0, 3], y=T[1, 3], z=T[2, 3],
                         qx=q[0], qy=q[1], qz=q[2], qw=q[3], ok=True))
    edges = pd.DataFrame(rows)
    Tn = T_wi(t_end * 1e-9)
    R = Tn[:, :3, :3] @ lie.so3_exp(rng.normal(size=(n, 3)) * 0.002)
    X = States(R, Tn[:, :3, 3] + rng.normal(size=(n, 3)) * 0.05, np.zeros((n, 3)))
    nodes = nodes_frame(t_end, X)
    gt_t = np.arange(0, int(round(PERIOD * (n + 1) * 1e9)), 5_000_000)
    Tg = T_wi(gt_t * 1e-9)
    qg = lie.matrix_to_quat(Tg[:, :3, :3])
    gt = pd.DataFrame({"t_ns": gt_t, "x": Tg[:, 0, 3], "y": Tg[:, 1, 3], "z": Tg[:, 2, 3],
                       "qx": qg[:, 0], "qy": qg[:, 1], "qz": qg[:, 2], "qw": qg[:, 3]})
    return reader, edges, nodes, gt


def _scan(reader, k):
    xyz, dt = reader.scan(k)
    t0, t1 = reader.index.loc[k, ["t_start_ns", "t_end_ns"]]
    return xyz, t0 + np.round(dt * 1e9).astype(np.int64), t1


def test_overlap_prefers_the_true_pose_and_needs_deskewing(scene):
    reader, *_ = scene
    a, b = _scan(reader, 2), _scan(reader, 3)
    T_true = lie.se3_exp(PERIOD * XI)
    kw = dict(voxel_size=0.05, distance=0.1, max_range=50.0)
    s_true, _ = score_edge(a, b, T_true, T_IMU_LIDAR, deskew=True, **kw)
    s_off, _ = score_edge(a, b, T_true @ lie.se3_exp(np.array([0, 0, 0.01, 0.1, 0, 0])), T_IMU_LIDAR, deskew=True, **kw)
    s_raw, n_raw = score_edge(a, b, T_true, T_IMU_LIDAR, deskew=False, **kw)
    assert n_raw == sum(prepare(x[0], kw["voxel_size"], kw["max_range"]).n for x in (a, b))  # both scans' voxels
    assert s_true > 0.9          # the same surfaces, sampled independently
    assert s_off < s_true - 0.1  # 10 cm / 0.6 deg off is visible at 10 cm distance
    assert s_raw < s_true - 0.05  # a 20 cm / 9 deg sweep smears raw points


def test_selection_moves_to_pgo_on_the_degenerate_stretch(scene):
    reader, edges, nodes, gt = scene
    labels, summary = select_sequence(reader, edges, nodes, T_IMU_LIDAR, 0.05, 0.1, 50.0, True)
    src = labels["source"].to_numpy()
    assert (src[DEGENERATE] == "pgo").all()
    good = np.setdiff1d(np.arange(len(edges)), DEGENERATE)
    assert (src[good] == "icp").mean() >= 0.8  # ICP (2 mm) beats PGO (~7 cm) off the stretch
    err = label_errors(labels, gt)
    m = summarize_label_errors(err, degenerate=np.isin(np.arange(len(edges)), DEGENERATE))
    a = m["all"]
    assert a["mean_err_t_label"] <= min(a["mean_err_t_icp"], a["mean_err_t_pgo"]) + 1e-12
    assert m["degenerate"]["pgo_fraction"] == 1.0
    assert summary["pgo_selected"] == int((src == "pgo").sum()) and labels["valid"].all()
    # The metric itself: ICP errors on the stretch are the injected 25 cm.
    np.testing.assert_allclose(err["err_t_icp"].to_numpy()[DEGENERATE], 0.25, rtol=0.05)


def test_supervisory_states_chain_the_chosen_poses():
    n = 6
    t = (np.arange(n) * 0.1 * 1e9).astype(np.int64)
    Tw = T_wi(t * 1e-9)
    T_rel = np.linalg.inv(Tw[:-1]) @ Tw[1:]
    anchors = States(Tw[:-1, :3, :3], Tw[:-1, :3, 3], np.zeros((n - 1, 3)))
    valid = np.ones(n - 1, bool)
    R, p, v = supervisory_states(t[:-1], t[1:], T_rel, valid, anchors)
    np.testing.assert_allclose(p, Tw[1:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(R, Tw[1:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(v, (Tw[1:, :3, 3] - Tw[:-1, :3, 3]) / 0.1, atol=1e-10)  # paper: dp / dt
    # An invalid edge gives NaN and the chain restarts from the next edge's anchor.
    valid[2] = False
    shifted = States(anchors.R, anchors.p + 1.0, anchors.v)
    R, p, v = supervisory_states(t[:-1], t[1:], T_rel, valid, shifted)
    assert np.isnan(p[2]).all()
    np.testing.assert_allclose(p[3], Tw[4, :3, 3] + 1.0, atol=1e-12)
    np.testing.assert_allclose(p[0], Tw[1, :3, 3] + 1.0, atol=1e-12)


def test_choose_handles_failures_and_ties():
    s_icp = np.array([0.8, 0.5, 0.7, np.nan, 0.6, 0.9])
    s_pgo = np.array([0.7, 0.6, 0.7, 0.2, np.nan, 0.8])
    icp_ok = np.array([True, True, True, True, False, True])
    pgo_ok = np.array([True, True, True, True, True, False])
    # no margin: an exact tie keeps ICP; NaN ICP score -> PGO; failed ICP vs NaN PGO -> ICP's pose is
    # kept; missing PGO -> ICP
    np.testing.assert_array_equal(choose(s_icp, s_pgo, icp_ok, pgo_ok), ["icp", "pgo", "icp", "pgo", "icp", "icp"])
    # a failed ICP edge never wins while PGO is usable
    np.testing.assert_array_equal(choose(np.array([0.9]), np.array([0.1]), np.array([False]), np.array([True])), ["pgo"])
    # a lead inside the margin is a tie (PGO); beyond it ICP wins
    np.testing.assert_array_equal(choose(np.array([0.705, 0.72]), np.array([0.7, 0.7]), np.ones(2, bool),
                                         np.ones(2, bool), margin=0.01), ["pgo", "icp"])


def test_score_margin_is_z_standard_errors_of_the_score_difference():
    """Closed form, and the empirical spread of the symmetric score over resampled point flags."""
    np.testing.assert_allclose(score_margin(0.9, 1000, 0.8, 2000, 2.0), 2 * np.sqrt(0.09 / 1000 + 0.16 / 2000))
    rng = np.random.default_rng(0)
    n_a = n_b = 3000
    p = 0.95
    s = 0.5 * (rng.binomial(n_b, p, 20000) / n_b + rng.binomial(n_a, p, 20000) / n_a)
    d = s[:10000] - s[10000:]  # two independent scores of the same edge
    np.testing.assert_allclose(d.std(), score_margin(p, n_a + n_b, p, n_a + n_b, 1.0), rtol=0.03)
    assert score_margin(1.0, 10, 1.0, 10, 3.0) == 0.0
    with pytest.raises(InputError, match="selection z"):
        score_margin(0.5, 10, 0.5, 10, -1.0)


def test_edge_flags_mark_edges_touching_a_flagged_sample():
    from kiss_imu.labels import edge_flags
    truth = pd.DataFrame({"t_ns": np.arange(0, 100, 10), "degenerate": [0, 0, 0, 1, 1, 0, 0, 0, 0, 0]})
    flags = edge_flags(truth, np.array([0, 15, 45, 35]), np.array([15, 30, 60, 45]))  # flagged at 30, 40
    np.testing.assert_array_equal(flags, [False, True, False, True])


def test_resolution_scores_the_truth_beside_both_candidates(scene):
    from kiss_imu.labels.resolution import score_candidates, summarize_resolution

    reader, edges, nodes, gt = scene
    kw = dict(voxel_size=0.05, distance=0.1, max_range=50.0, deskew=True)
    labels, _ = select_sequence(reader, edges, nodes, T_IMU_LIDAR, kw["voxel_size"], kw["distance"],
                                kw["max_range"], kw["deskew"])
    df = score_candidates(reader, labels, gt, T_IMU_LIDAR, np.arange(len(labels)), **kw)
    # The candidates' scores are the select stage's own, bit for bit; the truth's is score_edge's.
    np.testing.assert_array_equal(df["s_icp"], labels["s_icp"])
    np.testing.assert_array_equal(df["s_pgo"], labels["s_pgo"])
    s_true, _ = score_edge(_scan(reader, 2), _scan(reader, 3), lie.se3_exp(PERIOD * XI), T_IMU_LIDAR, **kw)
    assert df["s_gt"][2] == s_true
    err = label_errors(labels, gt)
    np.testing.assert_allclose(df["err_t_icp"], err["err_t_icp"], atol=1e-12)
    # ICP's injected 25 cm on the stretch and PGO's ~7 cm node noise are both visible to the score.
    assert (df["s_gt"][DEGENERATE] > df["s_icp"][DEGENERATE]).all()
    s = summarize_resolution(df, z=2.0)
    assert s["edges"] == len(labels) and s["truth_beats_pgo"] >= 0.8
    assert s["mean_err_t_label_z2"] == pytest.approx(float(err["err_t_label"].mean()), abs=1e-12)
    assert s["picks_closer_z0"] >= 0.8 and s["mean_err_t_label_z0"] < min(s["mean_err_t_icp"], s["mean_err_t_pgo"])
    assert s["icp_closer"] == pytest.approx(float(np.mean(err["err_t_icp"] < err["err_t_pgo"])))


def _pose(df, prefix=""):
    """4x4 poses from x..qw columns, with scipy (independent of kiss_imu.lie)."""
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (len(df), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(df[[f"{prefix}{c}" for c in ("qx", "qy", "qz", "qw")]].to_numpy()).as_matrix()
    T[:, :3, 3] = df[[f"{prefix}{c}" for c in "xyz"]].to_numpy()
    return T


def test_each_label_source_takes_the_pose_it_names(scene):
    reader, edges, nodes, _ = scene
    runs = {src: select_sequence(reader, edges, nodes, T_IMU_LIDAR, 0.05, 0.1, 50.0, True, source=src)[0]
            for src in ("select", "pgo", "icp")}
    default, _ = select_sequence(reader, edges, nodes, T_IMU_LIDAR, 0.05, 0.1, 50.0, True)
    pd.testing.assert_frame_equal(runs["select"], default)  # select is today's behaviour
    cols = ["s_icp", "s_pgo", "s_margin"]
    assert np.isfinite(default[cols].to_numpy()).all()
    for src in ("pgo", "icp"):  # one source named: nothing reads the scores, none are computed
        assert np.isnan(runs[src][cols].to_numpy()).all()
    # pgo: each label is the relative pose of the PGO nodes at the edge's ends
    Tn = _pose(nodes)
    k = np.searchsorted(nodes["t_ns"].to_numpy(), edges["t_i_ns"].to_numpy())
    T_pgo = np.linalg.inv(Tn[k]) @ Tn[k + 1]
    assert (runs["pgo"]["source"] == "pgo").all() and runs["pgo"]["valid"].all()
    np.testing.assert_allclose(_pose(runs["pgo"]), T_pgo, atol=1e-9)
    # icp: each label is the ICP edge as the artifact stores it
    assert (runs["icp"]["source"] == "icp").all() and runs["icp"]["valid"].all()
    np.testing.assert_allclose(_pose(runs["icp"]), _pose(edges), atol=1e-12)
    # select: ICP where its score leads by the margin, else PGO (ICP's errors are on DEGENERATE)
    d = default
    want = np.where(d["s_icp"] >= d["s_pgo"] + d["s_margin"], "icp", "pgo")
    np.testing.assert_array_equal(d["source"].to_numpy(), want)
    assert "icp" in set(want) and "pgo" in set(want)
    chosen = np.where((want == "pgo")[:, None, None], T_pgo, _pose(edges))
    np.testing.assert_allclose(_pose(d), chosen, atol=1e-9)


def test_a_single_source_flags_the_edges_it_lacks_as_invalid():
    """ICP failed on edge 1, PGO has no pose on edge 2: select falls back, pgo / icp do not."""
    from kiss_imu.labels import label_table

    n = 5
    t = (np.arange(n) * 1e8).astype(np.int64)
    Tw = T_wi(t * 1e-9)
    T_true = np.linalg.inv(Tw[:-1]) @ Tw[1:]
    T_icp, T_pgo = T_true.copy(), T_true @ lie.se3_exp(np.array([0, 0, 0, 0.01, 0, 0]))
    icp_ok, pgo_ok = np.array([True, False, True, True]), np.array([True, True, False, True])
    T_icp[1], T_pgo[2] = np.nan, np.nan
    s_icp, s_pgo = np.array([0.9, np.nan, 0.9, 0.5]), np.array([0.8, 0.9, np.nan, 0.9])
    edges = pd.DataFrame({"edge": np.arange(n - 1), "t_i_ns": t[:-1], "t_j_ns": t[1:]})
    anchors = States(Tw[:-1, :3, :3], Tw[:-1, :3, 3], np.zeros((n - 1, 3)))
    out = {m: label_table(edges, T_icp, icp_ok, T_pgo, pgo_ok, s_icp, s_pgo, 0.0, anchors, mode=m)
           for m in ("select", "pgo", "icp")}
    assert list(out["select"]["source"]) == ["icp", "pgo", "icp", "pgo"]
    assert out["select"]["valid"].all()
    assert list(out["pgo"]["source"]) == ["pgo"] * 4 and list(out["pgo"]["valid"]) == [True, True, False, True]
    assert list(out["icp"]["source"]) == ["icp"] * 4 and list(out["icp"]["valid"]) == [True, False, True, True]
    for m, T in (("pgo", T_pgo), ("icp", T_icp)):
        ok = out[m]["valid"].to_numpy()
        np.testing.assert_allclose(_pose(out[m][ok]), T[ok], atol=1e-12)
        assert out[m].loc[~ok, ["px", "x"]].isna().all().all()  # no state on an invalid label
    with pytest.raises(InputError, match="labels.source"):
        label_table(edges, T_icp, icp_ok, T_pgo, pgo_ok, s_icp, s_pgo, 0.0, anchors, mode="truth")


def test_edges_of_other_scans_are_refused_naming_the_scan_index(scene):
    """An ICP artifact whose edge times match no scan's end (it came from other scans) is an error
    naming the edge, its times and the extract's scans.parquet, before any scoring."""
    from kiss_imu.errors import InputError

    reader, edges, nodes, _ = scene
    shifted = edges.assign(t_i_ns=edges["t_i_ns"] + 1, t_j_ns=edges["t_j_ns"] + 1)
    with pytest.raises(InputError, match=r"ICP edge 0: times \d+ -> \d+ ns match no scan's t_end_ns in .*scans\.parquet"):
        select_sequence(reader, shifted, nodes, T_IMU_LIDAR, 0.05, 0.1, 50.0, True, source="select")
