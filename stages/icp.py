"""Stage icp@<seq>: extracted scans -> one LiDAR odometry edge per consecutive scan pair (docs/icp.md).

Writes the edges (deterministic: no timings inside) and a side summary with failure and repair
counts and registration times under reports/icp/ (untracked, like reports/timings/).
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

from tqdm import tqdm

import layout
from kiss_imu.config import Params
from kiss_imu.io.artifacts import write_json, write_table
from kiss_imu.io.scans import ScanReader, read_extrinsic, read_imu
from kiss_imu.lidar.imu_deskew import first_pass_deskewer
from kiss_imu.lidar.odometry import run_odometry


def main(params: Params, argv: list[str]) -> None:
    key = _stage.one_key(argv, params.sequences, "sequences")
    extract_dir = layout.extract_dir(params, key)
    reader = ScanReader(extract_dir)
    T_imu_lidar = read_extrinsic(extract_dir)
    # Edge times: the last point of each scan, the time KISS-ICP's deskewed pose refers to.
    t_ns = reader.index["t_end_ns"].to_numpy()
    deskewer = first_pass_deskewer(params.icp, read_imu(extract_dir), reader.index["t_start_ns"].to_numpy(), t_ns,
                                   T_imu_lidar, source=str(extract_dir / "imu.parquet"))
    scans = tqdm(reader, total=reader.n, desc=f"icp {key}", unit="scan", mininterval=2.0)
    result = run_odometry(scans, t_ns, T_imu_lidar, params.icp, params.overlap, source=str(extract_dir),
                          deskewer=deskewer)
    write_table(result.edges, layout.icp_path(params, key))
    write_json({"sequence": key, "backend": params.icp.backend, "deskew": params.icp.deskew, "scans": reader.n,
                **result.summary()}, layout.REPORTS / "icp" / f"{key}.json")


if __name__ == "__main__":
    _stage.run(main)
