"""Consistency of the icp edges' 6x6 information against ground truth: NEES per degree of freedom.

    python benchmarks/bench_icp_information.py

For every sequence of params.yaml with an icp artifact (data/icp/...) and ground truth
(data/extract/.../gt.parquet): the error of each ok edge with a finite information,

    eps = Log_SE3(T_est^-1 T_gt)   ([rot, trans], right perturbation: T_gt = T_est Exp(eps), IMU frame)

(flagged edges with an information are listed apart, for reference) and its normalised
estimation error squared under that information, per degree of freedom:
all six (eps^T I eps / 6), rotation and translation (each under its MARGINAL covariance, the 3x3
block of I^-1: eps_r^T (I^-1)_rr^-1 eps_r / 3), and the rotation split as the pose graph's variance
groups split it (pgo.icp_rotation_groups): yaw about the IMU axis closest to the vertical of the
ground truth's first pose, tilt about the other two. A consistent information reads near 1 (mean 1; the
median of chi2_k / k is 0.79 for k = 3 and 0.89 for k = 6); > 1 is over-confident. It reads the
model as the icp stage wrote it: nothing here is tuned. Also per sequence: the median residual
std (p2p_sigma) and inlier count, the median translation error and the median 1-sigma radius the
information gives it (sqrt of the trace of the translational covariance).

Writes reports/bench_icp_information.md and .csv (docs/icp.md, 'Information of an edge').
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))
REPORTS = ROOT / "reports"


def marginal_nees(eps: np.ndarray, cov: np.ndarray, rows) -> np.ndarray:
    """Per-edge NEES / dof of the rows `rows` of errors (E, 6) under their marginal covariance."""
    rows = np.asarray(rows)
    e, C = eps[:, rows], cov[:, rows][:, :, rows]
    return np.einsum("ei,ei->e", e, np.linalg.solve(C, e[..., None])[..., 0]) / len(rows)


def nees(eps: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-edge NEES / dof (rotation 3, translation 3, all 6) of errors (E, 6) under informations (E, 6, 6)."""
    cov = np.linalg.inv(info)
    n_all = np.einsum("ei,eij,ej->e", eps, info, eps) / 6
    return marginal_nees(eps, cov, range(3)), marginal_nees(eps, cov, range(3, 6)), n_all


def edge_eps(edges: pd.DataFrame, gt: pd.DataFrame) -> np.ndarray:
    """(E, 6) Log_SE3(T_est^-1 T_gt) of the edges ([rot, trans], IMU frame)."""
    from kiss_imu import lie
    from kiss_imu.io.groundtruth import interpolate_poses
    from kiss_imu.lidar.accuracy import POSE
    from kiss_imu.lidar.transforms import invert, pose_to_matrix

    Ti = interpolate_poses(gt, edges["t_i_ns"].to_numpy(), "edges")
    Tj = interpolate_poses(gt, edges["t_j_ns"].to_numpy(), "edges")
    T_gt = invert(Ti) @ Tj
    T_est = pose_to_matrix(edges[POSE].to_numpy(np.float64))
    return np.asarray(lie.se3_log(invert(T_est) @ T_gt))


def main() -> None:
    import layout
    from kiss_imu.config import load_params
    from kiss_imu.graph.variance import icp_groups
    from kiss_imu.io.artifacts import read_frame_checked, write_text
    from kiss_imu.lie import quat_to_matrix
    from kiss_imu.lidar.accuracy import POSE
    from kiss_imu.lidar.information import INFO_COLUMNS, INLIERS_COLUMN, SIGMA_COLUMN, information_from_table

    params = load_params(ROOT / "params.yaml")
    rows = []
    for key in params.sequences:
        icp_path, gt_path = layout.icp_path(params, key), layout.extract_dir(params, key) / "gt.parquet"
        if not icp_path.exists() or not gt_path.exists():
            continue
        edges = read_frame_checked(icp_path, ["edge", "t_i_ns", "t_j_ns", *POSE, "ok", *INFO_COLUMNS,
                                              SIGMA_COLUMN, INLIERS_COLUMN], what="ICP edges")
        gt = read_frame_checked(gt_path, ["t_ns", *POSE], what="ground truth")
        info = information_from_table(edges)
        finite = np.isfinite(info).all(axis=(1, 2))
        ok = edges["ok"].to_numpy()
        # ok edges (what the pose graph uses); flagged edges with an information apart, for reference
        for subset, use in (("ok", ok & finite), ("flagged", ~ok & finite)):
            if not use.any():
                continue
            eps = edge_eps(edges[use], gt)
            n_rot, n_trans, n_all = nees(eps, info[use])
            groups = dict(icp_groups("tilt_yaw", quat_to_matrix(gt[POSE[3:]].to_numpy(np.float64)[0])))
            cov = np.linalg.inv(info[use])
            n_tilt, n_yaw = (marginal_nees(eps, cov, groups[g]) for g in ("tilt", "yaw"))
            rows.append({"sequence": key, "edges": subset, "n": int(use.sum()),
                         "no_info": int(((ok if subset == "ok" else ~ok) & ~finite).sum()),
                         "rot_median": np.median(n_rot), "rot_mean": np.mean(n_rot),
                         "tilt_mean": np.mean(n_tilt), "yaw_mean": np.mean(n_yaw),
                         "trans_median": np.median(n_trans), "trans_mean": np.mean(n_trans),
                         "all_median": np.median(n_all), "all_mean": np.mean(n_all),
                         "p2p_sigma_median_cm": 100 * np.median(edges[SIGMA_COLUMN][use]),
                         "inliers_median": float(np.median(edges[INLIERS_COLUMN][use])),
                         "trans_err_median_cm": 100 * np.median(np.linalg.norm(eps[:, 3:], axis=1)),
                         "trans_std_median_cm": 100 * np.median(np.sqrt(np.trace(
                             np.linalg.inv(info[use])[:, 3:, 3:], axis1=1, axis2=2)))})
    if not rows:
        raise SystemExit("no sequence has both data/icp/... (with information columns) and a gt.parquet: "
                         "run `dvc repro icp` first")
    df = pd.DataFrame(rows)
    title = (f"NEES per dof of the ICP edges' information (ok edges, backend {params.icp.backend}, "
             f"floor {params.icp.information_sigma_floor} m; consistent: mean 1, median 0.79 (3 dof) / 0.89 (6 dof))")
    md = f"# {title}\n\n" + df.to_markdown(index=False, floatfmt=".4g") + "\n"
    print(md)
    write_text(md, REPORTS / "bench_icp_information.md")
    write_text(df.to_csv(index=False), REPORTS / "bench_icp_information.csv")


if __name__ == "__main__":
    main()
