"""How much of the gyro's error the deskewed ICP edges carry, and what it does to the graph's ICP model.

    .venv/bin/python benchmarks/bench_deskew_imprint.py [--sequences A B ...]   # after `dvc repro`

Needs ground truth (the evaluate stage's inputs, the extract stage's bias_truth.parquet); nothing
here feeds back into a default. Every sweep is deskewed with the IMU (icp stage: the gyro; refine:
the pgo trajectory), so its registration takes part of the gyro's rotation error over that sweep.
Per sequence and rotation axis, on the refined edges the graph uses:

- the ICP edge's rotation error `e_icp = Log(Z^T R_i^T R_j)` and the gyro's over the same edge,
  `d = Log(dR^T R_i^T R_j)` (preintegrated at the bias a bias state sees), their rms and correlation;
- beta: the imprint as a scan error, `n_k = beta d_k`, fitted by least squares of `e_icp` on
  `d_k - d_k-1` (an edge holds the difference of its two scans' errors); deskewing to one end of a
  sweep predicts about 1/2;
- hidden_ratio: `s_icp^2 / (s_icp^2 - 2 rho s_icp s_imu)`, by how much a variance estimate that sees
  ICP only through its difference from the gyro takes ICP's rotation as too precise;
- the one-edge rotation NEES of the chained edges under the baseline graph's ICP model
  (bench_chain_nees's measure), and the same graph on the edges with the imprint taken out using the
  truth's `d` (an oracle): NEES and baseline APE, as is and without the imprint.

Writes reports/bench_deskew_imprint.md and .csv (docs/math.md, "Why the variance estimation falls short").
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))

from bench_icp_drift import params_and_sequences, publish, rows_per_sequence  # noqa: E402

AXES = "xyz"


def rotation_errors(R_rel_est: np.ndarray, R_rel_true: np.ndarray) -> np.ndarray:
    """(E, 3) Log(R_est^T R_true) per edge: the right perturbation that takes the estimate to the truth."""
    from kiss_imu import lie

    return np.asarray(lie.so3_log(np.swapaxes(R_rel_est, 1, 2) @ R_rel_true))


def scan_differences(d: np.ndarray) -> np.ndarray:
    """(E, 3) d_k - d_k-1 over consecutive edges (d_-1 = 0: the first scan starts the map)."""
    return d - np.vstack([np.zeros((1, d.shape[1])), d[:-1]])


def imprint_fit(e_icp: np.ndarray, d: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(3,) beta per axis: least squares of e_icp on the scan differences of d, over the used edges."""
    x = scan_differences(d)[use]
    y = e_icp[use]
    return (x * y).sum(0) / (x * x).sum(0)


def hidden_ratio(s_icp: np.ndarray, s_imu: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """s_icp^2 / (s_icp^2 - 2 rho s_icp s_imu): the true ICP variance over the part the ICP-minus-gyro
    residual shows once the gyro's own variance is taken out of it (NaN where that part is not positive)."""
    shown = s_icp ** 2 - 2.0 * rho * s_icp * s_imu
    return np.where(shown > 0, s_icp ** 2 / np.where(shown > 0, shown, 1.0), np.nan)


def sequence_rows(params, seq: str) -> list[dict]:
    import _stage
    import evaluate as ev
    import layout

    from bench_chain_nees import window_errors
    from bench_icp_drift import _ape, _solve_and_chain
    from kiss_imu import lie
    from kiss_imu.eval.metrics import ground_truth_states
    from kiss_imu.imu import preintegrate_stream
    from kiss_imu.io.bias_truth import ACCEL_BIAS_COLUMNS, BIAS_TRUTH_FILE, GYRO_BIAS_COLUMNS

    bias_file = layout.extract_dir(params, seq) / BIAS_TRUTH_FILE
    t_imu, imu, edges, gt = ev.sequence_inputs(params, seq)
    if gt is None or not bias_file.exists():
        return []
    noise, max_diff = _stage.imu_noise(params, seq), params.evaluate.max_time_diff_s
    g = ground_truth_states(gt, edges.t_nodes)
    T_gt = np.tile(np.eye(4), (len(edges.t_nodes), 1, 1))
    T_gt[:, :3, :3], T_gt[:, :3, 3] = g.R, g.p
    R_true = np.swapaxes(g.R[:-1], 1, 2) @ g.R[1:]
    bias = pd.read_parquet(bias_file)
    tb = bias["t_ns"].to_numpy(np.int64)
    k = np.clip(np.searchsorted(tb, edges.t_nodes[:-1]), 0, len(tb) - 1)
    b = bias[GYRO_BIAS_COLUMNS + ACCEL_BIAS_COLUMNS].to_numpy(np.float64)[k]
    pre = preintegrate_stream(t_imu, imu[:, :3], imu[:, 3:], edges.t_nodes[:-1], edges.t_nodes[1:], bias=b,
                              integration=params.pgo.integration, jacobians=False)
    e_icp, d = rotation_errors(edges.T[:, :3, :3], R_true), rotation_errors(pre.dR, R_true)
    use = np.asarray(edges.in_graph, bool)
    s_icp, s_imu = np.sqrt((e_icp[use] ** 2).mean(0)), np.sqrt((d[use] ** 2).mean(0))
    rho = np.array([np.corrcoef(e_icp[use, i], d[use, i])[0, 1] for i in range(3)])
    beta = imprint_fit(e_icp, d, use)
    T_clean = edges.T.copy()  # Z Exp(beta (d_k - d_k-1)): the edge's rotation less its scans' imprint
    T_clean[:, :3, :3] = edges.T[:, :3, :3] @ np.asarray(lie.so3_exp(beta * scan_differences(d)))
    out = {}
    for name, E in (("as_is", edges), ("no_imprint", replace(edges, T=T_clean))):
        res, _ = _solve_and_chain(params, seq, t_imu, imu, E, noise)
        out[f"nees_rot_{name}"] = float(np.mean([w["nees_rot"] for w in window_errors(T_gt, E.T, res.icp_model, 1)]))
        out[f"baseline_ape_{name}_m"] = _ape(gt, res.t_ns, res.R, res.p, max_diff)
    ratio = hidden_ratio(s_icp, s_imu, rho)
    return [{"sequence": seq, "role": params.sequences[seq].role, "axis": a, "rms_icp_mrad": 1e3 * s_icp[i],
             "rms_gyro_mrad": 1e3 * s_imu[i], "corr": rho[i], "beta": beta[i], "hidden_ratio": ratio[i],
             "hidden_ratio_mean": float(np.nanmean(ratio)), **out} for i, a in enumerate(AXES)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: all with ground truth)")
    args = ap.parse_args()
    params, keys = params_and_sequences(args.sequences)
    df = rows_per_sequence(keys, lambda k: sequence_rows(params, k), "ground truth and bias_truth.parquet")
    md = ("# The gyro's imprint on the deskewed ICP edges\n\n"
          "Per rotation axis of the refined edges: rms of the ICP and gyro rotation errors against the truth, "
          "their correlation, beta (the imprint as a scan error n_k = beta d_k; about 1/2 when each sweep is "
          "deskewed to one end), hidden_ratio (how much more precise a variance estimate that sees ICP only "
          "through its difference from the gyro takes ICP's rotation than it is; hidden_ratio_mean over the axes), "
          "and per sequence the one-edge rotation NEES under the baseline graph's ICP model with its APE, on the "
          "edges as they are and with the imprint removed using the truth (an oracle).\n\n"
          + df.to_markdown(index=False, floatfmt=".3g"))
    publish("bench_deskew_imprint", md, df)


if __name__ == "__main__":
    main()
