"""Can the overlap score tell the two candidates apart? (Evaluation only: reads ground truth.)

The selection (paper Sec. III-B) can only pick the more accurate of ICP and PGO if the
symmetric overlap ranks poses by their accuracy at the scale on which the two candidates
differ. This scores the ground-truth relative pose beside both candidates, with the select
stage's own ``score_edge``: if the truth does not outscore a candidate, no rule built on this
score can prefer the truth to it, and the candidate's error is invisible to the score.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from kiss_imu.errors import InputError
from kiss_imu.graph.sequence import edges_to_poses
from kiss_imu.labels.metrics import interpolate_poses
from kiss_imu.labels.selection import choose, score_margin
from kiss_imu.labels.sequence import EdgeScorer

__all__ = ["score_candidates", "summarize_resolution"]


def score_candidates(reader, labels: pd.DataFrame, gt: pd.DataFrame, T_imu_lidar: np.ndarray, edges: np.ndarray,
                     voxel_size: float, distance: float, max_range: float, deskew: bool) -> pd.DataFrame:
    """Per edge in ``edges`` (row positions of ``labels``, the select artifact): overlap of the ICP,
    PGO and ground-truth relative poses (s_*, n_* voxels) and the candidates' translation errors (m)."""
    edges = np.asarray(edges, np.int64)
    if len(edges) == 0:
        raise InputError("score_candidates: no edges to score")
    lab = labels.iloc[edges]
    ti, tj = lab["t_i_ns"].to_numpy(np.int64), lab["t_j_ns"].to_numpy(np.int64)
    score = EdgeScorer(reader, ti, tj, T_imu_lidar, voxel_size, distance, max_range, deskew)
    T = {"icp": edges_to_poses(lab, "icp_"), "pgo": edges_to_poses(lab, "pgo_"),
         "gt": np.linalg.inv(interpolate_poses(gt, ti, "edge starts")) @ interpolate_poses(gt, tj, "edge ends")}
    out = {"edge": lab["edge"].to_numpy(), "t_i_ns": ti, "t_j_ns": tj}
    for name in ("icp", "pgo"):
        out[f"err_t_{name}"] = np.linalg.norm(T[name][:, :3, 3] - T["gt"][:, :3, 3], axis=1)
    scored = score.score_all({name: (Tc, np.isfinite(Tc).all(axis=(1, 2))) for name, Tc in T.items()})
    for name, (s, n) in scored.items():
        out[f"s_{name}"], out[f"n_{name}"] = s, n
    return pd.DataFrame(out)


def summarize_resolution(df: pd.DataFrame, z: float) -> dict:
    """Over the edges where both candidates were scored: how often ICP is the closer one, how often
    the truth outscores each candidate, and the selected label's mean translation error with the
    plain comparison (z = 0) and with ICP needing a ``z``-standard-error lead (errors in m)."""
    ok = np.isfinite(df[["s_icp", "s_pgo", "s_gt", "err_t_icp", "err_t_pgo"]].to_numpy()).all(axis=1)
    d = df[ok]
    if d.empty:
        raise InputError("summarize_resolution: no edge has both candidates and the truth scored")
    ei, ep = d["err_t_icp"].to_numpy(), d["err_t_pgo"].to_numpy()
    si, sp, sg = d["s_icp"].to_numpy(), d["s_pgo"].to_numpy(), d["s_gt"].to_numpy()
    yes = np.ones(len(d), bool)

    def selected(zz):
        src = choose(si, sp, yes, yes, score_margin(si, d["n_icp"], sp, d["n_pgo"], zz))
        return src, np.where(src == "icp", ei, ep)

    src0, sel0 = selected(0.0)
    srcz, selz = selected(z)
    diff_s, diff_e = sp - si, ei - ep
    corr = float(np.corrcoef(diff_s, diff_e)[0, 1]) if diff_s.std() > 0 and diff_e.std() > 0 else float("nan")
    return {"edges": int(len(d)), "icp_closer": float(np.mean(ei < ep)),
            "mean_err_t_icp": float(ei.mean()), "mean_err_t_pgo": float(ep.mean()),
            "mean_err_t_label_z0": float(sel0.mean()), "pgo_share_z0": float(np.mean(src0 == "pgo")),
            "picks_closer_z0": float(np.mean((src0 == "icp") == (ei < ep))),
            f"mean_err_t_label_z{z:g}": float(selz.mean()), f"pgo_share_z{z:g}": float(np.mean(srcz == "pgo")),
            "truth_beats_icp": float(np.mean(sg > si)), "truth_beats_pgo": float(np.mean(sg > sp)),
            "corr_score_lead_vs_error_lead": corr}
