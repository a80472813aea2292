"""KISS-ICP's first local map, cold and warmed by the backward pass, against the simulator's truth.

    .venv/bin/python benchmarks/bench_map_warmup.py [--sequences A B ...] [--warmup 15] [--block 5]

After `dvc repro` (it reads the extracted scans, the ground truth and the pgo stage's graph, the
refinement's deskewing). Per sequence, the refinement's registration is run twice, as
stages/refine.py runs it: on an empty map (`refine.map_warmup_s: 0`) and on the map warmed by a
backward pass (`--warmup`, default params.yaml's). Printed and written to reports/bench_map_warmup.md
and .csv: per block of `--block` seconds the rms translation (mm) and rotation (mrad) error of the
edges against the truth, and the LiDAR-only chain's APE (m, first pose aligned) of each run. Nothing
here feeds back into a default (docs/icp.md, "Map warm-up").
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))

from bench_icp_drift import params_and_sequences, publish, rows_per_sequence  # noqa: E402


def _registration(params, seq: str, warmup_s: float, nodes: pd.DataFrame | None = None) -> pd.DataFrame:
    """The refinement's edges as stages/refine.py registers them (its `registration`), deskewed with
    the pgo stage's graph, or with `nodes` (the same columns) where given."""
    import refine

    return refine.registration(params, seq, nodes, warmup_s)[0].edges.to_pandas()


def sequence_rows(params, seq: str, warmup_s: float, block_s: float) -> list[dict]:
    import layout
    from scipy.spatial.transform import Rotation

    from kiss_imu.eval.lidar_only import chain_poses
    from kiss_imu.eval.metrics import Trajectory, ape_errors
    from kiss_imu.graph.sequence import Edges
    from kiss_imu.lidar.accuracy import edge_errors

    gt_file = layout.extract_dir(params, seq) / "gt.parquet"
    if not gt_file.exists():
        return []
    gt = pd.read_parquet(gt_file)
    truth = Trajectory(gt["t_ns"].to_numpy(np.int64), gt[["x", "y", "z"]].to_numpy(), gt[["qx", "qy", "qz", "qw"]].to_numpy(),
                       str(gt_file))
    rows = []
    for mode, w in (("cold", 0.0), ("warm", warmup_s)):
        edges = _registration(params, seq, w)
        err = edge_errors(edges, gt)
        t = (err["t_i_ns"].to_numpy() - int(edges["t_i_ns"].iloc[0])) * 1e-9
        ok = edges["ok"].to_numpy(bool)
        e = Edges.from_table(edges)
        P = chain_poses(e.T)
        chain = Trajectory(e.t_nodes, P[:, :3, 3], Rotation.from_matrix(P[:, :3, :3]).as_quat(), "chain")
        row = {"sequence": seq, "map": mode, "warmup_s": w,
               "lidar_only_ape_m": ape_errors(truth, chain, "origin", params.evaluate.max_time_diff_s).mean}
        for b in np.arange(0.0, t.max(), block_s):
            m = (t >= b) & (t < b + block_s) & ok
            if m.any():
                row[f"{b:g}-{b + block_s:g}s mm/mrad"] = (
                    f"{np.sqrt(np.mean(err['trans_err_m'].to_numpy()[m] ** 2)) * 1e3:.0f} / "
                    f"{np.sqrt(np.mean(err['rot_err_rad'].to_numpy()[m] ** 2)) * 1e3:.1f}")
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: all with ground truth)")
    ap.add_argument("--warmup", type=float, default=None, help="map warm-up, s (default: refine.map_warmup_s)")
    ap.add_argument("--block", type=float, default=5.0, help="length of the error blocks, s")
    args = ap.parse_args()

    params, keys = params_and_sequences(args.sequences)
    warmup = params.refine.map_warmup_s if args.warmup is None else args.warmup
    if warmup <= 0:
        raise SystemExit(f"--warmup {warmup}: expected a positive warm-up to compare with the cold map")
    df = rows_per_sequence(keys, lambda k: sequence_rows(params, k, warmup, args.block), "ground truth")
    md = ("# KISS-ICP's first map: cold against warmed by the backward pass\n\n"
          "The refinement's registration (deskewed with the pgo stage's graph) on an empty first map and on the "
          f"map a backward pass over the first {2 * warmup:g} s builds (its scans of the first {warmup:g} s). Per "
          f"{args.block:g} s block: rms translation / rotation error of the edges against the truth; "
          "lidar_only_ape_m: the edges chained (docs/icp.md, 'Map warm-up').\n\n"
          + df.to_markdown(index=False, floatfmt=".4g"))
    publish("bench_map_warmup", md, df)


if __name__ == "__main__":
    main()
