"""README's "your own recording" walkthrough on a simulated bag of each format (ROS1, sqlite3, MCAP).

Each case runs what a user types in a scratch copy of the project: `kiss-imu inspect BAG` and `kiss-imu add
BAG ...` (in-process, through the same typer app), then the extraction of the entry add wrote, and checks (a) inspect reports the layout the simulator
wrote, (b) add appended an entry and left every other line of params.yaml as it was, (c) the entry
extracts the bag correctly, (d) the stage graph after add differs from the one before only in the new
sequence's stages and the dataset-level stages they feed: that set is what `dvc repro` reruns (DVC
reruns a stage whose command, params values or dependencies changed). A full `dvc repro` of a walkthrough,
which also shows DVC skipping everything else, is in test_pipeline_e2e.py (it needs a run graph to skip).
"""

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from typer.testing import CliRunner

from scratch import ROOT, copy_project
from simconf import sim_params
from kiss_imu.cli import app
from kiss_imu.config import load_params
from kiss_imu.io.extract import extract_sequence
from kiss_imu.sim.simulate import write_sequence
PER_SEQUENCE = ("extract", "icp", "pgo", "refine", "select", "evaluate")


def stage_signatures(project):
    """name -> (cmd, deps, outs, params values): what decides whether DVC reruns a stage."""
    from dvc.dependency.param import ParamsDependency
    from dvc.repo import Repo
    values = yaml.safe_load((project / "params.yaml").read_text())
    out = {}
    with Repo(str(project)) as repo:
        for st in repo.index.stages:
            params = {k: _dotted(values, k) for d in st.deps if isinstance(d, ParamsDependency) for k in d.params}
            deps = sorted(str(d.def_path) for d in st.deps if not isinstance(d, ParamsDependency))
            outs = sorted(str(o.def_path) for o in st.outs)
            out[st.name] = (st.cmd, deps, outs, json.dumps(params, sort_keys=True, default=str))
    return out


def _dotted(values: dict, key: str):
    for part in key.split("."):
        values = values[part]
    return values


def _overlap(a: str, b: str) -> bool:
    return a == b or a.startswith(b.rstrip("/") + "/") or b.startswith(a.rstrip("/") + "/")


def rerun_set(before: dict, after: dict) -> set:
    """Stages new or changed, plus every stage depending on what they write, transitively."""
    todo = {n for n, sig in after.items() if before.get(n) != sig}
    grown = True
    while grown:
        produced = [o for n in todo for o in after[n][2]]
        more = {n for n, sig in after.items() if n not in todo
                and any(_overlap(d, o) for d in sig[1] for o in produced)}
        grown = bool(more)
        todo |= more
    return todo


CASES = {  # format: (LiDAR layout, dataset (existing in params.yaml or new), role)
    "ros1": ("velodyne", "wheeled", "test"),
    "sqlite3": ("velodyne", "wheeled", "train"),
    "mcap": ("ouster", "own_legged", "train"),
}


def kiss(args, cwd, code=0):
    """`kiss-imu ARGS` run in `cwd`; asserts the exit code, returns the result (output: stdout + stderr)."""
    import os
    old = os.getcwd()
    os.chdir(cwd)
    try:
        res = CliRunner().invoke(app, [str(a) for a in args])
    finally:
        os.chdir(old)
    assert res.exit_code == code, (res.exit_code, res.output, res.exception)
    return res


@pytest.mark.parametrize("fmt", sorted(CASES))
def test_inspect_add_extract(tmp_path, fmt):
    layout, dataset, role = CASES[fmt]
    project = copy_project(tmp_path)
    key = f"own_{fmt}"
    rec_dir = project / "data" / "recordings" / key
    rec_dir.mkdir(parents=True)
    sim = sim_params(fmt, layout)
    meta = write_sequence(sim, "s", rec_dir)
    bag = rec_dir / ("recording.bag" if fmt == "ros1" else "recording")

    text = kiss(["inspect", bag], project).output
    assert ("stamp: end" if layout == "velodyne" else "stamp: start") in text, text
    assert ("organised 8 x 64" if layout == "ouster" else "unorganised (height 1)") in text
    assert "-> unit m/s^2" in text
    T = sim.platforms["p"].T_imu_lidar
    assert "T_imu_lidar (imu_link -> velodyne) = " + " ".join(f"{v:.9g}" for v in T) in text
    assert f"bag: {bag.name}" in text and "from_tf_static: true" in text

    before_text = (project / "params.yaml").read_text()
    before = stage_signatures(project)
    extra = ["--imu-noise-like", "diter", "--platform", "legged"] if dataset == "own_legged" else []
    out = kiss(["add", bag, "--dataset", dataset, "--role", role, "--key", key,
                "--gt", rec_dir / "gt.tum", *extra], project).output
    assert f"added sequences.{key}" in out
    after_text = (project / "params.yaml").read_text()
    # Every line the user had is still there, in order (dataset_names grows by the new name).
    old = [ln for ln in before_text.splitlines() if not ln.startswith("dataset_names")]
    it = iter(after_text.splitlines())
    assert all(any(ln == new for new in it) for ln in old), "add changed an existing line"
    params = yaml.safe_load(after_text)
    entry = params["sequences"][key]
    assert entry["root"] == f"data/recordings/{key}" and entry["role"] == role
    assert entry["lidar"]["stamp"] == ("end" if layout == "velodyne" else "start")
    assert entry["ground_truth"] == {"format": "tum", "path": "gt.tum", "frame": "imu"}

    expected = {f"{s}@{key}" for s in PER_SEQUENCE} | {"report", f"motion@{dataset}"}
    if role == "train":  # a new training sequence refits the dataset's GMM, its models, its evaluations
        expected |= {f"gmm@{dataset}"} | {f"train@{dataset}-{v}" for v in params["trained_variants"]}
        expected |= {f"evaluate@{k}" for k, s in params["sequences"].items() if s["dataset"] == dataset}
    assert rerun_set(before, stage_signatures(project)) == expected

    seq = load_params(project / "params.yaml").sequences[key]
    summary = extract_sequence(project / seq.root / seq.bag, seq, tmp_path / "extract", project / seq.root, key)
    assert summary["lidar"]["scans_kept"] == meta["counts"]["sweeps"] == 35
    assert summary["extrinsic_source"] == "tf_static"
    np.testing.assert_allclose(np.reshape(summary["T_imu_lidar"], (4, 4))[:3, 3], T[:3], atol=1e-9)
    assert summary["ground_truth"]["poses"] == 701 and summary["warnings"] == []
    # the simulator wrote truth.parquet and sim.json into the root: extract copies the biases a bias state
    # sees, one row per true IMU sample (real recordings have neither file; test_report covers that)
    copied = pd.read_parquet(tmp_path / "extract" / "bias_truth.parquet")
    assert summary["bias_truth"] == {"samples": len(copied)} == {"samples": len(pd.read_parquet(rec_dir / "truth.parquet"))}


def test_add_refuses_an_ambiguous_bag_naming_the_flag(tmp_path):
    """Two PointCloud2 topics: add refuses, names --lidar-topic and lists both; params.yaml is untouched."""
    from bagfactory import cloud_msg, make_sweep, simple_recording, typestore
    ts = typestore("mcap")
    second = cloud_msg(ts, make_sweep(np.random.default_rng(1), 1_700_000_000_123_456_789), "velodyne")
    extra = [("/points_rear", "sensor_msgs/msg/PointCloud2", 1_700_000_000_200_000_000, lambda _ts: second)]
    rec = simple_recording(tmp_path, "mcap", extra=extra)
    project = tmp_path / "proj"
    project.mkdir()
    params = project / "params.yaml"
    params.write_text((ROOT / "params.yaml").read_text())
    res = kiss(["add", rec.path, "--dataset", "wheeled", "--role", "test", "--extrinsic", "0", "0", "0",
                "0", "0", "0", "1", "--params", params], project, code=2)
    assert "--lidar-topic" in res.output and "'/points'" in res.output and "'/points_rear'" in res.output
    assert params.read_text() == (ROOT / "params.yaml").read_text()
    ok = kiss(["add", rec.path, "--dataset", "wheeled", "--role", "test", "--extrinsic", "0", "0", "0",
               "0", "0", "0", "1", "--lidar-topic", "/points_rear", "--params", params], project)
    assert "lidar /points_rear" in ok.output
    assert yaml.safe_load(params.read_text())["sequences"]["rec"]["lidar"]["topic"] == "/points_rear"
