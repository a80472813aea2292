"""Does the pose graph's ICP model hold over seconds? The chained edges' error against its covariance.

    .venv/bin/python benchmarks/bench_chain_nees.py [--sequences A B ...] [--horizons 0.1 1 5]   # after `dvc repro`

Needs ground truth (the evaluate stage's inputs); nothing here feeds back into a default. For every
sequence with ground truth it solves the baseline variant's graph as the evaluate stage does (fixed
weights, the recording's IMU) and takes the ICP error model that graph was solved with: each edge's
scaled information, the scan errors and the persistent errors where the recording has them
(graph/chain_errors.py). Over windows of each horizon (every node a start, strided) it chains the
ICP edges the graphs keep and compares their relative pose with the truth's,

    E = Log((T_a^-1 T_b)_true^-1 (Z_a ... Z_b-1))    (node b's frame, [rot, trans])

under the covariance the model propagates along the chain: NEES per degree of freedom of the
translation and of the rotation, each under its marginal block. A consistent model reads near 1;
above 1 the graph believes the LiDAR alone better than it is over that horizon. Beside it the same
under the registration informations as the icp stage wrote them (each edge alone, white, unscaled:
what a graph without variance estimation, scan or persistent errors would believe), and the RMS of the
translation error, actual and predicted (sqrt of the trace of the covariance).

An outage span asks the graph exactly this: how far to trust the LiDAR over the seconds around it.

Writes reports/bench_chain_nees.md and .csv (docs/math.md, 'The chain over seconds').
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))

from bench_icp_drift import params_and_sequences, publish  # noqa: E402

HORIZONS_S = (0.1, 1.0, 5.0)
STARTS_PER_HORIZON = 5  # window starts per horizon length: overlapping windows, each start counted once


def window_errors(T_true: np.ndarray, Z: np.ndarray, model, H: int) -> list[dict]:
    """Per window of H edges (starts strided by H // STARTS_PER_HORIZON): the chain's error at its end and the
    model's covariance of it."""
    from kiss_imu import lie
    from kiss_imu.graph.chain_errors import relative_covariances

    out = []
    for a in range(0, len(Z) - H + 1, max(1, H // STARTS_PER_HORIZON)):
        C = relative_covariances(Z, model, a, a + H)[-1]
        chain = np.linalg.multi_dot(list(Z[a:a + H])) if H > 1 else Z[a]
        e = lie.se3_log(np.linalg.inv(np.linalg.inv(T_true[a]) @ T_true[a + H]) @ chain)
        out.append({"nees_rot": float(e[:3] @ np.linalg.solve(C[:3, :3], e[:3]) / 3),
                    "nees_trans": float(e[3:] @ np.linalg.solve(C[3:, 3:], e[3:]) / 3),
                    "err2_trans": float(e[3:] @ e[3:]), "var_trans": float(np.trace(C[3:, 3:]))})
    return out


def sequence_rows(params, seq: str, horizons_s) -> list[dict]:
    import _stage
    import evaluate as ev
    import layout

    from kiss_imu.eval.fusion import fuse
    from kiss_imu.eval.metrics import ground_truth_states
    from kiss_imu.eval.variants import solver_for, weights_for
    from kiss_imu.graph.chain_errors import IcpErrorModel
    from kiss_imu.graph.scan_errors import with_fallback
    from kiss_imu.imu import covered_span
    from kiss_imu.information import positive_definite

    metrics_file = layout.eval_dir(params, seq) / "metrics.json"
    t_imu, imu, edges, gt = ev.sequence_inputs(params, seq)
    if gt is None or not metrics_file.exists():
        return []
    noise, solver = _stage.imu_noise(params, seq), solver_for(params)
    r = fuse(t_imu, imu[:, :3], imu[:, 3:], edges, noise, weights_for("fixed", params), solver=solver,
             source=f"{seq} baseline")
    pipeline = json.loads(metrics_file.read_text())["variants"].get("baseline", {}).get("metrics", {})
    kept = edges.subset(covered_span(t_imu, edges.t_i_ns, edges.t_j_ns, seq))
    g = ground_truth_states(gt, kept.t_nodes)
    T_true = np.tile(np.eye(4), (len(kept) + 1, 1, 1))
    T_true[:, :3, :3], T_true[:, :3, 3] = g.R, g.p
    info = kept.info if kept.info is not None else np.full((len(kept), 6, 6), np.nan)
    raw = IcpErrorModel(with_fallback(info, positive_definite(info), solver.icp_fallback_sigma_rot,
                                      solver.icp_fallback_sigma_trans))
    drift = r.summary.get("drift") or {}
    dt = float(np.median(kept.t_j_ns - kept.t_i_ns)) * 1e-9
    rows = []
    for h in horizons_s:
        H = max(1, int(round(h / dt)))
        if H > len(kept):
            continue
        fitted, written = (pd.DataFrame(window_errors(T_true, kept.T, m, H)) for m in (r.icp_model, raw))
        rows.append({"sequence": seq, "role": params.sequences[seq].role, "horizon_s": H * dt, "windows": len(fitted),
                     "drift_states": bool(drift.get("states")), "nees_trans": fitted.nees_trans.mean(),
                     "nees_rot": fitted.nees_rot.mean(), "nees_trans_registration": written.nees_trans.mean(),
                     "nees_rot_registration": written.nees_rot.mean(),
                     "rms_trans_m": float(np.sqrt(fitted.err2_trans.mean())),
                     "predicted_rms_trans_m": float(np.sqrt(fitted.var_trans.mean())),
                     "baseline_ape_m": float(pipeline.get("ape_m", np.nan)),
                     "resolved_ape_m": _ape(gt, r, params.evaluate.max_time_diff_s)})
    return rows


def _ape(gt, r, max_diff_s: float) -> float:
    from scipy.spatial.transform import Rotation

    from kiss_imu.eval.metrics import Trajectory, ape_errors

    return ape_errors(gt, Trajectory(r.t_ns, r.p, Rotation.from_matrix(r.R).as_quat(), "baseline"), "origin",
                      max_diff_s).mean


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: all with ground truth)")
    ap.add_argument("--horizons", nargs="*", type=float, default=list(HORIZONS_S), help="window lengths, s")
    args = ap.parse_args()

    params, keys = params_and_sequences(args.sequences)
    rows = []
    for k in keys:
        print(f"{k} ...", file=sys.stderr, flush=True)
        rows += sequence_rows(params, k, args.horizons)
    if not rows:
        raise SystemExit("no sequence with ground truth and evaluate metrics: run `dvc repro` first")
    df = pd.DataFrame(rows)
    md = ("# The ICP chain over seconds: the pose graph's model of it against the truth\n\n"
          "NEES per degree of freedom of the chained ICP edges' relative pose over each horizon (mean over "
          "windows; translation and rotation under their marginal covariances). `nees_*`: under the ICP error "
          "model the baseline graph solved with (scaled edge information, scan errors, persistent errors where "
          "drift_states); `*_registration`: under the icp stage's registration informations alone. Near 1 is "
          "consistent, above 1 over-confident. rms / predicted_rms: the translation error and the model's "
          "sqrt(trace). resolved_ape_m re-solves the pipeline's baseline (baseline_ape_m).\n\n"
          + df.to_markdown(index=False, floatfmt=".3g"))
    publish("bench_chain_nees", md, df)


if __name__ == "__main__":
    main()
