"""Which half of eq. 11 helps or hurts: fixed vs adaptive ICP and IMU information, one network.

    .venv/bin/python benchmarks/weights_ablation.py [--network gmm]   # after `dvc repro`

For every sequence with ground truth in the pipeline's data/ and the dataset's trained
network: APE (first pose aligned, as the report) of the whole-sequence PGO with each of the
four combinations of ICP information (fixed w1 | overlap * kappa) and IMU information
(fixed w2..w4 | tau * inverse propagated covariance); (adaptive, adaptive) is the `full`
variant, (fixed, fixed) the `gmm` variant when --network gmm. Then the calibration of the
learned covariance at the ground-truth states: mean NEES per dof of each block (1 = calibrated,
< 1 = the network predicts more noise than there is), the residuals' autocorrelation at lags
of 1, 5 and 20 intervals (0.1, 0.5, 2 s: per-interval information assumes 0), and the
largest |mean| / standard error over the axes (> 3: a bias left in the corrected IMU).
Where the evaluate stage has LiDAR outage spans (sequences.<seq>.outages / evaluate.auto_outages), each graph is
solved again with those spans' ICP edges withheld, and its APE inside the spans is a second table;
the `baseline` row (raw IMU, fixed information) is the reference of both.
Writes reports/weights_ablation.md and .csv.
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

BLOCKS = (("rot", slice(0, 3)), ("vel", slice(3, 6)), ("pos", slice(6, 9)))


def calibration(pre, states, edges, gravity: float, skip: int = 20) -> dict:
    """NEES, autocorrelation and bias of the IMU residuals (eq. 6) at the ground-truth states."""
    from kiss_imu.graph import residuals

    n = len(edges.t_i_ns)
    i, j = np.arange(n), np.arange(1, n + 1)
    r, _, _ = residuals.imu(states.R[i], states.p[i], states.v[i], states.R[j], states.p[j], states.v[j],
                            pre.dR, pre.dv, pre.dp, pre.dt_total, np.array([0.0, 0.0, -gravity]), False)
    r, cov = r[skip:], pre.cov[skip:]  # the static start has no motion to learn from
    out = {}
    for name, sl in BLOCKS:
        rb, cb = r[:, sl], cov[:, sl, sl]
        out[f"nees_{name}"] = float(np.mean(np.einsum("ea,eab,eb->e", rb, np.linalg.inv(cb), rb)) / 3)
        x = rb - rb.mean(0)
        for lag in (1, 5, 20):
            out[f"autocorr_{name}_lag{lag}"] = float(np.mean([np.corrcoef(x[:-lag, a], x[lag:, a])[0, 1]
                                                              for a in range(3)]))
        out[f"bias_{name}_max_z"] = float(np.max(np.abs(rb.mean(0)) / (rb.std(0) / np.sqrt(len(rb)))))
    return out


def sequence_rows(params, seq: str, network: str) -> dict | None:
    import evaluate as ev
    import layout
    from kiss_imu.eval.fusion import fuse
    from kiss_imu.eval.metrics import Trajectory, ape_errors, ground_truth_states
    from kiss_imu.eval.outages import in_outage_ape, spans_ns, withheld_edges
    from kiss_imu.eval.variants import solver_for, weights_for
    from kiss_imu.imu import covered_span, preintegrate_stream
    from scipy.spatial.transform import Rotation

    info = params.sequences[seq]
    if not (layout.model_dir(info.dataset, network) / "model.pt").exists():
        return None
    t_imu, imu, edges, gt = ev.sequence_inputs(params, seq)
    if gt is None:
        return None
    gyro, acc, eta = ev.corrected_imu(info.dataset, network, imu, {})
    import _stage
    noise = _stage.imu_noise(params, seq)
    base = weights_for("adaptive", params)
    fixed = weights_for("fixed", params)
    # the evaluate stage's outage spans for this sequence (none on most training sequences)
    spans = spans_ns(ev.outage_plan(params, seq, t_imu, edges).spans_s, int(t_imu[0]))
    withheld = withheld_edges(edges.t_i_ns, edges.t_j_ns, spans) if len(spans) else None
    row = {"sequence": seq, "role": info.role, "network": network}

    def errors(g, a, w, mask, kw):
        res = fuse(t_imu, g, a, edges, noise, w, withheld=mask, solver=solver_for(params), **kw)
        est = Trajectory(res.t_ns, res.p, Rotation.from_matrix(res.R).as_quat(), "est")
        return ape_errors(gt, est, "origin", params.evaluate.max_time_diff_s)

    def score(key, g, a, w, **kw):
        """APE of the whole-sequence graph, and in-outage APE of the graph with the spans withheld."""
        row[f"ape_{key}_m"] = errors(g, a, w, None, kw).mean
        row[f"in_outage_{key}_m"] = float("nan") if withheld is None else in_outage_ape(errors(g, a, w, withheld, kw),
                                                                                        spans)

    # the raw IMU with fixed information, the `baseline` variant: the reference of both columns
    score("baseline", imu[:, :3], imu[:, 3:], fixed)
    for icp in ("fixed", "adaptive"):
        for imu_mode in ("fixed", "adaptive"):
            w = type(base)(**{**base.__dict__, "w_icp": fixed.w_icp, "w_rot": fixed.w_rot, "w_vel": fixed.w_vel,
                              "w_pos": fixed.w_pos, "icp": icp, "imu": imu_mode})
            score(f"icp_{icp}_imu_{imu_mode}", gyro, acc, w, eta=eta,
                  bias_prior_scale=params.train.learned_bias_prior_scale)
    # the edges the IMU covers, integrated as the graph does (pgo.integration)
    covered = edges.subset(covered_span(t_imu, edges.t_i_ns, edges.t_j_ns, seq))
    pre = preintegrate_stream(t_imu, gyro, acc, covered.t_i_ns, covered.t_j_ns, eta=eta,
                              integration=params.pgo.integration, jacobians=False)
    row.update(calibration(pre, ground_truth_states(gt, covered.t_nodes), covered, params.pgo.gravity))
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--network", default="gmm", help="trained variant whose network corrects the IMU")
    args = ap.parse_args()
    from kiss_imu.config import load_params
    from kiss_imu.io.artifacts import write_text

    params = load_params(ROOT / "params.yaml")
    rows = [r for seq in params.sequences if (r := sequence_rows(params, seq, args.network)) is not None]
    if not rows:
        raise SystemExit("no sequence with ground truth and a trained network: run `dvc repro` first")
    df = pd.DataFrame(rows)
    ape = df[["sequence", "role"] + [c for c in df.columns if c.startswith("ape_")]]
    outage = df[["sequence", "role"] + [c for c in df.columns if c.startswith("in_outage_")]].dropna(
        subset=[c for c in df.columns if c.startswith("in_outage_")], how="all")
    cal = df[["sequence"] + [c for c in df.columns if c.startswith(("nees", "autocorr", "bias"))]]
    md = (f"# Weights ablation: fixed vs adaptive ICP / IMU information (network `{args.network}`)\n\n"
          "APE in m, first pose aligned. icp_adaptive_imu_adaptive is the `full` variant; "
          "icp_fixed_imu_fixed is `gmm` for the gmm network; baseline is the raw IMU with fixed information.\n\n"
          + ape.to_markdown(index=False, floatfmt=".3f")
          + "\n\nAPE inside the evaluate stage's LiDAR outage spans (the same graphs with the spans' ICP edges "
          "withheld), m:\n\n" + outage.to_markdown(index=False, floatfmt=".3f")
          + "\n\nCalibration of the learned covariance at the ground-truth states (nees: mean NEES per dof, "
          "1 = calibrated; autocorr at lags of 1/5/20 intervals; bias_max_z: largest |mean|/SE over the axes).\n\n"
          + cal.set_index("sequence").T.to_markdown(floatfmt=".3g") + "\n\nReproduce: `.venv/bin/python benchmarks/weights_ablation.py`\n")
    print(md)
    write_text(md, ROOT / "reports" / "weights_ablation.md")
    write_text(df.to_csv(index=False), ROOT / "reports" / "weights_ablation.csv")


if __name__ == "__main__":
    main()
