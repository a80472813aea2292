"""Stage refine@<seq>: every sweep deskewed again with the pgo stage's trajectory, registered
again, and the graph re-solved on the refined edges (docs/icp.md, "Refinement pass").

select, train and evaluate read this stage's edges and nodes. With refine.enabled off it copies the
icp and pgo stages' artifacts unchanged, so the graph downstream stays one shape. A side summary
(registration and graph) goes under reports/refine/ (untracked).
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

from tqdm import tqdm

import layout
from kiss_imu.config import Params
from kiss_imu.graph.sequence import NODE_COLUMNS, run_pgo
from kiss_imu.io.artifacts import copy_file, read_frame_checked, write_json, write_table
from kiss_imu.io.scans import ScanReader, read_extrinsic, read_imu
from kiss_imu.lidar.imu_deskew import TrajectoryDeskew
from kiss_imu.lidar.map_warmup import warmed_backend
from kiss_imu.lidar.odometry import run_odometry


def registration(params: Params, key: str, nodes=None, warmup_s: float | None = None, progress: bool = False,
                 imu=None):
    """(odometry result, map warm-up summary or None) of the refinement's registration of `key`: every
    sweep deskewed with the pgo stage's graph (or with `nodes`, the same columns) and the recording's
    IMU (`imu` where the caller has read it), KISS-ICP's first map warmed over `warmup_s`
    (refine.map_warmup_s where None). benchmarks/ re-run it this way."""
    extract_dir, pgo_in = layout.extract_dir(params, key), layout.pgo_path(params, key)
    reader = ScanReader(extract_dir)
    T_imu_lidar = read_extrinsic(extract_dir)
    if nodes is None:
        nodes = read_frame_checked(pgo_in, NODE_COLUMNS, what="PGO nodes")
    t_ns = reader.index["t_end_ns"].to_numpy()
    imu = read_imu(extract_dir) if imu is None else imu
    deskewer = TrajectoryDeskew(imu, nodes, reader.index["t_start_ns"].to_numpy(), t_ns, T_imu_lidar,
                                params.icp.imu_max_gap, gravity=params.pgo.gravity, source=str(pgo_in))
    backend, warmup = warmed_backend(reader, t_ns, deskewer, params.icp,
                                     params.refine.map_warmup_s if warmup_s is None else warmup_s,
                                     source=str(extract_dir))
    scans = tqdm(reader, total=reader.n, desc=f"refine {key}", unit="scan", mininterval=2.0) if progress else reader
    result = run_odometry(scans, t_ns, T_imu_lidar, params.icp, params.overlap, backend=backend,
                          source=str(extract_dir), deskewer=deskewer)
    return result, warmup


def main(params: Params, argv: list[str]) -> None:
    key = _stage.one_key(argv, params.sequences, "sequences")
    icp_in, pgo_in = layout.icp_path(params, key), layout.pgo_path(params, key)
    icp_out, pgo_out = layout.refined_icp_path(params, key), layout.refined_pgo_path(params, key)
    summary_path = layout.REPORTS / "refine" / f"{key}.json"
    if not params.refine.enabled:
        copy_file(icp_in, icp_out)
        copy_file(pgo_in, pgo_out)
        write_json({"sequence": key, "refined": False}, summary_path)
        return
    imu = read_imu(layout.extract_dir(params, key))
    result, warmup = registration(params, key, progress=True, imu=imu)
    out = run_pgo(imu, result.edges.to_pandas(), params.pgo, _stage.imu_noise(params, key),
                  source=f"{icp_out} (refined)")
    write_table(result.edges, icp_out)
    write_table(out.nodes, pgo_out)
    write_json({"sequence": key, "refined": True, "icp": result.summary(), "map_warmup": warmup,
                "pgo": out.summary}, summary_path)


if __name__ == "__main__":
    _stage.run(main)
