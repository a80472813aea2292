"""Stage select@<seq>: per edge, ICP or PGO relative pose -> pseudo-labels: by symmetric overlap
(labels.source: select) or one source on every edge (pgo, icp).

Reads no ground truth. A side summary goes under reports/select/ (untracked).
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

from tqdm import tqdm

import layout
from kiss_imu.config import Params
from kiss_imu.graph.sequence import EDGE_COLUMNS, NODE_COLUMNS
from kiss_imu.io.artifacts import read_frame_checked, write_json, write_table
from kiss_imu.io.scans import ScanReader, read_extrinsic
from kiss_imu.labels.sequence import select_sequence


def main(params: Params, argv: list[str]) -> None:
    key = _stage.one_key(argv, params.sequences, "sequences")
    extract_dir = layout.extract_dir(params, key)
    reader = ScanReader(extract_dir)
    edges = read_frame_checked(layout.refined_icp_path(params, key), EDGE_COLUMNS, what="ICP edges")
    nodes = read_frame_checked(layout.refined_pgo_path(params, key), NODE_COLUMNS, what="PGO nodes")
    ov = params.overlap
    labels, summary = select_sequence(
        reader, edges, nodes, read_extrinsic(extract_dir), ov.voxel_size, ov.distance, ov.max_range,
        params.labels.deskew_overlap, params.labels.selection_z,
        progress=lambda it, **kw: tqdm(it, mininterval=2.0, **{**kw, "desc": f"select {key}"}),
        source=params.labels.source)
    write_table(labels, layout.labels_path(params, key))
    write_json({"sequence": key, **summary}, layout.REPORTS / "select" / f"{key}.json")


if __name__ == "__main__":
    _stage.run(main)
