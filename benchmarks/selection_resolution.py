"""Can the symmetric overlap tell ICP's relative pose from PGO's? The ground-truth pose is scored too.

    .venv/bin/python benchmarks/selection_resolution.py [--edges 80] [--voxel V --distance D] [--z Z ...]
                                                        [--role train]

Run after `dvc repro`. For every sequence with pseudo-labels and ground truth, `--edges` evenly
spaced edges where both candidates exist are scored with the select stage's own function
(params.overlap unless overridden, candidate-deskewed scans). Columns (errors in cm):
- icp_closer: share of edges where ICP's translation is closer to the truth than PGO's;
- err_icp / err_pgo / err_label_z0 / err_label_z<Z>: mean translation error of each candidate and
  of the selected label under the paper's plain comparison and under the shipped margin rule;
- picks_closer_z0: share of edges where the plain comparison picks the closer candidate;
- truth_beats_icp / truth_beats_pgo: share of edges where the ground-truth pose scores higher
  than the candidate. About 0.5 means the candidate's error is invisible to the score.
- corr: correlation of the score lead (s_pgo - s_icp) with the error lead (err_icp - err_pgo).

Several `--z` give one err_label / pgo_share column pair each; `--role train` keeps the training
sequences only: a self-supervised default (labels.selection_z) may be chosen on their ground truth, never
on a test sequence's (docs/math.md, "Stage select").

A second table covers every valid label, no scoring: mean errors of ICP, PGO and the label,
and the PGO share overall, on the simulator's degenerate stretch (edges touching a truth sample
flagged `degenerate` in data/raw/<seq>/truth.parquet) and elsewhere.

Writes reports/selection_resolution.md and .csv (the sampled table) and
reports/selection_all_edges.csv.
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


def sequence_row(params, seq: str, n_edges: int, voxel: float, distance: float, zs: list[float]) -> dict | None:
    import layout
    from kiss_imu.io.scans import ScanReader, read_extrinsic
    from kiss_imu.labels.resolution import score_candidates, summarize_resolution

    ext, lab_path = layout.extract_dir(params, seq), layout.labels_path(params, seq)
    if not (ext / "gt.parquet").exists() or not lab_path.exists():
        return None
    labels, gt = pd.read_parquet(lab_path), pd.read_parquet(ext / "gt.parquet")
    cols = [f"{p}_{c}" for p in ("icp", "pgo") for c in ("x", "qw")]
    both = np.flatnonzero(np.isfinite(labels[cols].to_numpy()).all(axis=1)
                          & (labels["t_i_ns"] >= gt["t_ns"].iloc[0]).to_numpy()
                          & (labels["t_j_ns"] <= gt["t_ns"].iloc[-1]).to_numpy())
    if len(both) == 0:
        return {"sequence": seq, "role": params.sequences[seq].role, "edges": 0}
    pick = both[np.unique(np.linspace(0, len(both) - 1, min(n_edges, len(both))).round().astype(int))]
    df = score_candidates(ScanReader(ext), labels, gt, read_extrinsic(ext), pick, voxel, distance,
                          params.overlap.max_range, params.labels.deskew_overlap)
    s = summarize_resolution(df, zs[0])
    cm = {k: 100 * v for k, v in s.items() if k.startswith("mean_err")}
    row = {"sequence": seq, "role": params.sequences[seq].role, "edges": s["edges"],
           "icp_closer": s["icp_closer"], "err_icp": cm["mean_err_t_icp"], "err_pgo": cm["mean_err_t_pgo"],
           "err_label_z0": cm["mean_err_t_label_z0"], "picks_closer_z0": s["picks_closer_z0"]}
    for z in zs:
        sz = summarize_resolution(df, z)
        row[f"err_label_z{z:g}"] = 100 * sz[f"mean_err_t_label_z{z:g}"]
        row[f"pgo_share_z{z:g}"] = sz[f"pgo_share_z{z:g}"]
    return {**row, "truth_beats_icp": s["truth_beats_icp"], "truth_beats_pgo": s["truth_beats_pgo"],
            "corr": s["corr_score_lead_vs_error_lead"]}


def all_edges_row(params, seq: str) -> dict | None:
    import layout
    from kiss_imu.labels import edge_flags, label_errors, summarize_label_errors

    ext, lab_path = layout.extract_dir(params, seq), layout.labels_path(params, seq)
    if not (ext / "gt.parquet").exists() or not lab_path.exists():
        return None
    labels, gt = pd.read_parquet(lab_path), pd.read_parquet(ext / "gt.parquet")
    labels = labels[labels["valid"].astype(bool) & (labels["t_i_ns"] >= gt["t_ns"].iloc[0])
                    & (labels["t_j_ns"] <= gt["t_ns"].iloc[-1])]
    truth = layout.raw_dir(seq) / "truth.parquet"
    flags = (edge_flags(pd.read_parquet(truth), labels["t_i_ns"].to_numpy(), labels["t_j_ns"].to_numpy())
             if truth.exists() else None)
    m = summarize_label_errors(label_errors(labels, gt), flags)
    row = {"sequence": seq, "role": params.sequences[seq].role}
    for part in ("all", "degenerate", "nondegenerate"):
        if part not in m:
            continue
        d = m[part]
        row[f"{part}_edges"] = d["edges"]
        for name in ("icp", "pgo", "label"):
            row[f"{part}_err_{name}"] = 100 * d.get(f"mean_err_t_{name}", np.nan)
        row[f"{part}_pgo_share"] = d["pgo_fraction"]
    return row


def main() -> None:
    from kiss_imu.config import load_params
    from kiss_imu.io.artifacts import write_text

    params = load_params(ROOT / "params.yaml")
    ap = argparse.ArgumentParser()
    ap.add_argument("--edges", type=int, default=80, help="edges scored per sequence")
    ap.add_argument("--voxel", type=float, default=params.overlap.voxel_size, help="overlap voxel size [m]")
    ap.add_argument("--distance", type=float, default=params.overlap.distance, help="overlap distance [m]")
    ap.add_argument("--z", type=float, nargs="+", default=[params.labels.selection_z],
                    help="selection margins in standard errors (one column pair each)")
    ap.add_argument("--role", choices=["all", "train", "test"], default="all", help="sequences of this role only")
    args = ap.parse_args()
    seqs = [k for k, v in params.sequences.items() if args.role in ("all", v.role)]
    rows = []
    for seq in seqs:
        row = sequence_row(params, seq, args.edges, args.voxel, args.distance, args.z)
        if row is not None:
            rows.append(row)
            print(f"{seq}: {row['edges']} edges scored", file=sys.stderr, flush=True)
    if not rows:
        raise SystemExit("no sequence with pseudo-labels and ground truth: run `dvc repro` first")
    df = pd.DataFrame(rows)
    every = pd.DataFrame([r for seq in seqs if (r := all_edges_row(params, seq)) is not None])
    md = (f"# Selection resolution: overlap (voxel {args.voxel:g} m, distance {args.distance:g} m) of ICP, PGO "
          "and the ground-truth relative pose\n\nErrors are mean translation errors in cm over the scored "
          "edges; truth_beats_*: share of edges where the true pose outscores the candidate (0.5 = the "
          "candidate's error is invisible to the score).\n\n" + df.to_markdown(index=False, floatfmt=".2f")
          + "\n\nEvery valid label (mean translation errors in cm; degenerate = the simulator's flagged "
          "stretch):\n\n" + every.set_index("sequence").round(2).T.to_markdown()
          + f"\n\nReproduce: `.venv/bin/python benchmarks/selection_resolution.py --edges {args.edges} "
          f"--voxel {args.voxel:g} --distance {args.distance:g} --z {' '.join(f'{z:g}' for z in args.z)} "
          f"--role {args.role}`\n")
    print(md)
    write_text(md, ROOT / "reports" / "selection_resolution.md")
    write_text(df.to_csv(index=False), ROOT / "reports" / "selection_resolution.csv")
    write_text(every.to_csv(index=False), ROOT / "reports" / "selection_all_edges.csv")


if __name__ == "__main__":
    main()
