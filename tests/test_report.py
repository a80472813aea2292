"""The report from synthetic artifacts: table content and ranks, claims, statistics, CSV, robustness."""

import re

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from kiss_imu.config.evaluate import ReportParams
from kiss_imu.errors import KissImuError
from kiss_imu.eval.metrics import Trajectory, ape
from kiss_imu.io.artifacts import write_json, write_table, write_text
from kiss_imu.io.tum import write_tum
from kiss_imu.report import svg
from kiss_imu.report.analysis import check_claims, holm_adjust, paired_ttest, per_pose_ape
from kiss_imu.report.build import build_report
from kiss_imu.report.csvs import METRICS_COLUMNS, csv_text
from kiss_imu.report.inputs import load_dataset, load_run, load_sequence

VARIANTS = ["lidar_only", "baseline", "plain", "gmm", "adaptive", "full", "supervised"]
# Drift per second of each synthetic variant: the APE ranking is known by construction
# (baseline drifts more than LiDAR alone: the lidar_only claim fails for it on both sequences).
DRIFT = {"lidar_only": 0.04, "baseline": 0.05, "plain": 0.03, "gmm": 0.025, "adaptive": 0.02, "full": 0.01,
         "supervised": 0.005}
SEQS = {"seq_a": "train", "seq_b": "test"}
# In-outage APE of each variant on seq_b, ranked unlike the APE: baseline 1st, lidar_only 2nd, plain 3rd.
IN_OUTAGE = {v: round(1.0 - 10 * d, 6) for v, d in DRIFT.items()}
OUTAGE_SPANS_S = [[5.0, 2.0], [12.0, 3.0]]


def _gt(n=2000, rate=100.0, phase=0.0):
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * int(1e9 / rate)
    s = np.arange(n) / rate
    yaw = 0.2 * s + phase
    xyz = np.c_[8 * np.sin(0.2 * s + phase), 8 * (1 - np.cos(0.2 * s + phase)), 0.05 * np.sin(s)]
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()
    return Trajectory(t, xyz, q, "gt")


def write_synthetic(root, with_outage=True):
    """Artifacts shaped like the pipeline's, under root; returns the inputs the stage would load."""
    rng = np.random.default_rng(7)
    seqs, datasets = [], []
    for k, (seq, role) in enumerate(SEQS.items()):
        gt = _gt(phase=0.3 * k)
        write_table(pd.DataFrame({"t_ns": gt.t_ns, "x": gt.xyz[:, 0], "y": gt.xyz[:, 1], "z": gt.xyz[:, 2],
                                  "qx": gt.quat[:, 0], "qy": gt.quat[:, 1], "qz": gt.quat[:, 2],
                                  "qw": gt.quat[:, 3]}), root / seq / "gt.parquet")
        ev = root / seq / "eval"
        idx = np.arange(0, len(gt), 10)
        s = (gt.t_ns[idx] - gt.t_ns[0]) * 1e-9
        metrics = {"sequence": seq, "role": role, "variants": {}}
        for v in VARIANTS:
            xyz = gt.xyz[idx] + DRIFT[v] * s[:, None] * np.array([1.0, -0.5, 0.1]) + rng.normal(
                scale=0.002, size=(len(idx), 3))
            write_tum(ev / f"{v}.tum", gt.t_ns[idx], xyz, gt.quat[idx])
            est = Trajectory(gt.t_ns[idx], xyz, gt.quat[idx], v)
            m = {"ape_m": ape(gt, est), "ape_se3_m": ape(gt, est, "se3"),
                 "rpe_m": 0.1 + DRIFT[v] + (0.001 if v in ("plain", "adaptive") else 0.0)}
            entry = {"metrics": m, "status": "ok"}
            if v == "baseline":  # as the graph summary in metrics.json: variance factors per group
                entry["graph"] = {"variance_scale_icp_tilt": 14.5 + k, "variance_scale_icp_yaw": 4.7,
                                  "variance_scale_icp_trans": 2.3, "variance_scale_scan_trans": 7.1,
                                  "static_start_s": 0.5, "icp_degenerate_used": 0,
                                  # drift states only where the recording showed a persistent error
                                  **({"variance_scale_drift_trans": 3.3} if k == 0 else {})}
            if v == "lidar_only":  # as evaluate writes it: no IMU, so no RPE
                m["rpe_m"] = None
                entry["null_reasons"] = {"rpe_m": "not applicable: lidar_only uses no IMU"}
            if with_outage and role == "test":
                write_tum(ev / "outage" / f"{v}.tum", gt.t_ns[idx], xyz * 1.01, gt.quat[idx])
                entry["outage"] = {"metrics": {"ape_m": m["ape_m"] * 2, "ape_in_outage_m": IN_OUTAGE[v]},
                                   "icp_edges_withheld": 20}
                if v == "lidar_only":
                    entry["outage"]["bridge"] = {"method": "constant_velocity", "edges_bridged": 20}
            metrics["variants"][v] = entry
        if with_outage and role == "test":
            # as evaluate writes them: seconds after the first IMU sample (here the ground truth's first)
            metrics["outage_spans_s"] = OUTAGE_SPANS_S
            metrics["outage_spans_ns"] = [[int(gt.t_ns[0]) + round(a * 1e9), int(gt.t_ns[0]) + round((a + d) * 1e9)]
                                          for a, d in OUTAGE_SPANS_S]
            metrics["outage_source"] = "auto"
            metrics["outage_rule"] = {"spans": 2, "duration_s": 5.0, "init_duration_s": 1.0, "placement": "slots"}
        write_json(metrics, ev / "metrics.json")
        # pseudo-labels: GT relative poses, the pgo ones off by 0.1 m along x
        i, j = idx[:-1], idx[1:]
        Ri, Rj = gt.rotations()[i], gt.rotations()[j]
        dp = np.einsum("nji,nj->ni", Ri, gt.xyz[j] - gt.xyz[i])
        dq = Rotation.from_matrix(np.swapaxes(Ri, 1, 2) @ Rj).as_quat()
        source = np.where(np.arange(len(i)) % 4 == 0, "pgo", "icp")
        dp = dp + (source == "pgo")[:, None] * np.array([0.1, 0.0, 0.0])
        write_table(pd.DataFrame({"edge": np.arange(len(i), dtype=np.int32), "t_i_ns": gt.t_ns[i],
                                  "t_j_ns": gt.t_ns[j], "source": source, "valid": True,
                                  "x": dp[:, 0], "y": dp[:, 1], "z": dp[:, 2], "qx": dq[:, 0], "qy": dq[:, 1],
                                  "qz": dq[:, 2], "qw": dq[:, 3]}), root / seq / "labels.parquet")
        write_biases(root / seq, gt.t_ns, with_truth=(seq == "seq_a"))
        seqs.append((seq, role))
    gmm = root / "gmm"
    write_text("k,bic,chosen\n1,500.0,False\n2,420.0,False\n3,400.0,True\n4,410.0,False\n", gmm / "bic.csv")
    write_text("component,raw_share,balanced_share\n0,0.7,0.4\n1,0.2,0.32\n2,0.1,0.28\n", gmm / "occupancy.csv")
    write_json({"sequences": {"seq_a": {"role": "train", "wasserstein_overall": 0.05},
                              "seq_b": {"role": "test", "wasserstein_overall": 0.4}}}, root / "motion.json")
    for v in ("plain", "gmm", "supervised"):
        e = np.arange(1, 11)
        write_text(csv_text([{"epoch": int(x), "train_loss": 1.0 / x, "val_loss": 1.2 / x} for x in e],
                            ["epoch", "train_loss", "val_loss"]), root / "models" / v / "curves.csv")
    for stage, sec in (("extract@seq_a", 1.5), ("evaluate@seq_b", 3.25)):
        write_json({"stage": stage, "seconds": sec}, root / "timings" / f"{stage}.json")
    write_text("evaluate:\n  rpe_interval_s: 0.2\n", root / "params.yaml")
    return seqs


# Synthetic IMU biases: the truth drifts linearly from its turn-on value; the pgo estimate is the truth
# plus a constant offset and an early transient that has died out by the end of the sequence.
B0 = np.array([1e-3, -2e-3, 0.5e-3, 0.05, -0.02, 0.1])  # true turn-on: gyro rad/s, accel m/s^2
DRIFT_B = np.array([1e-5, 0.0, -1e-5, 1e-4, 0.0, 0.0])  # per second
OFFSET = np.array([2e-4, 0.0, 0.0, 0.0, 0.01, 0.0])  # estimate - truth at the end
BIAS_COLS = ["bgx", "bgy", "bgz", "bax", "bay", "baz"]


def write_truth(folder, t_ns, biases, w=None, f=None, gyro_T=np.eye(3), accel_T=np.eye(3), G=np.zeros((3, 3)),
                enabled=True):
    """truth.parquet (biases, true rate and specific force) and the sim.json the simulator writes beside it."""
    w = np.zeros((len(t_ns), 3)) if w is None else w
    f = np.tile([0.0, 0.0, 9.81], (len(t_ns), 1)) if f is None else f
    cols = {"t_ns": t_ns, **dict(zip(BIAS_COLS, biases.T)), **dict(zip(["wx", "wy", "wz"], w.T)),
            **dict(zip(["fx", "fy", "fz"], f.T))}
    write_table(pd.DataFrame(cols), folder / "truth.parquet")
    write_json({"gyro_T": np.asarray(gyro_T).tolist(), "accel_T": np.asarray(accel_T).tolist(),
                "imu_errors": {"g_sensitivity": np.asarray(G).tolist()}, "imu_errors_enabled": enabled},
               folder / "sim.json")


def write_biases(folder, t_ns, with_truth, offset=OFFSET):
    s = (t_ns - t_ns[0]) * 1e-9
    truth = B0 + DRIFT_B * s[:, None]
    if with_truth:
        write_truth(folder, t_ns, truth)
    k = np.arange(5, len(t_ns), 10)  # nodes start after the truth's first sample
    est = truth[k] + offset + np.exp(-s[k])[:, None] * np.array([1e-3, 1e-3, 1e-3, 0.05, 0.05, 0.05])
    write_table(pd.DataFrame({"node": np.arange(len(k), dtype=np.int32), "t_ns": t_ns[k],
                              **dict(zip(BIAS_COLS, est.T))}), folder / "pgo.parquet")
    return t_ns[k], truth[k[-1]], est[-1]


def load_all(root, seqs):
    from kiss_imu.io.bias_truth import write_bias_truth

    for seq, _ in seqs:  # what extract does with the simulator's files
        write_bias_truth(root / seq, root / seq)
    sequences = [load_sequence(seq, "sim", role, "", root / seq / "eval", root / seq / "gt.parquet",
                               root / seq / "labels.parquet", VARIANTS, pgo_path=root / seq / "pgo.parquet",
                               bias_truth_path=root / seq / "bias_truth.parquet") for seq, role in seqs]
    datasets = [load_dataset("sim", "DiTer++-like", root / "gmm", root / "motion.json",
                             {v: root / "models" / v for v in ("plain", "gmm", "supervised")})]
    run = load_run(root, root / "params.yaml", root / "timings", ["numpy", "scipy", "no-such-package-xyz"])
    return sequences, datasets, run


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    seqs = write_synthetic(root)
    sequences, datasets, run = load_all(root, seqs)
    report = build_report(sequences, datasets, run, VARIANTS, ReportParams())
    return root, sequences, report


def _table_cells(html):
    table = re.search(r'<table id="metrics-table">(.*?)</table>', html, re.S).group(1)
    rows = re.findall(r"<tr>(.*?)</tr>", table, re.S)
    return [re.findall(r'<td(?: class="([^"]*)")?>(.*?)</td>', r, re.S) for r in rows if "<td" in r]


def test_table_has_every_variant_and_ranks_the_known_best(synthetic):
    _, sequences, report = synthetic
    cells = _table_cells(report.html)
    assert [re.sub("<.*?>", "", r[0][1]) for r in cells] == VARIANTS
    assert [r[1][1] for r in cells] == ["LiDAR only (KISS-ICP)", "Baseline*", "Ours\u2021", "Ours\u2020",
                                        "Ours\u2020\u2020", "Ours", "AirIMU*-style upper bound"]
    for s in ("seq_a", "seq_b"):
        assert f'data-sequence="{s}"' in report.html
    assert "seq_a<br><span class=\"role\">seen</span>" in report.html
    assert "seq_b<br><span class=\"role\">unseen</span>" in report.html
    # Column 2 + 2k + 1 = APE of sequence k: supervised (smallest drift) is 1st, full 2nd, adaptive 3rd.
    for col in (3, 5):
        classes = {VARIANTS[r]: cells[r][col][0] for r in range(len(VARIANTS))}
        assert classes["supervised"] == "rank1" and classes["full"] == "rank2" and classes["adaptive"] == "rank3"
        assert classes["baseline"] == "" and classes["lidar_only"] == ""
        best = float(cells[VARIANTS.index("supervised")][col][1])
        ape_vals = [s.metrics["variants"]["supervised"]["metrics"]["ape_m"] for s in sequences]
        assert min(abs(best - a) for a in ape_vals) < 5e-4 * max(ape_vals)
    # lidar_only has no RPE: n/a, not a number, and the note says why
    assert [cells[0][c][1] for c in (2, 4)] == ["n/a", "n/a"]
    assert "it has no RPE (n/a), since RPE dead-reckons the IMU" in report.html


def test_claims_stated_with_numbers(synthetic):
    _, sequences, report = synthetic
    claims = re.search(r'<ul id="claims">(.*?)</ul>', report.html, re.S).group(1)
    # By construction full < baseline and gmm RPE < plain RPE, full < gmm; baseline > lidar_only.
    assert claims.count('class="claim-holds"') == 3
    assert claims.count('class="claim-fails"') == 1
    items = re.findall(r"<li>(.*?)</li>", claims, re.S)
    assert len(items) == 4
    lidar = items[3]
    assert lidar.startswith('<span class="claim-fails">does not hold</span>: every fused variant&#x27;s APE '
                            "&lt;= lidar_only&#x27;s on every sequence with ground truth.")
    for s in sequences:
        a = s.metrics["variants"]["baseline"]["metrics"]["ape_m"]
        r = s.metrics["variants"]["lidar_only"]["metrics"]["ape_m"]
        assert f"{s.key}: baseline {a:.3f} m &gt; {r:.3f} m (+{a - r:.3f} m, {(a - r) / r * 100:+.1f} %)" in lidar
    # only baseline fails, on both sequences
    assert re.findall(r"(\w+) [\d.]+ m &gt; ", lidar) == ["baseline", "baseline"]
    table = {"s1": {"full": {"ape_m": 2.0, "rpe_m": 0.1}, "baseline": {"ape_m": 1.0, "rpe_m": 0.1},
                    "gmm": {"ape_m": 1.5, "rpe_m": 0.3}, "plain": {"ape_m": 1.5, "rpe_m": 0.2}}}
    c = check_claims(table, {"s1": "test"})
    assert [x.status for x in c] == ["does not hold"] * 3
    assert "full 2.000 m vs baseline 1.000 m" in c[0].detail
    assert "+50.0 %" in c[1].detail
    assert check_claims(table, {"s1": "train"})[0].status == "cannot be checked"
    assert len(c) == 3  # no lidar_only among the variants: no LiDAR-only claim
    # claim 2 against the seed spread: a difference inside it decides nothing, outside it does
    close = {"s1": {**table["s1"], "gmm": {"ape_m": 1.5, "rpe_m": 0.197}}}  # -1.5 %
    c2 = check_claims(close, {"s1": "test"}, rpe_tolerance=0.02)[1]
    assert c2.status == "cannot be checked" and "within the seed spread of +-2.0 %" in c2.detail
    assert check_claims(close, {"s1": "test"}, rpe_tolerance=0.01)[1].status == "holds"
    assert check_claims(close, {"s1": "test"})[1].status == "holds"  # no tolerance: the sign alone
    assert check_claims(table, {"s1": "test"}, rpe_tolerance=0.4)[1].status == "does not hold"  # +50 %
    # an unseen recording without ground truth (a real one) is named, not "missing": the claims still decide
    good = {"s1": {"full": {"ape_m": 0.5, "rpe_m": 0.1}, "baseline": {"ape_m": 1.0, "rpe_m": 0.2},
                   "gmm": {"ape_m": 0.6, "rpe_m": 0.1}, "plain": {"ape_m": 0.7, "rpe_m": 0.2}}}
    real = {**good, "r1": {v: {"ape_m": float("nan"), "rpe_m": float("nan")} for v in good["s1"]}}
    roles = {"s1": "test", "r1": "test"}
    for with_gt in (None, {"s1"}):
        c = check_claims(real, roles, with_gt)
        assert [x.status for x in c] == ["holds"] * 3
        assert all(x.detail.endswith(" (no ground truth, not checked: ['r1'])") for x in c)
    # with ground truth claimed for r1, its missing APE is what the claims say
    c = check_claims(real, roles, {"s1", "r1"})
    assert [x.status for x in c] == ["cannot be checked"] * 3 and "APE missing on ['r1']" in c[0].detail


def test_lidar_only_claim_names_each_failing_variant_per_sequence():
    table = {"s1": {"lidar_only": {"ape_m": 1.0}, "baseline": {"ape_m": 1.2}, "full": {"ape_m": 0.8},
                    "gmm": {"ape_m": 1.0}},
             "s2": {"lidar_only": {"ape_m": 2.0}, "baseline": {"ape_m": 1.5}, "full": {"ape_m": 2.5},
                    "gmm": {"ape_m": 1.9}},
             "s3": {"lidar_only": {"ape_m": 3.0}, "baseline": {"ape_m": 1.0}, "full": {"ape_m": 1.0},
                    "gmm": {"ape_m": 3.0}}}
    roles = {"s1": "train", "s2": "test", "s3": "test"}
    c = check_claims(table, roles)[3]
    assert c.text == "every fused variant's APE <= lidar_only's on every sequence with ground truth"
    assert c.status == "does not hold"
    # equal APE is not a failure (<=); each failure with its margin, per sequence
    assert c.detail.startswith("s1: baseline 1.200 m > 1.000 m (+0.200 m, +20.0 %); "
                               "s2: full 2.500 m > 2.000 m (+0.500 m, +25.0 %); holds on s3: all 3 <= 3.000 m")
    ok = {s: {v: {"ape_m": 0.5 * m["ape_m"] if v != "lidar_only" else m["ape_m"]} for v, m in row.items()}
          for s, row in table.items()}
    assert check_claims(ok, roles)[3].status == "holds"
    # a sequence without ground truth is not checked; a missing APE where there is ground truth is said
    nogt = {**ok, "s4": {"lidar_only": {"ape_m": float("nan")}, "full": {"ape_m": float("nan")}}}
    assert check_claims(nogt, {**roles, "s4": "test"}, {"s1", "s2", "s3"})[3].status == "holds"
    c = check_claims(nogt, {**roles, "s4": "test"}, {"s1", "s2", "s3", "s4"})[3]
    assert c.status == "cannot be checked" and "s4: lidar_only APE missing" in c.detail
    # a variant never evaluated (skipped network) is named, not checked
    skipped = {s: {**row, "supervised": {"ape_m": float("nan")}} for s, row in ok.items()}
    c = check_claims(skipped, roles)[3]
    assert c.status == "holds" and "not evaluated: supervised" in c.detail
    assert check_claims({"s1": {"lidar_only": {"ape_m": 1.0}}}, roles)[3].status == "cannot be checked"


def test_reference_table_and_lidar_only_first(synthetic):
    root, sequences, report = synthetic
    ref = re.search(r'<table id="reference-table">(.*?)</table>', report.html, re.S).group(1)
    rows = [re.findall(r'<td(?: class="([^"]*)")?>(.*?)</td>', r, re.S)
            for r in re.findall(r"<tr>(.*?)</tr>", ref, re.S)]
    rows = {re.sub("<.*?>", "", r[0][1]): r[1:] for r in rows if r}
    assert list(rows) == VARIANTS[1:]
    for k, s in enumerate(sequences):
        r = s.metrics["variants"]["lidar_only"]["metrics"]["ape_m"]
        for v in VARIANTS[1:]:
            a = s.metrics["variants"][v]["metrics"]["ape_m"]
            cls, text = rows[v][k]
            assert text == f"{a - r:+.3f} m ({(a - r) / r * 100:+.1f} %)"
            assert cls == ("worse" if v == "baseline" else "better")
    # the same after SE(3) alignment, from ape_se3_m
    se3 = re.search(r'<table id="reference-se3-table">(.*?)</table>', report.html, re.S).group(1)
    cells = [re.findall(r"<td(?: class=\"[^\"]*\")?>(.*?)</td>", r, re.S) for r in re.findall(r"<tr>(.*?)</tr>", se3, re.S)]
    cells = {re.sub("<.*?>", "", r[0]): r[1:] for r in cells if r}
    for k, s in enumerate(sequences):
        r = s.metrics["variants"]["lidar_only"]["metrics"]["ape_se3_m"]
        a = s.metrics["variants"]["full"]["metrics"]["ape_se3_m"]
        assert cells["full"][k] == f"{a - r:+.3f} m ({(a - r) / r * 100:+.1f} %)"
        assert a != s.metrics["variants"]["full"]["metrics"]["ape_m"]
    # the table puts lidar_only first whatever the params order
    seqs, datasets, run = load_all(root, list(SEQS.items()))
    html = build_report(seqs, datasets, run, VARIANTS[1:] + VARIANTS[:1], ReportParams()).html
    assert [re.sub("<.*?>", "", r[0][1]) for r in _table_cells(html)] == VARIANTS


def test_lidar_only_drawn_tested_and_outage_labelled(synthetic):
    _, _, report = synthetic
    for s in SEQS:
        fig = re.search(rf'<svg class="figure" data-figure="trajectory-{s}".*?</svg>', report.html, re.S).group(0)
        assert 'stroke="#d62728"' in fig and ">lidar_only</text>" in fig
        box = re.search(rf'<svg class="figure" data-figure="box-{s}".*?</svg>', report.html, re.S).group(0)
        assert "lidar_only" in box
    pairs = {(r["sequence"], r["a"], r["b"]) for r in report.ttest_rows}
    for s in SEQS:
        assert {(s, "lidar_only", "baseline"), (s, "lidar_only", "full")} <= pairs
    t = next(r for r in report.ttest_rows if r["sequence"] == "seq_b" and (r["a"], r["b"]) == ("lidar_only", "full"))
    assert t["mean_diff_m"] > 0  # LiDAR alone drifts 4x more than full
    # A drift is one slow realisation: too few independent blocks on one sequence to test it.
    assert t["blocks"] * t["block_poses"] <= t["n"] and np.isnan(t["p_value"]) == (t["blocks"] < 3)
    assert "lidar_only has no LiDAR in the span and no IMU: its 20 withheld edges are bridged" in report.html


def _holm_step_down(p, alpha):
    """Holm's procedure as written: walk the sorted p, reject while p_(j) <= alpha / (m - j + 1)."""
    finite = [(v, i) for i, v in enumerate(p) if np.isfinite(v)]
    rejected = set()
    for j, (v, i) in enumerate(sorted(finite)):
        if v > alpha / (len(finite) - j):
            break
        rejected.add(i)
    return rejected


def test_holm_adjustment_rejects_what_the_step_down_procedure_rejects():
    rng = np.random.default_rng(11)
    for trial in range(200):
        p = rng.uniform(0, 1, rng.integers(1, 12)) ** rng.uniform(1, 6)  # many small ones
        p[rng.uniform(size=len(p)) < 0.2] = np.nan  # too few blocks: no test, not in the family
        adj = holm_adjust(p)
        assert np.array_equal(np.isnan(adj), np.isnan(p))
        ok = np.isfinite(p)
        assert np.all(adj[ok] >= p[ok]) and np.all(adj[ok] <= 1.0)
        for alpha in (0.01, 0.05, 0.2):
            assert {i for i in range(len(p)) if adj[i] <= alpha} == _holm_step_down(p, alpha), (trial, alpha)
    # closed form on three tests: (3 p1, max(3 p1, 2 p2), max(.., p3))
    assert holm_adjust([0.04, 0.01, 0.03]) == pytest.approx([0.06, 0.03, 0.06])


def test_report_significance_reads_the_holm_adjusted_p(synthetic):
    """Over every sequence's tests at once: white pose errors (many blocks, finite p), one variant
    3 mm worse, the rest level."""
    from dataclasses import replace
    _, sequences, _ = synthetic
    rng = np.random.default_rng(3)
    white = []
    for s in sequences:
        trajs = {v: Trajectory(s.gt.t_ns, s.gt.xyz + rng.normal(0, 0.01, s.gt.xyz.shape)
                               + (0.003 if v == "lidar_only" else 0.0), s.gt.quat, v) for v in VARIANTS}
        white.append(replace(s, trajectories=trajs))
    _, datasets, run = load_all(synthetic[0], list(SEQS.items()))
    report = build_report(white, datasets, run, VARIANTS, ReportParams())
    rows = [r for r in report.ttest_rows if np.isfinite(r["p_value"])]
    assert len(rows) == len(report.ttest_rows) >= 4
    assert min(r["p_value"] for r in rows) < 0.05 / len(rows)  # the 3 mm offset survives the adjustment
    assert [r["p_holm"] for r in rows] == pytest.approx(list(holm_adjust([r["p_value"] for r in rows])))
    assert re.search(rf"Holm over the report\S*s {len(rows)} tests", report.html)


def _pose_errors(e):
    from kiss_imu.eval.metrics import PoseErrors
    t = np.arange(len(e), dtype=np.int64) * 100_000_000
    return PoseErrors(t, np.asarray(e, float), len(e), len(e), t)


def test_paired_ttest_on_batch_means_matches_textbook_formula():
    rng = np.random.default_rng(5)
    n = 601  # not a multiple of the batch count: every pose still counts
    common = rng.normal(0, 0.1, n).cumsum()  # both variants share a drifting error
    a = common + rng.normal(0.02, 0.05, n)  # a is 2 cm worse, with white noise
    b = common + rng.normal(0.0, 0.05, n)
    t = paired_ttest({"a": _pose_errors(a), "b": _pose_errors(b)}, "a", "b")
    d = a - b
    m = np.array([d[:201].mean(), d[201:401].mean(), d[401:].mean()])  # 3 consecutive batches, by hand
    tstat = m.mean() / (m.std(ddof=1) / np.sqrt(3))
    assert (t.block, t.blocks, t.n) == (200, 3, n)
    assert t.mean_diff == pytest.approx(d.mean(), rel=1e-12)
    assert t.p_value == pytest.approx(2 * stats.t.sf(abs(tstat), 2), rel=1e-9)
    assert t.p_value < 0.01


@pytest.mark.parametrize("phi, level", [(0.9, 0.085), (0.95, 0.09)])
def test_paired_ttest_keeps_its_level_on_autocorrelated_differences(phi, level):
    """Zero-mean AR(1) differences at the report's 400 poses (APE along a trajectory): a per-pose
    ttest_rel rejects most of the time at 5 %; the batch test about as often as it should. (Batches
    one correlation length long, read from the same data, rejected 12 % at phi 0.95.)"""
    from scipy.signal import lfilter
    rng = np.random.default_rng(6)
    n, trials, rej_batch, rej_pose = 400, 400, 0, 0
    for _ in range(trials):
        e = lfilter([1.0], [1.0, -phi], rng.normal(0, 0.01, n))
        base = rng.normal(1.0, 0.1, n)
        t = paired_ttest({"a": _pose_errors(base + e), "b": _pose_errors(base)}, "a", "b")
        rej_batch += bool(t.p_value < 0.05)
        rej_pose += bool(stats.ttest_rel(base + e, base).pvalue < 0.05)
    assert rej_pose / trials > 0.5
    assert rej_batch / trials < level


def test_label_errors_recover_the_known_offset(synthetic):
    _, sequences, report = synthetic
    s = sequences[0]
    from kiss_imu.report.build import sequence_label_errors
    e = sequence_label_errors(s)
    np.testing.assert_allclose(e.loc[e.source == "icp", "err_t_label"], 0.0, atol=1e-6)
    np.testing.assert_allclose(e.loc[e.source == "pgo", "err_t_label"], 0.1, atol=1e-6)
    assert e["err_r_label"].max() < 1e-7
    assert re.search(r"<td class=\"name\">seq_a</td><td>seen</td><td>199</td><td>0.7487", report.html)


def test_long_csv_has_every_metric(synthetic):
    root, sequences, report = synthetic
    text = csv_text(report.metrics_rows, METRICS_COLUMNS)
    write_text(text, root / "metrics.csv")
    df = pd.read_csv(root / "metrics.csv")
    assert list(df.columns) == list(METRICS_COLUMNS)
    # 2 sequences x 7 variants x 3 metrics + 7 variants x 2 outage metrics on seq_b
    # + per sequence the selected labels' edge errors (4) and PGO share (the synthetic labels
    # carry no ICP/PGO candidate columns, so only the selected label is scored)
    # + the pgo bias rows: 6 end estimates each, seq_a (with truth) 6 true values and 5 errors more
    # + the baseline graph's 4 variance factors per sequence, and seq_a's drift factor
    assert len(df) == 2 * 7 * 3 + 7 * 2 + 2 * 5 + 2 * 6 + 11 + 2 * 4 + 1
    vf = df[df.metric.str.startswith("variance_scale_")]
    assert set(vf.variant) == {"baseline"} and set(vf[vf.sequence == "seq_a"].metric) == {
        "variance_scale_icp_tilt", "variance_scale_icp_yaw", "variance_scale_icp_trans", "variance_scale_scan_trans",
        "variance_scale_drift_trans"}
    lo = df[df.variant == "lidar_only"]
    assert set(lo.metric) == {"ape_m", "ape_se3_m", "rpe_m", "outage_ape_m", "outage_ape_in_outage_m"}
    assert lo[lo.metric == "rpe_m"].value.isna().all() and lo[lo.metric == "ape_m"].value.notna().all()
    labels = df[df.variant == "pseudo_labels"]
    assert set(labels.metric) == {"edge_trans_median_m", "edge_trans_p95_m", "edge_rot_median_rad",
                                  "edge_rot_p95_rad", "pgo_share"}
    # pgo-sourced labels are 0.1 m off, icp-sourced ones exact: the p95 sees the offset
    p95 = labels[(labels.sequence == "seq_a") & (labels.metric == "edge_trans_p95_m")].value.item()
    assert p95 == pytest.approx(0.1, abs=1e-6)
    row = df[(df.sequence == "seq_b") & (df.variant == "full") & (df.metric == "ape_m")]
    assert row.value.item() == pytest.approx(sequences[1].metrics["variants"]["full"]["metrics"]["ape_m"], rel=1e-15)
    assert set(df[df.sequence == "seq_b"].role) == {"test"}
    assert "outage_ape_in_outage_m" in set(df.metric)
    assert [r["stage"] for r in report.timing_rows] == ["evaluate@seq_b", "extract@seq_a"]


def test_report_is_deterministic(synthetic):
    root, _, report = synthetic
    sequences, datasets, run = load_all(root, [(k, r) for k, r in SEQS.items()])
    again = build_report(sequences, datasets, run, VARIANTS, ReportParams())
    assert again.html == report.html


def test_every_figure_present(synthetic):
    _, _, report = synthetic
    ids = re.findall(r'<svg class="figure" data-figure="([^"]+)"', report.html)
    expected = {"trajectory-seq_a", "trajectory-seq_b", "box-seq_a", "box-seq_b", "outage-seq_b",
                "gmm-occupancy-sim", "gmm-bic-sim", "motion-sim", "curves-sim-plain", "curves-sim-gmm",
                "curves-sim-supervised", "label-shares", "bias-gyro-seq_a", "bias-accel-seq_a", "bias-gyro-seq_b",
                "bias-accel-seq_b"}
    assert set(ids) == expected
    assert "cannot be drawn" not in report.html
    assert "no-such-package-xyz</td><td>not installed" in report.run_html


def test_report_builds_with_every_piece_missing(tmp_path):
    sequences = [load_sequence("lonely", "sim", "test", "", tmp_path / "nope", tmp_path / "gt.parquet",
                               tmp_path / "labels.parquet", VARIANTS, pgo_path=tmp_path / "pgo.parquet",
                               bias_truth_path=tmp_path / "bias_truth.parquet")]
    datasets = [load_dataset("sim", "", tmp_path / "gmm", tmp_path / "motion.json", {"plain": tmp_path / "m"})]
    run = load_run(tmp_path, tmp_path / "params.yaml", tmp_path / "timings", ["numpy"])
    html = build_report(sequences, datasets, run, VARIANTS, ReportParams()).html
    for what in ("trajectory figure of lonely", "APE box plot of lonely", "The outage scenario",
                 "GMM occupancy of sim", "BIC curve of sim", "motion distances of sim",
                 "training curves of sim/plain", "params.yaml", "IMU bias figures of lonely"):
        assert f"{what} cannot be drawn" in html, what
    assert "evaluation metrics" in html and "does not exist" in html  # the reason names the file
    assert html.count('class="missing"') >= 9
    assert "pgo node biases" in html  # the reason names what is missing
    assert "true biases" not in html  # no bias truth is not a missing piece (real recordings have none)
    assert "lonely" in html and "cannot be checked" in html


def test_svg_maps_data_to_pixels():
    assert svg.nice_ticks(0, 1) == [0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
    assert svg.nice_ticks(-3.2, 7.9, 5) == [0.0, 5.0]  # step 2.22 rounds up to 5
    out = svg.line_chart([svg.Series("a", np.array([0.0, 10.0]), np.array([0.0, 10.0]))], "t", "x", "y", "f")
    # limits pad 5 %: x in [-0.5, 10.5] spans the plot width
    w = svg.WIDTH - svg.MARGIN["left"] - svg.MARGIN["right"]
    h = svg.HEIGHT - svg.MARGIN["top"] - svg.MARGIN["bottom"]
    x0 = svg.MARGIN["left"] + 0.5 / 11 * w
    y0 = svg.MARGIN["top"] + h - 0.5 / 11 * h
    assert f'points="{x0:.2f},{y0:.2f} ' in out
    assert len(svg.decimate(10_000, 100)) == 100 and svg.decimate(10_000, 100)[-1] == 9999


def test_edge_error_rows_measure_each_candidate_against_ground_truth():
    from kiss_imu.eval.metrics import Trajectory
    from kiss_imu.report.build import edge_error_rows
    from kiss_imu.report.inputs import SequenceInputs

    # Ground truth: straight line along x at 1 m/s, identity attitude, sampled at 100 Hz.
    t = np.arange(0, 2_000_000_001, 10_000_000, dtype=np.int64)
    xyz = np.stack([t * 1e-9, np.zeros(len(t)), np.zeros(len(t))], axis=1)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    gt = Trajectory(t, xyz, quat, "gt")
    ti = np.arange(0, 1_900_000_000, 100_000_000, dtype=np.int64)
    n = len(ti)
    lab = {"edge": np.arange(n), "t_i_ns": ti, "t_j_ns": ti + 100_000_000, "valid": np.ones(n, bool),
           "source": np.where(np.arange(n) % 4 == 0, "pgo", "icp")}
    # ICP: 2 cm too long; PGO: exact; the label is whichever source was chosen.
    for prefix, dx in (("icp_", 0.12), ("pgo_", 0.10)):
        lab.update({prefix + "x": np.full(n, dx), prefix + "y": np.zeros(n), prefix + "z": np.zeros(n),
                    prefix + "qx": np.zeros(n), prefix + "qy": np.zeros(n), prefix + "qz": np.zeros(n),
                    prefix + "qw": np.ones(n)})
    chosen = np.where(lab["source"] == "pgo", 0.10, 0.12)
    lab.update({"x": chosen, "y": np.zeros(n), "z": np.zeros(n), "qx": np.zeros(n), "qy": np.zeros(n),
                "qz": np.zeros(n), "qw": np.ones(n)})
    s = SequenceInputs(key="s", dataset="d", role="test", gt=gt, labels=pd.DataFrame(lab))
    rows = {(r["variant"], r["metric"]): r["value"] for r in edge_error_rows(s)}
    assert rows[("icp_edges", "edge_trans_median_m")] == pytest.approx(0.02, abs=1e-9)
    assert rows[("pgo_edges", "edge_trans_p95_m")] == pytest.approx(0.0, abs=1e-9)
    assert rows[("pseudo_labels", "edge_trans_median_m")] == pytest.approx(0.02, abs=1e-9)
    assert rows[("pseudo_labels", "pgo_share")] == pytest.approx(np.mean(lab["source"] == "pgo"))
    assert rows[("icp_edges", "edge_rot_median_rad")] == pytest.approx(0.0, abs=1e-9)


def _svg(html, fig_id):
    return re.search(rf'<svg class="figure" data-figure="{fig_id}".*?</svg>', html, re.S).group(0)


def _bias_line(html, seq):
    return re.search(rf'<p class="bias-check" data-sequence="{seq}">(.*?)</p>', html, re.S).group(1)


def test_bias_section_reports_the_known_end_error(synthetic):
    root, sequences, report = synthetic
    g_ratio = np.linalg.norm(OFFSET[:3]) / np.linalg.norm(B0[:3])  # 2e-4 / 2.29e-3 = 8.7 %
    a_ratio = np.linalg.norm(OFFSET[3:]) / np.linalg.norm(B0[3:])
    line = _bias_line(report.html, "seq_a")
    assert (f"gyro bias error |b_est - b_true| = {np.linalg.norm(OFFSET[:3]) * 1e3:.4f} mrad/s against the true "
            f"turn-on bias |b_true(t0)| = {np.linalg.norm(B0[:3]) * 1e3:.4f} mrad/s: <b>{g_ratio * 100:.1f} %</b>, "
            '<span class="claim-holds">holds</span> (claim: under 20 %)') in line
    assert f"{a_ratio * 100:.1f} %, no claim" in line
    assert _bias_line(report.html, "seq_b") == "seq_b: no ground truth."
    assert '<section id="biases"><h2>IMU bias estimates (pgo stage)</h2>' in report.html
    # metrics.csv: the estimate, truth and ratio at the last node
    rows = {(r["sequence"], r["metric"]): r["value"] for r in report.metrics_rows if r["variant"] == "pgo"}
    t_nodes, true_end, est_end = write_biases(root / "check", _gt().t_ns, with_truth=True)
    for i, c in enumerate(BIAS_COLS):
        u = "rad_s" if c.startswith("bg") else "m_s2"
        assert rows[("seq_a", f"{c}_end_{u}")] == pytest.approx(est_end[i], rel=1e-12)
        assert rows[("seq_a", f"true_{c}_end_{u}")] == pytest.approx(true_end[i], rel=1e-12, abs=1e-15)
        assert ("seq_b", f"true_{c}_end_{u}") not in rows and ("seq_b", f"{c}_end_{u}") in rows
    assert rows[("seq_a", "gyro_bias_err_pct")] == pytest.approx(g_ratio * 100, rel=1e-6)
    assert rows[("seq_a", "gyro_bias_err_end_rad_s")] == pytest.approx(2e-4, rel=1e-6)
    assert rows[("seq_a", "true_bg_turn_on_norm_rad_s")] == pytest.approx(np.linalg.norm(B0[:3]), rel=1e-12)
    assert rows[("seq_a", "accel_bias_err_end_m_s2")] == pytest.approx(0.01, rel=1e-6)
    assert ("seq_b", "gyro_bias_err_pct") not in rows


def test_bias_plots_draw_estimate_and_dashed_truth_per_axis(synthetic):
    _, _, report = synthetic
    colors = ("#d62728", "#2ca02c", "#1f77b4")
    for which, unit in (("gyro", "mrad/s"), ("accel", "m/s^2")):
        fig = _svg(report.html, f"bias-{which}-seq_a")
        assert f"bias [{unit}]</text>" in fig and "time from first node [s]</text>" in fig
        for c in colors:  # per axis: the estimate solid, the truth dashed in the same colour
            assert re.search(rf'<polyline fill="none" stroke="{c}" stroke-width="1.6" points=', fig)
            assert re.search(rf'<polyline fill="none" stroke="{c}" stroke-width="1.6" stroke-dasharray="5,3" '
                             "points=", fig)
        assert fig.count("<polyline") == 6
        nogt = _svg(report.html, f"bias-{which}-seq_b")
        assert nogt.count("<polyline") == 3 and "stroke-dasharray=\"5,3\" points" not in nogt
    # time axis from the first node: the x ticks start at 0 and the last node is 19.9 s after the first
    fig = _svg(report.html, "bias-gyro-seq_a")
    assert 'text-anchor="middle" font-size="11">0</text>' in fig
    # gyro in mrad/s: the truth's z axis starts at 0.5 mrad/s and ends at 0.5 - 0.2 = 0.3 mrad/s;
    # the y range spans the estimate's early transient (about 1e-3 rad/s = 1 mrad/s above the truth)
    ticks = [float(v) for v in re.findall(r'text-anchor="end" font-size="11">([-\d.e]+)</text>', fig)]
    assert min(ticks) >= -3 and max(ticks) <= 3 and max(ticks) >= 1


def test_true_bias_is_what_the_unit_reads_at_rest_g_sensitivity_and_accel_scale_added(tmp_path):
    """The unit measures w_m = T_g w + G f + b_g, f_m = T_a f + b_a: at rest in the recording's mean
    attitude it reads G f + b_g and (T_a - I) f + b_a; that offset joins the reference, the gyro scale
    acting on the rate (zero at rest) does not."""
    from kiss_imu.report.biases import bias_check
    from kiss_imu.io.bias_truth import read_effective_biases
    from kiss_imu.report.inputs import SequenceInputs, read_biases

    rng = np.random.default_rng(3)
    t = _gt().t_ns
    b = np.tile(B0, (len(t), 1))
    w = rng.normal(0, 0.3, (len(t), 3))
    f = np.array([0.2, -0.1, 9.8]) + rng.normal(0, 1.0, (len(t), 3))
    Tg = np.eye(3) + rng.normal(0, 5e-3, (3, 3))
    Ta = np.eye(3) + rng.normal(0, 5e-3, (3, 3))
    G = rng.normal(0, 3e-4, (3, 3))
    write_truth(tmp_path, t, b, w, f, Tg, Ta, G)
    eff = read_effective_biases(tmp_path / "truth.parquet", tmp_path / "sim.json")
    # the measurement model at rest (w = 0) under the mean specific force, minus that force
    f_rest = np.tile(f.mean(0), (len(t), 1))
    meas_g = f_rest @ G.T + b[:, :3]  # w = 0 at rest: T_g w vanishes
    meas_a = f_rest @ Ta.T + b[:, 3:]
    np.testing.assert_allclose(eff[BIAS_COLS[:3]].to_numpy(), meas_g, rtol=0, atol=1e-12)
    np.testing.assert_allclose(eff[BIAS_COLS[3:]].to_numpy(), meas_a - f_rest, rtol=0, atol=1e-12)
    assert np.linalg.norm(eff[BIAS_COLS[:3]].to_numpy()[0] - B0[:3]) > 1e-3  # far from the additive bias alone
    # an estimate at the effective bias has no error; the additive truth would have called it one
    k = np.arange(5, len(t), 10)
    est = eff[BIAS_COLS].to_numpy()[k]
    write_table(pd.DataFrame({"node": np.arange(len(k), dtype=np.int32), "t_ns": t[k], **dict(zip(BIAS_COLS, est.T))}),
                tmp_path / "pgo.parquet")
    s = SequenceInputs("g", "sim", "test", pgo_biases=read_biases(tmp_path / "pgo.parquet", "pgo"), bias_truth=eff)
    assert bias_check(s).gyro[0] < 1e-12 and bias_check(s).accel[0] < 1e-12
    s.bias_truth = read_biases(tmp_path / "truth.parquet", "additive")
    assert bias_check(s).gyro[2] > 0.2
    # the error model off: the additive bias, whatever sim.json's matrices say
    write_truth(tmp_path, t, b, w, f, Tg, Ta, G, enabled=False)
    off = read_effective_biases(tmp_path / "truth.parquet", tmp_path / "sim.json")
    np.testing.assert_array_equal(off[BIAS_COLS].to_numpy(), b)
    # a record without the matrices is named
    write_json({"gyro_T": Tg.tolist(), "accel_T": [[1.0]], "imu_errors": {}, "imu_errors_enabled": True},
               tmp_path / "sim.json")
    with pytest.raises(KissImuError, match=r"sim\.json: expected 3x3 accel_T"):
        read_effective_biases(tmp_path / "truth.parquet", tmp_path / "sim.json")


def test_extract_copies_the_effective_biases_only_from_a_complete_simulator_directory(tmp_path):
    """write_bias_truth (called by extract): the simulator's two files -> bias_truth.parquet equal to
    read_effective_biases; neither (a real recording) -> nothing; one alone -> an error naming the other."""
    from kiss_imu.io.bias_truth import BIAS_TRUTH_FILE, read_effective_biases, write_bias_truth
    from kiss_imu.report.inputs import read_biases

    rng = np.random.default_rng(5)
    t = _gt().t_ns
    f = np.array([0.1, 0.0, 9.8]) + rng.normal(0, 0.5, (len(t), 3))
    G = rng.normal(0, 3e-4, (3, 3))
    sim, out = tmp_path / "raw", tmp_path / "extract"
    sim.mkdir(), out.mkdir()
    write_truth(sim, t, np.tile(B0, (len(t), 1)), rng.normal(0, 0.3, (len(t), 3)), f, np.eye(3), np.eye(3), G)
    (sim / "rec.bag").write_bytes(b"")
    assert write_bias_truth(sim / "rec.bag", out) == len(t)  # a root naming the bag file: its directory
    got = read_biases(out / BIAS_TRUTH_FILE, "copy")
    pd.testing.assert_frame_equal(got, read_effective_biases(sim / "truth.parquet", sim / "sim.json"))
    assert np.abs(got[BIAS_COLS[:3]].to_numpy() - B0[:3]).max() > 1e-3  # the g-sensitivity term is in it
    real = tmp_path / "real"
    real.mkdir()
    assert write_bias_truth(real, tmp_path / "none") == 0 and not (tmp_path / "none").exists()
    (sim / "sim.json").unlink()
    with pytest.raises(KissImuError, match=r"has \['truth.parquet'\] but not \['sim.json'\]"):
        write_bias_truth(sim, out)


def test_bias_claim_fails_and_degenerate_cases(tmp_path):
    from kiss_imu.report.biases import bias_check, bias_check_line
    from kiss_imu.report.inputs import SequenceInputs, read_biases

    t = _gt().t_ns  # 20 s: the estimate's early transient has died out by the end
    write_biases(tmp_path, t, with_truth=True, offset=np.array([0.0, 6e-4, 0.0, 0.0, 0.0, 0.0]))
    s = SequenceInputs("bad", "sim", "test", pgo_biases=read_biases(tmp_path / "pgo.parquet", "pgo"),
                       bias_truth=read_biases(tmp_path / "truth.parquet", "truth"))
    c = bias_check(s)
    assert c.gyro[2] == pytest.approx(6e-4 / np.linalg.norm(B0[:3]), rel=1e-6)  # 26 %
    line = bias_check_line(s, c)
    assert f"<b>{c.gyro[2] * 100:.1f} %</b>" in line and '<span class="claim-fails">does not hold</span>' in line
    # truth that ends before the last node: no comparison, said so
    s.bias_truth = s.bias_truth.iloc[:1000]
    assert "no ground truth at the last node" in bias_check_line(s, bias_check(s))
    # an ideal IMU (zero true bias): the ratio is undefined, not a pass
    s.bias_truth = read_biases(tmp_path / "truth.parquet", "truth").assign(**{c: 0.0 for c in BIAS_COLS})
    line = bias_check_line(s, bias_check(s))
    assert "cannot be checked" in line and "claim-holds" not in line


def test_page_depends_on_params_and_data_only_and_provenance_goes_to_run_html(synthetic):
    """index.html is a DVC output: another commit, other package versions and other stage times
    must leave it byte-identical (a fresh clone's run rewrites the same dvc.lock)."""
    from dataclasses import replace
    root, sequences, report = synthetic
    _, datasets, run = load_all(root, [(s.key, s.role) for s in sequences])
    first = build_report(sequences, datasets, replace(run, commit="a" * 40), VARIANTS, ReportParams())
    other = replace(run, commit="0" * 40, packages={"numpy": "0.0"},
                    timings=[{"stage": "icp@seq_a", "seconds": 123.4}])
    again = build_report(sequences, datasets, other, VARIANTS, ReportParams())
    assert again.html == first.html == report.html
    assert "a" * 40 in first.run_html and "0" * 40 in again.run_html and "0" * 40 not in again.html
    assert "icp@seq_a</td><td>123.4" in again.run_html and 'href="run.html"' in report.html


def test_full_vs_baseline_claim_fails_on_one_sequence_even_when_another_lacks_ape():
    nan = float("nan")
    roles = {"a": "test", "b": "test", "c": "test"}
    table = {"a": {"full": {"ape_m": 0.5}, "baseline": {"ape_m": 0.4}},  # fails
             "b": {"full": {"ape_m": nan}, "baseline": {"ape_m": 0.4}},  # missing
             "c": {"full": {"ape_m": 0.1}, "baseline": {"ape_m": 0.4}}}
    c = check_claims(table, roles)[0]
    assert c.status == "does not hold"
    assert c.detail == "a: full 0.500 m vs baseline 0.400 m (APE missing on ['b'])"
    table["a"]["full"]["ape_m"] = 0.3  # no failure left: the missing one decides
    c = check_claims(table, roles)[0]
    assert c.status == "cannot be checked" and "['b']" in c.detail
    table["b"]["full"]["ape_m"] = 0.2
    c = check_claims(table, roles)[0]
    assert c.status == "holds" and c.detail.startswith("a: 0.300 m < 0.400 m")


def _label_case(rng, n, role):
    """Labels on a straight line at 1 m/s (identity attitude), each candidate off by a random
    translation and rotation; returns the SequenceInputs and the offsets (m, rotation vectors)."""
    from kiss_imu.report.inputs import SequenceInputs

    t = np.arange(0, (n + 2) * 100_000_000 + 1, 10_000_000, dtype=np.int64)
    gt = Trajectory(t, np.stack([t * 1e-9, np.zeros(len(t)), np.zeros(len(t))], axis=1),
                    np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1)), "gt")
    ti = np.arange(n, dtype=np.int64) * 100_000_000
    src = rng.choice(["icp", "pgo"], n)
    lab = {"edge": np.arange(n), "t_i_ns": ti, "t_j_ns": ti + 100_000_000, "source": src,
           "valid": np.arange(n) != 3}  # edge 3 invalid: left out of every statistic
    off = {k: (rng.normal(0, 0.02, (n, 3)), rng.normal(0, 0.01, (n, 3))) for k in ("icp", "pgo")}
    chosen = (np.where(src[:, None] == "pgo", off["pgo"][0], off["icp"][0]),
              np.where(src[:, None] == "pgo", off["pgo"][1], off["icp"][1]))
    for prefix, (dp, rv) in (("icp_", off["icp"]), ("pgo_", off["pgo"]), ("", chosen)):
        q = Rotation.from_rotvec(rv).as_quat()
        for k, c in enumerate("xyz"):
            lab[prefix + c] = (0.1 if c == "x" else 0.0) + dp[:, k]
        for k, c in enumerate(("qx", "qy", "qz", "qw")):
            lab[prefix + c] = q[:, k]
    s = SequenceInputs(key=f"s_{role}", dataset="d", role=role, gt=gt, labels=pd.DataFrame(lab))
    return s, {**off, "label": chosen}, lab


def test_label_error_table_matches_a_direct_computation():
    from kiss_imu.report.labels import LABEL_ERROR_COLUMNS, label_error_rows, label_error_table

    rng = np.random.default_rng(11)
    train, off, lab = _label_case(rng, 40, "train")
    test, *_ = _label_case(rng, 10, "test")
    rows = label_error_rows([train, test], "select")
    assert [r["sequence"] for r in rows] == ["s_train"]  # training sequences only
    r = rows[0]
    keep = lab["valid"]
    assert r["edges"] == keep.sum() and r["labels_source"] == "select"
    assert r["pgo_share"] == pytest.approx(np.mean(lab["source"][keep] == "pgo"))
    for name, (dp, rv) in off.items():
        et, er = np.linalg.norm(dp[keep], axis=1), np.linalg.norm(rv[keep], axis=1)
        for stat, fn in (("median", np.median), ("mean", np.mean)):
            assert r[f"err_t_{name}_{stat}_m"] == pytest.approx(fn(et), abs=1e-9), (name, stat)
            assert r[f"err_r_{name}_{stat}_rad"] == pytest.approx(fn(er), abs=1e-9), (name, stat)
    assert set(LABEL_ERROR_COLUMNS) == set(r)
    html = label_error_table(rows, "select")
    cells = re.findall(r"<td[^>]*>([^<]*)</td>", html)
    assert cells[0] == "s_train" and int(cells[1]) == keep.sum()
    # column order: translation [cm] median icp/pgo/label, mean icp/pgo/label, then rotation [deg]
    want = [fn(np.linalg.norm(off[n][k][keep], axis=1)) * scale
            for k, scale in ((0, 100.0), (1, np.degrees(1.0))) for fn in (np.median, np.mean) for n in off]
    np.testing.assert_allclose([float(c) for c in cells[3:]], want, rtol=1e-3)


def test_report_writes_the_label_error_rows(synthetic):
    _, sequences, report = synthetic
    trained = [s.key for s in sequences if s.role == "train" and s.labels is not None]
    assert [r["sequence"] for r in report.label_rows] == trained and trained
    assert 'id="label-errors"' in report.html


def test_table_i_has_the_in_outage_ape_where_a_sequence_has_outage_spans(synthetic):
    _, sequences, report = synthetic
    cells = _table_cells(report.html)
    # seq_a (no spans): RPE, APE at columns 2, 3; seq_b: RPE, APE, APE in outage at 4, 5, 6
    assert all(len(r) == 7 for r in cells)
    assert report.html.count("<th>APE in outage [m]</th>") == 1
    assert '<th colspan="2" class="seq" data-sequence="seq_a">' in report.html
    assert '<th colspan="3" class="seq" data-sequence="seq_b">' in report.html
    values = {VARIANTS[r]: float(cells[r][6][1]) for r in range(len(VARIANTS))}
    assert values == pytest.approx(IN_OUTAGE, abs=5e-4)
    classes = {VARIANTS[r]: cells[r][6][0] for r in range(len(VARIANTS))}
    assert (classes["baseline"], classes["lidar_only"], classes["plain"]) == ("rank1", "rank2", "rank3")
    assert "APE in outage: the LiDAR outage run" in report.html


def test_table_i_without_outages_has_no_outage_column(tmp_path):
    seqs = write_synthetic(tmp_path, with_outage=False)
    sequences, datasets, run = load_all(tmp_path, seqs)
    html = build_report(sequences, datasets, run, VARIANTS, ReportParams()).html
    assert "APE in outage" not in html and 'data-mark="outage-span"' not in html
    assert all(len(r) == 6 for r in _table_cells(html))


def _figure(html, fig_id):
    return re.search(rf'<svg class="figure" data-figure="{fig_id}".*?</svg>', html, re.S).group(0)


def test_trajectory_figures_shade_the_outage_spans(synthetic):
    _, sequences, report = synthetic
    s = next(x for x in sequences if x.key == "seq_b")
    t0 = int(s.gt.t_ns[0])
    for fig_id in ("trajectory-seq_b", "outage-seq_b"):
        fig = _figure(report.html, fig_id)
        bands = re.findall(r'<polyline [^>]*data-mark="outage-span"[^>]*points="([^"]*)"', fig)
        assert len(bands) == len(OUTAGE_SPANS_S), fig_id
        # each band runs along the ground-truth samples inside its span (fewer than max_plot_points)
        for (a, d), pts in zip(OUTAGE_SPANS_S, bands):
            rel = (s.gt.t_ns - t0) * 1e-9
            assert len(pts.split()) == int(((rel >= a - 1e-9) & (rel < a + d - 1e-9)).sum())
        assert fig.count(">LiDAR outage</text>") == 1  # one legend entry for both
        assert fig.index('data-mark="outage-span"') < fig.index('stroke="#000000"')  # under the lines
    assert 'data-mark="outage-span"' not in _figure(report.html, "trajectory-seq_a")
    # where the spans come from is said
    assert ('<p class="note outage-source" data-sequence="seq_b">Spans placed by rule (evaluate.auto_outages: '
            "2 spans of 5.0 s") in report.html
    assert "ICP edges withheld during 5.000-7.000 s, 12.000-15.000 s" in report.html


def test_outage_span_source_says_explicit_auto_or_shrunk():
    from kiss_imu.report.build import span_source
    rule = {"spans": 2, "duration_s": 5.0, "init_duration_s": 1.0, "placement": "slots"}
    auto = span_source({"outage_source": "auto", "outage_rule": rule, "outage_spans_s": [[2.1, 5.0]]})
    assert auto.startswith("Spans placed by rule (evaluate.auto_outages: 2 spans of 5.0 s") and "shrunk" not in auto
    shrunk = span_source({"outage_source": "auto", "outage_rule": {**rule, "shrunk": True},
                          "outage_spans_s": [[1.5, 0.575], [2.6, 0.575]]})
    assert "too short for 5.0 s spans: shrunk to 0.575 s" in shrunk
    assert span_source({"outage_source": "explicit"}) == "Spans given explicitly in sequences.<key>.outages."


def test_information_section_lists_each_recordings_variance_factors(synthetic):
    _, sequences, report = synthetic
    tbl = re.search(r'<table id="information-table">(.*?)</table>', report.html, re.S).group(1)
    head = re.findall(r"<th[^>]*>(.*?)</th>", tbl)
    # reading order, only these
    assert head == ["sequence", "role", "icp tilt", "icp yaw", "icp trans", "scan trans", "drift trans"]
    rows = {r[0]: r[1:] for r in (re.findall(r"<td[^>]*>(.*?)</td>", x) for x in re.findall(r"<tr>(.*?)</tr>", tbl)) if r}
    for k, s in enumerate(sequences):
        assert rows[s.key] == [s.role, f"{14.5 + k:.2f}", "4.70", "2.30", "7.10", "3.30" if k == 0 else "n/a"]
    from kiss_imu.report.information import information_section
    from kiss_imu.report.inputs import SequenceInputs
    assert "cannot be drawn" in information_section([SequenceInputs("x", "d", "test", metrics={"variants": {}})])


def test_a_variant_without_a_colour_of_its_own_gets_the_same_one_in_every_process():
    """A name outside the colour table falls back to the palette; the choice must not depend on the
    process's string-hash seed, or the same inputs would give a different page."""
    import os
    import subprocess
    import sys

    code = "from kiss_imu.report.build import _color; print(_color('my_variant'), _color('other'))"
    seen = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env=dict(os.environ, PYTHONHASHSEED=str(seed))).stdout for seed in (1, 2, 3)}
    assert len(seen) == 1
    a, b = seen.pop().split()
    assert a in svg.PALETTE and b in svg.PALETTE


def test_a_null_outage_metric_reads_n_a_in_its_cell_and_keeps_the_section():
    # metrics.json holds null where no pose falls inside a span (evaluate's json_safe)
    from kiss_imu.config.evaluate import ReportParams
    from kiss_imu.report.build import outage_section
    from kiss_imu.report.inputs import SequenceInputs

    def seq(key, ape_in):
        out = {"metrics": {"ape_m": 0.3, "ape_in_outage_m": ape_in, "drift_in_outage_m": None}, "icp_edges_withheld": 1}
        m = {"outage_source": "explicit", "outage_spans_s": [[10.0, 0.05]],
             "variants": {"full": {"metrics": {"ape_m": 0.2}, "outage": out}}}
        return SequenceInputs(key, "d", "test", metrics=m)

    html = outage_section([seq("a", None), seq("b", 0.25)], ["full"], ReportParams(), 0.01)
    assert "a: ICP edges withheld during" in html and "b: ICP edges withheld during" in html
    assert "<td>0.25</td><td>n/a</td>" in html  # b keeps its in-outage APE (the old code raised on a's null)
    assert "<td>n/a</td><td>n/a</td>" in html  # a: both in-outage cells
