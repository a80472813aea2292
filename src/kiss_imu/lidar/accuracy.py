"""Per-edge error of relative poses against ground truth (IMU frame), and its summary."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kiss_imu.io.groundtruth import interpolate_poses
from kiss_imu.lidar.transforms import invert, pose_to_matrix, rotation_angle

POSE = ["x", "y", "z", "qx", "qy", "qz", "qw"]


def edge_errors(edges_df: pd.DataFrame, gt: pd.DataFrame) -> pd.DataFrame:
    """Per edge: trans_err_m = |t(E)|, rot_err_rad = angle(R(E)), with E = T_gt_ij^-1 T_est_ij.

    `edges_df` has the icp artifact's columns (edge, t_i_ns, t_j_ns, x..qw, ok), `gt` the
    gt.parquet columns (t_ns, x..qw: IMU frame in world).
    """
    Ti = interpolate_poses(gt, edges_df["t_i_ns"].to_numpy(), "edges")
    Tj = interpolate_poses(gt, edges_df["t_j_ns"].to_numpy(), "edges")
    T_gt = invert(Ti) @ Tj
    T_est = pose_to_matrix(edges_df[POSE].to_numpy(np.float64))
    E = invert(T_gt) @ T_est
    out = pd.DataFrame({"edge": edges_df["edge"].to_numpy(), "t_i_ns": edges_df["t_i_ns"].to_numpy(),
                        "t_j_ns": edges_df["t_j_ns"].to_numpy(),
                        "trans_err_m": np.linalg.norm(E[:, :3, 3], axis=1),
                        "rot_err_rad": rotation_angle(E[:, :3, :3]),
                        "gt_trans_m": np.linalg.norm(T_gt[:, :3, 3], axis=1)})
    if "ok" in edges_df:
        out["ok"] = edges_df["ok"].to_numpy()
    return out


def summarise(errors: pd.DataFrame) -> dict:
    """Median and 95th percentile of both errors (SI units), with the edge count."""
    if len(errors) == 0:
        return {"n": 0}
    return {"n": int(len(errors)),
            "trans_median_m": float(np.median(errors["trans_err_m"])),
            "trans_p95_m": float(np.percentile(errors["trans_err_m"], 95)),
            "rot_median_rad": float(np.median(errors["rot_err_rad"])),
            "rot_p95_rad": float(np.percentile(errors["rot_err_rad"], 95))}
