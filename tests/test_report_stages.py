"""evaluate@<seq> and report as stage scripts, in a throw-away project built from simulated artifacts.

The stages run as DVC would run them (python stages/<name>.py KEY in the project root),
on a circle trajectory whose IMU and ICP edges are exact, with untrained networks.
Checks: the metrics agree with evo, the trajectory follows ground truth, the report and
CSVs are written and name what is missing, and a rerun gives byte-identical artifacts.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy.spatial.transform import Rotation

from kiss_imu.config.train import NetworkParams
from kiss_imu.graph.scan_errors import MIN_SHARE
from kiss_imu.io.artifacts import write_json, write_table
from kiss_imu.io.bias_truth import write_bias_truth
from kiss_imu.model.network import build_network, save_model

STAGES = Path(__file__).resolve().parent.parent / "stages"
G = 9.81


def _simulate(rate=200, T=12.0, w=0.25, r=6.0):
    t = 5_000_000_000 + np.arange(int(T * rate) + 1, dtype=np.int64) * (10**9 // rate)
    s = (t - t[0]) * 1e-9
    yaw = w * s
    p = np.c_[r * np.sin(yaw), r * (1 - np.cos(yaw)), 0 * s]
    R = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    a_w = np.c_[-r * w * w * np.sin(yaw), r * w * w * np.cos(yaw), 0 * s]
    acc = np.einsum("nji,nj->ni", R, a_w - np.array([0, 0, -G]))
    gyro = np.tile([0.0, 0.0, w], (len(t), 1))
    q = Rotation.from_matrix(R).as_quat()
    k = np.arange(0, len(t) - 1, 20)
    i, j = k[:-1], k[1:]
    dq = Rotation.from_matrix(np.swapaxes(R[i], 1, 2) @ R[j]).as_quat()
    dp = np.einsum("nji,nj->ni", R[i], p[j] - p[i])
    imu = pd.DataFrame({"t_ns": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
                        "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2]})
    gt = pd.DataFrame({"t_ns": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
                       "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]})
    icp = pd.DataFrame({"edge": np.arange(len(i), dtype=np.int32), "t_i_ns": t[i], "t_j_ns": t[j],
                        "x": dp[:, 0], "y": dp[:, 1], "z": dp[:, 2], "qx": dq[:, 0], "qy": dq[:, 1],
                        "qz": dq[:, 2], "qw": dq[:, 3], "overlap": np.full(len(i), 0.85),
                        "n_points": np.full(len(i), 1000, dtype=np.int32), "ok": True})
    return imu, gt, icp


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    root = tmp_path_factory.mktemp("project")
    (root / "stages").mkdir()
    for name in ("_stage.py", "layout.py", "evaluate.py", "report.py"):  # only what these stages import
        shutil.copy(STAGES / name, root / "stages" / name)
    params = {
        "sequences": {"circ": {"dataset": "sim", "role": "train", "root": "x", "bag": "y",
                               "lidar": {"topic": "/l"}, "imu": {"topic": "/i"},
                               "outages": [{"start_s": 4.0, "duration_s": 2.0}]}},
        "datasets": {"sim": {"paper_name": "toy"}}, "dataset_names": ["sim"],
        "trained_variants": ["plain", "gmm"],
        "variants": ["lidar_only", "baseline", "plain", "gmm", "adaptive", "full", "supervised"],
    }
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    imu, gt, icp = _simulate()
    ext = root / "data" / "extract" / "sim" / "train" / "circ"
    write_table(imu, ext / "imu.parquet")
    write_table(gt, ext / "gt.parquet")
    write_table(icp, root / "data" / "refine" / "icp" / "sim" / "train" / "circ.parquet")
    # IMU biases for the report: the simulator's truth under the sequence's root (params `root: x`), copied into
    # the extract directory as extract does, and a pgo
    # node table whose gyro estimate ends 1e-4 rad/s off a 1e-3 rad/s true bias (10 %)
    b0 = {"bgx": 1e-3, "bgy": 0.0, "bgz": 0.0, "bax": 0.02, "bay": 0.0, "baz": -0.01}
    # and sim.json beside it: the unit's g-sensitivity adds G f = 1e-5 x 9.81 rad/s to the additive x bias,
    # so the bias a bias state sees (the reference) is b0
    motion = {"wx": 0.0, "wy": 0.0, "wz": 0.0, "fx": 0.0, "fy": 0.0, "fz": 9.81}
    additive = {**b0, "bgx": b0["bgx"] - 9.81e-5}
    write_table(pd.DataFrame({"t_ns": imu.t_ns, **{c: np.full(len(imu), v) for c, v in {**additive, **motion}.items()}}),
                root / "x" / "truth.parquet")
    G = np.zeros((3, 3))
    G[0, 2] = 1e-5
    write_json({"gyro_T": np.eye(3).tolist(), "accel_T": np.eye(3).tolist(), "imu_errors": {"g_sensitivity": G.tolist()},
                "imu_errors_enabled": True}, root / "x" / "sim.json")
    write_bias_truth(root / "x", ext)  # extract's copy, which the report reads
    nodes = np.r_[icp.t_i_ns.to_numpy()[:1], icp.t_j_ns.to_numpy()]
    write_table(pd.DataFrame({"node": np.arange(len(nodes), dtype=np.int32), "t_ns": nodes,
                              **{c: np.full(len(nodes), v + (1e-4 if c == "bgx" else 0.0)) for c, v in b0.items()}}),
                root / "data" / "refine" / "pgo" / "sim" / "train" / "circ.parquet")
    for k, v in enumerate(("plain", "gmm")):
        save_model(build_network(NetworkParams(), seed=k), root / "models" / "sim" / v / "model.pt")
    return root


def _run(root, *args):
    env = dict(os.environ, KISS_IMU_LOG="WARNING", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, *args], cwd=root, env=env, capture_output=True, text=True, timeout=240)


@pytest.mark.slow
def test_evaluate_and_report_stages(project):
    root = project
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 0, r.stderr
    out = root / "data" / "eval" / "sim" / "train" / "circ"
    m = json.loads((out / "metrics.json").read_text())
    first = {p.name: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    assert set(first) >= {"adaptive.tum", "full.tum", "gt.tum", "metrics.json", "lidar_only.tum"}
    assert (out / "outage" / "full.tum").exists()
    # explicit spans (a train sequence: the rule would give none); absolute times from the first IMU sample
    assert (m["outage_source"], m["outage_spans_s"]) == ("explicit", [[4.0, 2.0]])
    assert m["outage_spans_ns"] == [[9_000_000_000, 11_000_000_000]] and "outage_rule" not in m
    assert m["variants"]["supervised"] == {"status": "skipped",
                                           "reason": "network 'supervised' is not in trained_variants"}
    nets = {"baseline": "none", "plain": "plain", "gmm": "gmm", "adaptive": "plain", "full": "gmm"}
    imu_t = pd.read_parquet(root / "data" / "extract" / "sim" / "train" / "circ" / "imu.parquet").t_ns.to_numpy()
    for v in nets:
        e = m["variants"][v]
        assert e["network"] == nets[v]
        assert e["weights"] == ("adaptive" if v in ("adaptive", "full") else "fixed")
        assert e["metrics"]["evo_abs_diff_m"] < 1e-6
        assert e["counts"]["icp_edges_used"] == 119 and e["counts"]["nodes"] == 120
        # exact ICP edges: the fused trajectory follows the simulated circle
        assert e["metrics"]["ape_m"] < 0.1
        assert e["outage"]["icp_edges_withheld"] == 21  # the 20 scans of [9, 11) s break 21 edges
        # one decision on persistent edge errors per run (nominal, outage): baseline's graph makes it
        for run, base in ((e, m["variants"]["baseline"]), (e["outage"], m["variants"]["baseline"]["outage"])):
            assert run["graph"]["drift"]["decided"] == ("here" if v == "baseline" else "given")
            assert run["graph"]["drift"]["states"] == base["graph"]["drift"]["states"]
            assert run["graph"]["drift"]["states"] == (run["graph"]["drift"]["share"] > MIN_SHARE)
        assert np.isfinite(e["metrics"]["rpe_m"]) and e["metrics"]["drift_10s_m"] > e["metrics"]["drift_1s_m"]
        # every RPE / drift mean says what it averaged: the whole intervals inside the ground truth
        for key, h in (("rpe_m", 0.2), ("drift_1s_m", 1.0), ("drift_10s_m", 10.0)):
            c = e["imu_intervals"][key]
            assert c["skipped_gap"] == c["skipped_short"] == 0 and c["used"] > 0
            assert c["used"] + c["skipped_coverage"] == (imu_t[-1] - imu_t[0]) // int(h * 1e9)
    # The raw IMU is exact here: the RPE protocol gives (almost) no error for the baseline,
    # and networks sharing a model share RPE (paper: Ours-dagger and Ours share RPE values).
    assert m["variants"]["baseline"]["metrics"]["rpe_m"] < 1e-3
    assert m["variants"]["gmm"]["metrics"]["rpe_m"] == m["variants"]["full"]["metrics"]["rpe_m"]
    assert m["variants"]["plain"]["metrics"]["rpe_m"] == m["variants"]["adaptive"]["metrics"]["rpe_m"]
    # lidar_only: the exact edges chained give the circle itself; no IMU metrics, with the reason
    lo = m["variants"]["lidar_only"]
    assert (lo["status"], lo["network"], lo["weights"]) == ("ok", "none", "none")
    assert lo["counts"] == {"nodes": 120, "icp_edges_used": 119, "icp_edges_failed_used": 0, "icp_edges_withheld": 0}
    assert lo["metrics"]["ape_m"] < 1e-9 and lo["metrics"]["ape_se3_m"] < 1e-9
    assert lo["metrics"]["evo_abs_diff_m"] < 1e-6
    for k in ("rpe_m", "drift_1s_m", "drift_5s_m", "drift_10s_m"):
        assert lo["metrics"][k] is None and lo["null_reasons"][k].startswith("not applicable: lidar_only uses no IMU")
    # the outage: 21 edges withheld and bridged at constant velocity, exact on a circle at constant speed
    assert lo["outage"]["icp_edges_withheld"] == 21
    assert lo["outage"]["bridge"]["method"] == "constant_velocity" and lo["outage"]["bridge"]["edges_bridged"] == 21
    assert lo["outage"]["counts"]["icp_edges_used"] == 98
    assert lo["outage"]["metrics"]["ape_in_outage_m"] < 1e-9 and lo["outage"]["metrics"]["drift_in_outage_m"] < 1e-9
    # every outage run is scored against the LiDAR too: with exact ICP edges the chained registrations
    # are the truth (in another frame), so the drift against them is the drift against the truth
    assert lo["outage"]["metrics"]["lidar_drift_in_outage_m"] < 1e-9
    for v in nets:
        o = m["variants"][v]["outage"]["metrics"]
        assert o["drift_in_outage_m"] > 1e-6  # the IMU bridged something
        assert o["lidar_drift_in_outage_m"] == pytest.approx(o["drift_in_outage_m"], rel=1e-9, abs=1e-12)
    # same world frame as the fused variants: the graph's initial pose (origin, attitude from gravity),
    # which the PGO then refines by the initialisation's error (here ~3 mrad: one-sided finite-difference
    # velocity on a circle, kiss_imu.graph.init)
    lidar_first = np.array((out / "lidar_only.tum").read_text().splitlines()[0].split(), float)
    base_first = np.array((out / "baseline.tum").read_text().splitlines()[0].split(), float)
    assert lidar_first[0] == base_first[0] and np.allclose(lidar_first[1:4], base_first[1:4], atol=1e-6)
    assert (Rotation.from_quat(lidar_first[4:]).inv() * Rotation.from_quat(base_first[4:])).magnitude() < 1e-2
    # Same inputs -> byte-identical artifacts.
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 0, r.stderr
    assert {p.name: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == first

    r = _run(root, "stages/report.py")
    assert r.returncode == 0, r.stderr
    html = (root / "reports" / "index.html").read_text()
    assert 'data-figure="trajectory-circ"' in html and 'data-figure="outage-circ"' in html
    assert "pseudo-labels" in html and "does not exist" in html  # no labels in this project: said so
    # named relative to the project, so another checkout writes the same page
    assert str(root) not in html and "data/labels/" in html
    from kiss_imu.report.labels import LABEL_ERROR_COLUMNS
    assert (root / "reports" / "label_errors.csv").read_text() == ",".join(LABEL_ERROR_COLUMNS) + "\n"  # header only
    df = pd.read_csv(root / "reports" / "metrics.csv")
    ape = df[(df.variant == "full") & (df.metric == "ape_m")].value.item()
    assert ape == pytest.approx(m["variants"]["full"]["metrics"]["ape_m"], rel=1e-15)
    assert df[(df.variant == "lidar_only") & (df.metric == "rpe_m")].value.isna().all()
    assert '<td class="name"><span class="variant">lidar_only</span></td><td class="name">LiDAR only (KISS-ICP)</td>' \
        in html
    # the pgo stage's bias estimates against the truth found under the sequence's root
    pgo = df[df.variant == "pgo"].set_index("metric").value
    assert pgo["gyro_bias_err_pct"] == pytest.approx(10.0, rel=1e-9)
    assert pgo["bgx_end_rad_s"] == pytest.approx(1.1e-3, rel=1e-12) and pgo["true_bgx_end_rad_s"] == pytest.approx(1e-3, rel=1e-12)
    assert 'data-figure="bias-gyro-circ"' in html and 'data-figure="bias-accel-circ"' in html
    assert "mrad/s: <b>10.0 %</b>, <span class=\"claim-holds\">holds</span>" in html
    timings = pd.read_csv(root / "reports" / "timings.csv")
    assert "evaluate@circ" in set(timings.stage)


@pytest.mark.slow
def test_without_baseline_the_first_fused_variant_decides_on_persistent_errors(project, tmp_path):
    root = tmp_path / "p"
    shutil.copytree(project, root, ignore=shutil.ignore_patterns("eval", "reports"))
    p = yaml.safe_load((root / "params.yaml").read_text())
    p["variants"] = ["lidar_only", "full", "adaptive"]  # no baseline: full, listed first, decides
    (root / "params.yaml").write_text(yaml.safe_dump(p))
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 0, r.stderr
    m = json.loads((root / "data" / "eval" / "sim" / "train" / "circ" / "metrics.json").read_text())
    assert set(m["variants"]) == {"lidar_only", "full", "adaptive"}
    for v, decided in (("full", "here"), ("adaptive", "given")):
        for run in (m["variants"][v], m["variants"][v]["outage"]):
            assert run["graph"]["drift"]["decided"] == decided, v


@pytest.mark.slow
def test_without_ground_truth_the_outage_runs_are_scored_against_the_lidar(project, tmp_path):
    runs = {}
    for name in ("with_gt", "without_gt"):
        root = tmp_path / name
        shutil.copytree(project, root, ignore=shutil.ignore_patterns("eval", "reports"))
        if name == "without_gt":  # a real recording
            (root / "data" / "extract" / "sim" / "train" / "circ" / "gt.parquet").unlink()
        p = yaml.safe_load((root / "params.yaml").read_text())
        p["variants"] = ["lidar_only", "baseline", "full"]
        (root / "params.yaml").write_text(yaml.safe_dump(p))
        r = _run(root, "stages/evaluate.py", "circ")
        assert r.returncode == 0, r.stderr
        runs[name] = json.loads((root / "data" / "eval" / "sim" / "train" / "circ" / "metrics.json").read_text())
    m, with_gt = runs["without_gt"], runs["with_gt"]
    assert m["ground_truth"] is False
    for v in p["variants"]:
        assert "metrics" not in m["variants"][v]  # nothing to compare the whole trajectory with
        o = m["variants"][v]["outage"]["metrics"]
        assert set(o) == {"lidar_drift_in_outage_m"}
        # the reference never reads the truth: the same number as in the run that had it
        assert o["lidar_drift_in_outage_m"] == with_gt["variants"][v]["outage"]["metrics"]["lidar_drift_in_outage_m"]
    assert m["variants"]["baseline"]["outage"]["metrics"]["lidar_drift_in_outage_m"] > 1e-6


def test_evaluate_rejects_unknown_sequence(project):
    r = _run(project, "stages/evaluate.py", "nope")
    assert r.returncode == 2
    assert "KEY, one of sequences ['circ']; got ['nope']" in r.stderr


def test_report_rejects_an_argument(project):
    """The report covers every sequence: an argument is refused before anything is written."""
    reports = project / "reports"
    files = lambda: {p: p.read_bytes() for p in sorted(reports.rglob("*")) if p.is_file()}  # noqa: E731
    before = files()
    r = _run(project, "stages/report.py", "circ")
    assert r.returncode == 2
    assert "report circ: expected no arguments (this stage covers every sequence); got ['circ']" in r.stderr
    assert files() == before  # no page, no CSV, no timing file under the stray name


def _bare_project(tmp_path, evaluate, **sequence):
    (tmp_path / "stages").mkdir(parents=True)
    for name in ("_stage.py", "layout.py", "evaluate.py"):
        shutil.copy(STAGES / name, tmp_path / "stages" / name)
    params = {"sequences": {"circ": {"dataset": "sim", "role": "train", "root": "x", "bag": "y",
                                     "lidar": {"topic": "/l"}, "imu": {"topic": "/i"}, **sequence}},
              "datasets": {"sim": {}}, "dataset_names": ["sim"], "evaluate": evaluate}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    return tmp_path


def test_outage_params_are_checked_before_any_work(tmp_path):
    root = _bare_project(tmp_path / "a", {}, outages=[{"start_s": 0.5, "duration_s": 1.0}])
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 2
    assert "sequences.circ.outages: span start_s = 0.5; expected >= pgo.init_duration = 1.0 s" in r.stderr
    root = _bare_project(tmp_path / "b", {}, outages=[{"start_s": 2.0, "duration_s": 1.0},
                                                      {"start_s": 2.5, "duration_s": 1.0}])
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 2 and "spans starting at 2.0 s and 2.5 s overlap" in r.stderr
    assert "sequences.circ.outages" in r.stderr
    # the former place of explicit spans is named with the new one, per sequence it listed
    root = _bare_project(tmp_path / "c", {"outages": {"circ": [{"start_s": 2.0, "duration_s": 1.0}]}})
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 2
    assert "evaluate.outages has moved to sequences.<key>.outages" in r.stderr and "(sequences.circ.outages)" in r.stderr


def test_test_sequence_without_time_for_the_outage_rule_fails_naming_it(tmp_path):
    # a 12 s test sequence and a 12 s gravity window: no time left for the rule's spans
    root = _bare_project(tmp_path, {})
    p = yaml.safe_load((root / "params.yaml").read_text())
    p["sequences"]["circ"]["role"] = "test"
    p["sequences"]["other"] = {**p["sequences"]["circ"], "role": "train"}  # a dataset needs a train sequence
    p["pgo"] = {"init_duration": 12.0}
    (root / "params.yaml").write_text(yaml.safe_dump(p))
    imu, gt, icp = _simulate()
    write_table(imu, root / "data" / "extract" / "sim" / "test" / "circ" / "imu.parquet")
    write_table(icp, root / "data" / "refine" / "icp" / "sim" / "test" / "circ.parquet")
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 2, r.stderr
    assert ("evaluate.auto_outages: sequence circ has 11.900 s of IMU and ICP edges, 0.000 s after "
            "pgo.init_duration = 12 s; 2 spans of 5 s need more than 10 s there") in r.stderr


@pytest.mark.slow
def test_default_rule_places_two_outages_on_a_test_sequence(tmp_path):
    root = _bare_project(tmp_path, {})
    p = yaml.safe_load((root / "params.yaml").read_text())
    p["sequences"]["circ"]["role"] = "test"
    p["sequences"]["other"] = {**p["sequences"]["circ"], "role": "train"}  # a dataset needs a train sequence
    p.update(variants=["lidar_only", "baseline"], trained_variants=[])
    (root / "params.yaml").write_text(yaml.safe_dump(p))
    imu, gt, icp = _simulate()
    write_table(imu, root / "data" / "extract" / "sim" / "test" / "circ" / "imu.parquet")
    write_table(gt, root / "data" / "extract" / "sim" / "test" / "circ" / "gt.parquet")
    write_table(icp, root / "data" / "refine" / "icp" / "sim" / "test" / "circ.parquet")
    r = _run(root, "stages/evaluate.py", "circ")
    assert r.returncode == 0, r.stderr
    m = json.loads((root / "data" / "eval" / "sim" / "test" / "circ" / "metrics.json").read_text())
    # edges cover 0-11.9 s; window [1, 11.9] s in two slots of 5.45 s, a 5 s span centred in each
    assert m["outage_source"] == "auto" and m["outage_spans_s"] == [[1.225, 5.0], [6.675, 5.0]]
    assert m["outage_rule"]["shrunk"] is False and m["outage_rule"]["spans"] == 2
    t0 = int(imu.t_ns.iloc[0])
    assert m["outage_spans_ns"] == [[t0 + 1_225_000_000, t0 + 6_225_000_000], [t0 + 6_675_000_000, t0 + 11_675_000_000]]
    ti, tj = icp.t_i_ns.to_numpy() - t0, icp.t_j_ns.to_numpy() - t0
    hit = ((tj >= 1_225_000_000) & (ti < 6_225_000_000)) | ((tj >= 6_675_000_000) & (ti < 11_675_000_000))
    for v in ("lidar_only", "baseline"):
        o = m["variants"][v]["outage"]
        assert o["icp_edges_withheld"] == int(hit.sum()), v
        assert np.isfinite(o["metrics"]["ape_in_outage_m"])
        assert np.isfinite(o["metrics"]["drift_in_outage_m"]) and o["metrics"]["drift_in_outage_m"] >= 0, v


def test_evaluate_and_report_params_validation():
    from pydantic import ValidationError
    from kiss_imu.config.evaluate import EvaluateParams, ReportParams
    with pytest.raises(ValidationError, match=r"expected strictly increasing horizons, got \[5.0, 1.0\]"):
        EvaluateParams(drift_horizons_s=[5.0, 1.0])
    from kiss_imu.config.sequence import SequenceParams
    seq = {"dataset": "d", "role": "test", "root": "r", "bag": "b", "lidar": {"topic": "/l"}, "imu": {"topic": "/i"}}
    with pytest.raises(ValidationError, match="spans starting at 1.0 s and 2.0 s overlap"):
        SequenceParams(**seq, outages=[{"start_s": 1.0, "duration_s": 2.0}, {"start_s": 2.0, "duration_s": 1.0}])
    # touching spans do not overlap; [] and absent are different (none / the rule)
    touching = SequenceParams(**seq, outages=[{"start_s": 1.0, "duration_s": 1.0}, {"start_s": 2.0, "duration_s": 1.0}])
    assert len(touching.outages) == 2
    assert SequenceParams(**seq, outages=[]).outages == [] and SequenceParams(**seq).outages is None
    with pytest.raises(ValidationError, match="greater than 0"):
        EvaluateParams(kappa_r=0.0)
    with pytest.raises(ValidationError, match="'fulll' is not one of"):
        ReportParams(ttest_pairs=[("gmm", "fulll")])
    with pytest.raises(ValidationError, match="extra"):
        EvaluateParams(rpe_intervall_s=0.2)
