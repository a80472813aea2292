"""Per-edge pseudo-label error against ground truth (for evaluation and the report only:
the select stage itself never reads ground truth)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph.sequence import edges_to_poses
from kiss_imu.io.groundtruth import interpolate_poses

__all__ = ["interpolate_poses", "label_errors", "label_error_stats", "summarize_label_errors", "edge_flags",
           "ERROR_SOURCES"]

ERROR_SOURCES = ("icp", "pgo", "label")  # the two candidates and the label each edge took


def label_errors(labels_df: pd.DataFrame, gt: pd.DataFrame) -> pd.DataFrame:
    """Per edge: translation (m) and rotation (rad) error of the ICP, PGO and selected
    relative poses against the ground-truth relative pose (IMU frame j in frame i).

    The selected pose (`x..qw`) is required; the candidates (`icp_*`, `pgo_*`) are scored
    when the artifact has them."""
    ti = labels_df["t_i_ns"].to_numpy(np.int64)
    tj = labels_df["t_j_ns"].to_numpy(np.int64)
    Ti, Tj = interpolate_poses(gt, ti, "labels"), interpolate_poses(gt, tj, "labels")
    Tg = np.linalg.inv(Ti) @ Tj
    edge = labels_df["edge"].to_numpy() if "edge" in labels_df else np.arange(len(labels_df))
    out = {"edge": edge, "t_i_ns": ti, "t_j_ns": tj, "source": labels_df["source"].to_numpy()}
    for name, prefix in (("icp", "icp_"), ("pgo", "pgo_"), ("label", "")):
        if prefix and f"{prefix}qw" not in labels_df:
            continue
        T = edges_to_poses(labels_df, prefix)
        out[f"err_t_{name}"] = np.linalg.norm(T[:, :3, 3] - Tg[:, :3, 3], axis=1)
        dR = np.swapaxes(Tg[:, :3, :3], 1, 2) @ np.nan_to_num(T[:, :3, :3])
        ang = np.linalg.norm(lie.so3_log(dR), axis=1)
        out[f"err_r_{name}"] = np.where(np.isfinite(T).all(axis=(1, 2)), ang, np.nan)
    return pd.DataFrame(out)


def summarize_label_errors(errors: pd.DataFrame, degenerate: np.ndarray | None = None) -> dict:
    """Means over edges (NaN-skipping), PGO share; with per-edge ``degenerate`` flags the same on that stretch."""
    def block(df):
        d = {f"mean_{k}": float(np.nanmean(df[k])) if len(df) else float("nan")
             for k in df.columns if k.startswith("err_")}
        d["pgo_fraction"] = float((df["source"] == "pgo").mean()) if len(df) else float("nan")
        d["edges"] = int(len(df))
        return d
    out = {"all": block(errors)}
    if degenerate is not None:
        deg = np.asarray(degenerate, bool)
        out["degenerate"] = block(errors[deg])
        out["nondegenerate"] = block(errors[~deg])
    return out


def label_error_stats(errors: pd.DataFrame) -> dict:
    """Per source (icp, pgo, label): median and mean over the finite per-edge errors of
    ``label_errors``, translation in m (``err_t_<source>_median_m``...) and rotation in rad
    (``err_r_<source>_mean_rad``...), NaN where a source is absent; ``pgo_share`` of the labels; ``edges``."""
    out = {"edges": int(len(errors)),
           "pgo_share": float((errors["source"].astype(str) == "pgo").mean()) if len(errors) else float("nan")}
    for kind, unit in (("t", "m"), ("r", "rad")):
        for name in ERROR_SOURCES:
            col = f"err_{kind}_{name}"
            e = errors[col].to_numpy(np.float64) if col in errors else np.empty(0)
            e = e[np.isfinite(e)]
            for stat, fn in (("median", np.median), ("mean", np.mean)):
                out[f"{col}_{stat}_{unit}"] = float(fn(e)) if len(e) else float("nan")
    return out


def edge_flags(truth: pd.DataFrame, t_i_ns: np.ndarray, t_j_ns: np.ndarray, column: str = "degenerate") -> np.ndarray:
    """Per edge: True if any truth sample in [t_i, t_j] has ``column`` set (e.g. the simulator's
    `degenerate` flag in truth.parquet)."""
    if column not in truth.columns or "t_ns" not in truth.columns:
        raise InputError(f"truth table lacks 't_ns' or {column!r}; it has {list(truth.columns)}")
    t = truth["t_ns"].to_numpy(np.int64)
    flag = np.concatenate([[0], np.cumsum(truth[column].to_numpy(bool))])
    lo = np.searchsorted(t, np.asarray(t_i_ns), side="left")
    hi = np.searchsorted(t, np.asarray(t_j_ns), side="right")
    return flag[hi] - flag[lo] > 0
