"""Which training states teach the network best: train.label_anchor chain or pgo, on training data only.

    .venv/bin/python benchmarks/label_anchor.py      # after `dvc repro`

A self-supervised default may read the ground truth of training sequences at most (issue 15), so
this looks at every sequence with role `train` and ground truth, nothing else. The train stage's
own functions build the states of both anchors from the pipeline's labels and refined PGO nodes
(`pseudo_label_states`), and the supervised variant's states from the ground truth
(`ground_truth_states`). What the loss compares with the preintegrated IMU is, per segment of
train.segment_intervals consecutive intervals from state i to state j,

    dR = R_i^T R_j,  dv = R_i^T (v_j - v_i - g dt),  dp = R_i^T (p_j - p_i - v_i dt - g dt^2 / 2),

so each anchor's error is that of its deltas against the ground truth's, over the segments where
both are usable: RMS rotation [mrad], velocity [mm/s] and position [mm] errors. Writes
reports/label_anchor.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))


def segment_deltas(st, k: int, gravity: float):
    """(dR, dv, dp, usable) of every window of k consecutive intervals (state i of the first, j of the last)."""
    n = len(st) - k + 1
    a, b = np.arange(n), np.arange(n) + k - 1
    dt = (st.t_j_ns[b] - st.t_i_ns[a]) * 1e-9
    g = np.array([0.0, 0.0, -gravity])
    Rt = np.swapaxes(st.R_i[a], 1, 2)
    dR = Rt @ st.R_j[b]
    dv = np.einsum("nij,nj->ni", Rt, st.v_j[b] - st.v_i[a] - g * dt[:, None])
    dp = np.einsum("nij,nj->ni", Rt, st.p_j[b] - st.p_i[a] - st.v_i[a] * dt[:, None] - 0.5 * g * dt[:, None] ** 2)
    contiguous = st.t_j_ns[b] - st.t_i_ns[a] > 0
    usable = np.array([st.usable[i:i + k].all() for i in a]) & contiguous
    return dR, dv, dp, usable


def sequence_rows(params, seq: str) -> list[dict]:
    import layout
    from kiss_imu import lie
    from kiss_imu.io.artifacts import read_frame_checked
    from kiss_imu.train.dataset import GT_COLUMNS, NODE_COLUMNS, ground_truth_states, pseudo_label_states

    gt_file = layout.extract_dir(params, seq) / "gt.parquet"
    labels = pd.read_parquet(layout.labels_path(params, seq))
    nodes = read_frame_checked(layout.refined_pgo_path(params, seq), NODE_COLUMNS, what="PGO nodes").sort_values("t_ns")
    gt = read_frame_checked(gt_file, GT_COLUMNS, what="ground truth")
    truth = ground_truth_states(gt, labels["t_i_ns"].to_numpy(np.int64), labels["t_j_ns"].to_numpy(np.int64),
                                where=str(gt_file))
    k, g = params.train.segment_intervals, params.pgo.gravity
    tR, tv, tp, tu = segment_deltas(truth, k, g)
    rows = []
    for anchor in ("chain", "pgo"):
        st = pseudo_label_states(labels, nodes, where=seq, anchor=anchor)
        R, v, p, u = segment_deltas(st, k, g)
        ok = u & tu
        rot = np.linalg.norm(lie.so3_log(np.swapaxes(tR[ok], 1, 2) @ R[ok]), axis=1)
        rows.append({"sequence": seq, "anchor": anchor, "segments": int(ok.sum()), "intervals": k,
                     "rot_mrad": 1e3 * float(np.sqrt((rot ** 2).mean())),
                     "vel_mm_s": 1e3 * float(np.sqrt(((v[ok] - tv[ok]) ** 2).sum(1).mean())),
                     "pos_mm": 1e3 * float(np.sqrt(((p[ok] - tp[ok]) ** 2).sum(1).mean()))})
    return rows


def main() -> None:
    import layout
    from kiss_imu.config import load_params
    from kiss_imu.io.artifacts import write_text

    params = load_params(ROOT / "params.yaml")
    rows = []
    for seq, info in params.sequences.items():
        if info.role != "train":
            continue  # a default may not be chosen on a test sequence's ground truth
        if not (layout.extract_dir(params, seq) / "gt.parquet").exists() or not layout.labels_path(params, seq).exists():
            print(f"{seq}: no ground truth or labels (run dvc repro); skipped", file=sys.stderr)
            continue
        rows.extend(sequence_rows(params, seq))
    if not rows:
        raise SystemExit("no training sequence with labels and ground truth: run `dvc repro` first")
    df = pd.DataFrame(rows)
    md = ("# Label anchor: training states against the ground truth (training sequences only)\n\n"
          f"RMS error of each segment's deltas ({params.train.segment_intervals} intervals, labels.source "
          f"{params.labels.source}) against the ground truth's: what the loss compares with the IMU.\n\n"
          + df.to_markdown(index=False, floatfmt=".3f")
          + "\n\nReproduce: `.venv/bin/python benchmarks/label_anchor.py`\n")
    print(md)
    write_text(md, ROOT / "reports" / "label_anchor.md")
    write_text(df.to_csv(index=False), ROOT / "reports" / "label_anchor.csv")


if __name__ == "__main__":
    main()
