"""stages/icp.py: extracted scans at the layout path -> edges at the layout path, deterministic."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

import layout
from kiss_imu.config import validate_params
from kiss_imu.errors import ParamsError
from kiss_imu.io.artifacts import atomic_dir, write_json
from kiss_imu.io.scans import ScanReader, ScanWriter
from kiss_imu.lidar.odometry import run_odometry
from kiss_imu.lidar.transforms import pose_to_matrix
from test_icp_scene import sequence

T_IL = pose_to_matrix(np.array([0.1, 0.0, 0.3, 0.0, 0.0, 0.0087265, 0.9999619]))


def test_stage_writes_deterministic_edges_at_the_layout_path(tmp_path, monkeypatch):
    import icp as stage  # stages/icp.py (conftest puts stages/ on sys.path)

    params = validate_params({
        "sequences": {"s1": {"dataset": "d", "role": "train", "root": str(tmp_path), "bag": "x.bag",
                             "lidar": {"topic": "/points"}, "imu": {"topic": "/imu"}}},
        "datasets": {"d": {}}, "dataset_names": ["d"]})
    monkeypatch.setattr(layout, "DATA", tmp_path / "data")
    monkeypatch.setattr(layout, "REPORTS", tmp_path / "reports")
    scans, t_end, _ = sequence("rich", n_scans=8, seed=3)
    t0 = 1_700_000_000_000_000_000
    with atomic_dir(layout.extract_dir(params, "s1")) as d:
        w = ScanWriter(d)
        for (xyz, dt), te in zip(scans, t_end):
            start = t0 + int(round((te - dt.max()) * 1e9))
            w.write(xyz.astype(np.float32), start + np.round(dt * 1e9).astype(np.int64), start)
        w.close()
        write_json({"T_imu_lidar": T_IL.ravel().tolist()}, d / "extract.json")

    stage.main(params, ["s1"])
    out = tmp_path / "data" / "icp" / "d" / "train" / "s1.parquet"
    assert layout.icp_path(params, "s1") == out
    first = out.read_bytes()
    edges = pq.read_table(out)
    reader = ScanReader(layout.extract_dir(params, "s1"))
    np.testing.assert_array_equal(edges.column("t_i_ns").to_numpy(), reader.index["t_end_ns"].to_numpy()[:-1])
    np.testing.assert_array_equal(edges.column("t_j_ns").to_numpy(), reader.index["t_end_ns"].to_numpy()[1:])
    assert "reg_time_s" not in edges.column_names  # timings live in the side summary
    # Same edges as the library on the same scans (the stage adds only paths).
    direct = run_odometry(iter(reader), reader.index["t_end_ns"].to_numpy(), T_IL, params.icp, params.overlap)
    assert direct.edges.equals(edges)
    summary = json.loads((tmp_path / "reports" / "icp" / "s1.json").read_text())
    assert summary["edges"] == 7 and summary["failed"] == 0 and summary["scans"] == 8
    stage.main(params, ["s1"])
    assert out.read_bytes() == first
    with pytest.raises(ParamsError, match=r"KEY, one of sequences \['s1'\]; got \['s2'\]"):
        stage.main(params, ["s2"])
