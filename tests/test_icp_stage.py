"""stages/icp.py: extracted scans at the layout path -> edges at the layout path, deterministic."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import layout
from kiss_imu.config import validate_params
from kiss_imu.errors import ParamsError
from kiss_imu.io.artifacts import atomic_dir, write_json, write_table
from kiss_imu.io.scans import ScanReader, ScanWriter, read_imu
from kiss_imu.lidar.imu_deskew import FALLBACK_REPAIR, first_pass_deskewer
from kiss_imu.lidar.odometry import run_odometry
from kiss_imu.lidar.transforms import pose_to_matrix
from test_icp_scene import sequence

T_IL = pose_to_matrix(np.array([0.1, 0.0, 0.3, 0.0, 0.0, 0.0087265, 0.9999619]))


def _extracted(tmp_path, monkeypatch):
    """Params and an extracted 8-scan sequence `s1` at the layout paths under tmp_path."""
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
        # A still IMU at 200 Hz over the scans but the last: the default imu deskew uses it, and the
        # last sweep falls back to constant velocity (counted).
        t_imu = np.arange(t0 - 10**8, t0 + int(round(t_end[-2] * 1e9)), 5 * 10**6, dtype=np.int64)
        write_table(pd.DataFrame({"t_ns": t_imu, "gx": 0.0, "gy": 0.0, "gz": 0.0, "ax": 0.0, "ay": 0.0,
                                  "az": 9.81}), d / "imu.parquet")
    return params


def test_stage_writes_deterministic_edges_at_the_layout_path(tmp_path, monkeypatch):
    import icp as stage  # stages/icp.py (conftest puts stages/ on sys.path)

    params = _extracted(tmp_path, monkeypatch)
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
    t_end_ns = reader.index["t_end_ns"].to_numpy()
    deskewer = first_pass_deskewer(params.icp, read_imu(layout.extract_dir(params, "s1")),
                                   reader.index["t_start_ns"].to_numpy(), t_end_ns, T_IL)
    assert params.icp.deskew == "imu" and deskewer is not None
    direct = run_odometry(iter(reader), t_end_ns, T_IL, params.icp, params.overlap, deskewer=deskewer)
    assert direct.edges.equals(edges)
    summary = json.loads((tmp_path / "reports" / "icp" / "s1.json").read_text())
    assert summary["edges"] == 7 and summary["failed"] == 0 and summary["scans"] == 8
    assert summary["deskew"] == "imu" and summary["repairs"] == {FALLBACK_REPAIR: 1}
    stage.main(params, ["s1"])
    assert out.read_bytes() == first
    with pytest.raises(ParamsError, match=r"KEY, one of sequences \['s1'\]; got \['s2'\]"):
        stage.main(params, ["s2"])


def test_refine_stage_reregisters_with_the_graph_and_passes_through_when_off(tmp_path, monkeypatch):
    import icp
    import pgo
    import refine

    from kiss_imu.graph.sequence import run_pgo
    from kiss_imu.io.scans import read_extrinsic
    from kiss_imu.lidar.imu_deskew import TrajectoryDeskew
    from kiss_imu.lidar.map_warmup import warmed_backend

    params = _extracted(tmp_path, monkeypatch)
    for st in (icp, pgo):
        st.main(params, ["s1"])
    refine.main(params, ["s1"])
    out_icp, out_pgo = layout.refined_icp_path(params, "s1"), layout.refined_pgo_path(params, "s1")
    assert out_icp == tmp_path / "data" / "refine" / "icp" / "d" / "train" / "s1.parquet"
    first = out_icp.read_bytes(), out_pgo.read_bytes()
    # The same as the library: every sweep deskewed with the pgo stage's graph, then the graph re-solved.
    d = layout.extract_dir(params, "s1")
    reader = ScanReader(d)
    t_end = reader.index["t_end_ns"].to_numpy()
    nodes = pq.read_table(layout.pgo_path(params, "s1")).to_pandas()
    deskewer = TrajectoryDeskew(read_imu(d), nodes, reader.index["t_start_ns"].to_numpy(), t_end, T_IL, 0.05)
    # ... on KISS-ICP's map warmed by the backward pass (lidar/map_warmup.py)
    backend, warm = warmed_backend(reader, t_end, deskewer, params.icp, params.refine.map_warmup_s)
    direct = run_odometry(iter(reader), t_end, read_extrinsic(d), params.icp, params.overlap, backend=backend,
                          deskewer=deskewer)
    assert direct.edges.equals(pq.read_table(out_icp))
    cold = run_odometry(iter(reader), t_end, read_extrinsic(d), params.icp, params.overlap, deskewer=deskewer)
    assert not cold.edges.equals(direct.edges)  # the warm map changes the registrations
    graph = run_pgo(read_imu(d), direct.edges.to_pandas(), params.pgo, stage_noise(params))
    assert graph.nodes.reset_index(drop=True).equals(pq.read_table(out_pgo).to_pandas())
    # Re-deskewing moved the edges (the IMU disagrees with the LiDAR's motion here, on purpose).
    before = pq.read_table(layout.icp_path(params, "s1")).to_pandas()
    assert not np.array_equal(before[["x", "y", "z"]].to_numpy(), direct.edges.to_pandas()[["x", "y", "z"]].to_numpy())
    summary = json.loads((tmp_path / "reports" / "refine" / "s1.json").read_text())
    # The graph trims the two edges past the IMU's end: no state for scans 6 and 7.
    assert summary["refined"] and summary["icp"]["repairs"] == {FALLBACK_REPAIR: 2}
    # 8 scans, 0.7 s: all run backwards, the first half kept; scans 6 and 7 have no graph state
    assert summary["map_warmup"] == warm and warm["backward_scans"] == 8 and warm["kept_scans"] == 4
    assert warm["repairs"] == {"warmup_sweeps_not_deskewed": 2}
    refine.main(params, ["s1"])
    assert (out_icp.read_bytes(), out_pgo.read_bytes()) == first
    cold_params = params.model_copy(update={"refine": params.refine.model_copy(update={"map_warmup_s": 0.0})})
    refine.main(cold_params, ["s1"])
    assert pq.read_table(out_icp).equals(cold.edges)
    assert json.loads((tmp_path / "reports" / "refine" / "s1.json").read_text())["map_warmup"] is None
    off = params.model_copy(update={"refine": params.refine.model_copy(update={"enabled": False})})
    refine.main(off, ["s1"])
    assert out_icp.read_bytes() == layout.icp_path(params, "s1").read_bytes()
    assert out_pgo.read_bytes() == layout.pgo_path(params, "s1").read_bytes()


def stage_noise(params):
    import _stage
    return _stage.imu_noise(params, "s1")
