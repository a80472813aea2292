"""Stage pgo@<seq>: ICP edges + raw IMU -> bias-aware pose-graph node states (docs/math.md).

With the raw IMU this is also the `baseline` variant's trajectory. Information comes from the
dataset's IMU noise model and each ICP edge's registration information. A side summary (cost,
iterations, trimmed edges, variance factors) goes under reports/pgo/ (untracked, like reports/timings/).
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

import layout
from kiss_imu.config import Params
from kiss_imu.graph.sequence import EDGE_COLUMNS, run_pgo
from kiss_imu.io.artifacts import read_frame_checked, write_json, write_table
from kiss_imu.io.scans import read_imu


def main(params: Params, argv: list[str]) -> None:
    key = _stage.one_key(argv, params.sequences, "sequences")
    imu = read_imu(layout.extract_dir(params, key))
    icp_path = layout.icp_path(params, key)
    edges = read_frame_checked(icp_path, EDGE_COLUMNS + ["overlap"], what="ICP edges", all_columns=True)
    out = run_pgo(imu, edges, params.pgo, _stage.imu_noise(params, key), source=str(icp_path))
    write_table(out.nodes, layout.pgo_path(params, key))
    write_json({"sequence": key, **out.summary}, layout.REPORTS / "pgo" / f"{key}.json")


if __name__ == "__main__":
    _stage.run(main)
