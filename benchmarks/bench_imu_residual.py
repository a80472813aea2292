"""What each network leaves of the IMU's error, and how much of its RPE and drift is a constant.

    .venv/bin/python benchmarks/bench_imu_residual.py [--sequences A B ...]   # after `dvc repro`

Needs the simulator's truth (data/raw/<seq>/truth.parquet); nothing here feeds back into a
default. Per sequence and IMU (raw, and each trained network's correction, eq. 2):

- the mean error against the true rate and specific force, gyro (mrad/s) and accelerometer
  (mm/s^2), per axis of the IMU frame;
- the evaluate stage's IMU-only RPE (mm) and 5 s drift (m) of the IMU as it is, less its own mean
  error (what a perfectly known constant bias would leave), and less only the mean of its
  horizontal (x, y) accelerometer error. On a level platform that part is where a tilt of the
  labels shows: a horizontal bias b and a tilt b / g explain the data equally;
- for the pgo stage's graph (the labels' source), its attitude's tilt against the truth: the
  mean angle (mrad) and the mean of g times the body-frame error of the gravity direction (mm/s^2,
  x and y), the accelerometer error that tilt stands for.

Writes reports/bench_imu_residual.md and .csv (docs/report.md, the RPE item of 'Read against the
issue-13 and issue-15 claims'; docs/training.md, 'Correction units').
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

from bench_icp_drift import ideal_imu, params_and_sequences  # noqa: E402

HORIZON_S = 5.0


def pgo_tilt(params, seq: str, gt, gravity: float) -> dict:
    """Mean tilt (mrad) of the pgo stage's nodes against the truth and the mean of g * (e_err) in the
    body frame (mm/s^2), e = the gravity direction R^T z."""
    import layout
    from scipy.spatial.transform import Rotation

    from kiss_imu.eval.metrics import ground_truth_states

    path = layout.pgo_path(params, seq)
    if not path.exists():
        return {}
    nodes = pd.read_parquet(path)
    R = Rotation.from_quat(nodes[["qx", "qy", "qz", "qw"]].to_numpy()).as_matrix()
    Rg = ground_truth_states(gt, nodes["t_ns"].to_numpy(np.int64)).R
    z = np.array([0.0, 0.0, 1.0])
    e, eg = R.transpose(0, 2, 1) @ z, Rg.transpose(0, 2, 1) @ z
    d = gravity * (e - eg).mean(0) * 1e3
    return {"pgo_tilt_mrad": float(np.linalg.norm(np.cross(e, eg), axis=1).mean() * 1e3),
            "pgo_g_tilt_x_mm_s2": float(d[0]), "pgo_g_tilt_y_mm_s2": float(d[1])}


def sequence_rows(params, seq: str) -> list[dict]:
    import evaluate as ev
    import layout

    from kiss_imu.eval.metrics import interval_errors

    truth_file = layout.raw_dir(seq) / "truth.parquet"
    if not truth_file.exists():
        return []
    t, imu, _, gt = ev.sequence_inputs(params, seq)
    true = ideal_imu(pd.read_parquet(truth_file), t, 0.0, 0.0, np.random.default_rng(0), biases=False)
    e, g = params.evaluate, params.pgo.gravity
    info = params.sequences[seq]
    imus = {"raw": imu}
    for net in params.trained_variants:
        model = layout.model_dir(info.dataset, net) / "model.pt"
        if model.exists():
            gyro, acc, _ = ev.corrected_imu(info.dataset, net, imu, {}, "cpu")
            imus[net] = np.c_[gyro, acc]

    def imu_only(x):
        step = params.pgo.integration  # as the evaluate stage integrates
        return (interval_errors(t, x[:, :3], x[:, 3:], gt, e.rpe_interval_s, g, e.max_imu_gap_s,
                                integration=step).mean * 1e3,
                interval_errors(t, x[:, :3], x[:, 3:], gt, HORIZON_S, g, e.max_imu_gap_s, integration=step).mean)

    rows = []
    for name, x in imus.items():
        err = (x - true).mean(0)
        horizontal = np.r_[0.0, 0.0, 0.0, err[3], err[4], 0.0]
        (rpe, drift), (rpe_c, drift_c), (rpe_h, drift_h) = imu_only(x), imu_only(x - err), imu_only(x - horizontal)
        rows.append({"sequence": seq, "role": info.role, "imu": name,
                     **{f"gyro_{a}_mrad_s": 1e3 * err[k] for k, a in enumerate("xyz")},
                     **{f"acc_{a}_mm_s2": 1e3 * err[3 + k] for k, a in enumerate("xyz")},
                     "rpe_mm": rpe, "rpe_less_mean_mm": rpe_c, "rpe_less_horizontal_mm": rpe_h,
                     "drift5_m": drift, "drift5_less_mean_m": drift_c, "drift5_less_horizontal_m": drift_h})
    tilt = pgo_tilt(params, seq, gt, g)
    return [{**r, **tilt} for r in rows]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: all)")
    args = ap.parse_args()
    from kiss_imu.io.artifacts import write_text

    params, keys = params_and_sequences(args.sequences)
    rows = []
    for k in keys:
        print(f"{k} ...", file=sys.stderr, flush=True)
        rows += sequence_rows(params, k)
    if not rows:
        raise SystemExit("no sequence with the simulator's truth: run `dvc repro` first")
    df = pd.DataFrame(rows)
    err = df[["sequence", "role", "imu"] + [c for c in df if c.startswith(("gyro_", "acc_"))]]
    metrics = df[["sequence", "imu"] + [c for c in df if c.startswith(("rpe", "drift5"))]]
    tilt = df[["sequence", "role"] + [c for c in df if c.startswith("pgo_")]].drop_duplicates("sequence") \
        if "pgo_tilt_mrad" in df else pd.DataFrame()
    md = ("# What each network leaves of the IMU's error\n\n"
          "Mean error against the simulator's true rate (mrad/s) and specific force (mm/s^2), IMU frame:\n\n"
          + err.to_markdown(index=False, floatfmt=".2f")
          + f"\n\nIMU-only RPE (mm, {params.evaluate.rpe_interval_s:g} s) and {HORIZON_S:g} s drift (m): as it is, "
          "less its own mean error, less the mean of its horizontal accelerometer error only:\n\n"
          + metrics.to_markdown(index=False, floatfmt=".3f")
          + "\n\nThe pgo stage's attitude against the truth: mean tilt (mrad) and g times the mean body-frame error "
          "of the gravity direction (mm/s^2), the accelerometer error that tilt stands for:\n\n"
          + tilt.to_markdown(index=False, floatfmt=".2f")
          + "\n\nReproduce: `.venv/bin/python benchmarks/bench_imu_residual.py`\n")
    print(md)
    write_text(md, ROOT / "reports" / "bench_imu_residual.md")
    write_text(df.to_csv(index=False), ROOT / "reports" / "bench_imu_residual.csv")


if __name__ == "__main__":
    main()
