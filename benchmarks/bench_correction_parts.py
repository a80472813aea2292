"""Which part of a learned IMU correction the fused graph gains from: gyro or accelerometer, constant or varying.

    .venv/bin/python benchmarks/bench_correction_parts.py [--sequences A B ...] [--variants full supervised]
    # after `dvc repro`

Needs ground truth; nothing here feeds back into a default (a default chosen from these numbers would be
chosen on test sequences' truth). For every test sequence with ground truth and evaluate metrics, and for
each learned variant (its network and its graph, as the evaluate stage solves it: the learned bias prior,
the network's noise densities, the baseline's decision on persistent edge errors of each run), the
network's correction `c = corrected - raw` is taken apart per sensor into its mean over the recording
(the constant part: what the graph would book as bias) and the rest (the varying part: scale factor,
misalignment, anything that follows the motion), and the graph is solved on:

- `all`: the whole correction (the pipeline's own run; the table checks it against metrics.json);
- `gyro_varying`: the gyro's whole correction, the accelerometer's constant part only;
- `accel_varying`: the accelerometer's whole correction, the gyro's constant part only;
- `constant`: both constant parts only;
- `none`: the raw IMU, still under the network's noise densities.

The mean is taken over the whole recording, which no causal filter could know at the first sample: this
takes the correction apart, it is not a variant. Each row: APE (first pose aligned, m) of the whole
sequence and inside the outage spans, beside the pipeline's `baseline` and `lidar_only`.

Writes reports/bench_correction_parts.md and .csv (docs/training.md, "Which part of the correction the graph
gains from").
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

from bench_icp_drift import params_and_sequences, publish  # noqa: E402  (the ground-truth benchmarks' shared helpers)

PARTS = ("all", "gyro_varying", "accel_varying", "constant", "none")
LEARNED = ("full", "supervised", "adaptive")  # variants with a network and the adaptive graph


def split_correction(raw: np.ndarray, corrected: np.ndarray) -> dict[str, np.ndarray]:
    """{part: IMU (N,6)} of PARTS from a raw stream and its corrected twin: per sensor, the correction's
    mean over the stream (constant) or the whole correction (varying)."""
    c = corrected - raw
    const = raw + c.mean(axis=0)
    return {"all": corrected,
            "gyro_varying": np.concatenate([corrected[:, :3], const[:, 3:]], axis=1),
            "accel_varying": np.concatenate([const[:, :3], corrected[:, 3:]], axis=1),
            "constant": const,
            "none": raw}


def sequence_rows(params, seq: str, variants) -> list[dict]:
    import _stage
    import evaluate as ev
    import layout
    from scipy.spatial.transform import Rotation

    from kiss_imu.eval.fusion import fuse
    from kiss_imu.eval.metrics import Trajectory, ape_errors
    from kiss_imu.eval.outages import in_outage_ape, spans_ns, withheld_edges
    from kiss_imu.eval.variants import VARIANTS, drift_found, solver_for, weights_for

    metrics_file = layout.eval_dir(params, seq) / "metrics.json"
    if params.sequences[seq].role != "test" or not metrics_file.exists():
        return []
    t_imu, imu, edges, gt = ev.sequence_inputs(params, seq)
    if gt is None:
        return []
    pipeline = json.loads(metrics_file.read_text())["variants"]
    base = pipeline.get("baseline") or {}
    # the runs' shared decision on persistent edge errors, as evaluate passes it to every later variant
    found = {"": drift_found(base), "outage": drift_found(base.get("outage"))}
    spans = spans_ns(ev.outage_plan(params, seq, t_imu, edges).spans_s, int(t_imu[0]))
    runs = {"": None, "outage": withheld_edges(edges.t_i_ns, edges.t_j_ns, spans)} if len(spans) else {"": None}
    noise, e, solver = _stage.imu_noise(params, seq), params.evaluate, solver_for(params)
    dataset = params.sequences[seq].dataset

    def reference(v: str, run: str, key: str) -> float:
        entry = pipeline.get(v) or {}
        m = ((entry.get("outage") or {}) if run else entry).get("metrics") or {}
        return float("nan") if m.get(key) is None else float(m[key])

    rows = []
    for v in variants:
        network, mode = VARIANTS[v]
        if (pipeline.get(v) or {}).get("status") != "ok":
            continue
        g, a, eta = ev.corrected_imu(dataset, network, imu, {}, params.train.device)
        for part, m in split_correction(imu, np.concatenate([g, a], axis=1)).items():
            row = {"sequence": seq, "variant": v, "part": part, "ape_in_outage_m": float("nan")}  # no spans: NaN
            for run, mask in runs.items():
                r = fuse(t_imu, m[:, :3], m[:, 3:], edges, noise, weights_for(mode, params), eta=eta, withheld=mask,
                         solver=solver, bias_prior_scale=params.train.learned_bias_prior_scale,
                         drift_found=found[run], source=f"{seq} {v} {part} {run}".strip())
                errs = ape_errors(gt, Trajectory(r.t_ns, r.p, Rotation.from_matrix(r.R).as_quat(), "est"),
                                  "origin", e.max_time_diff_s)
                if run:
                    row["ape_in_outage_m"] = in_outage_ape(errs, spans)
                else:
                    row["ape_m"] = float(errs.mean)
            for ref in ("baseline", "lidar_only"):
                row[f"{ref}_ape_m"] = reference(ref, "", "ape_m")
                row[f"{ref}_ape_in_outage_m"] = reference(ref, "outage", "ape_in_outage_m")
            if part == "all":  # the pipeline's own run: the same graph on the same inputs
                row["pipeline_ape_m"] = reference(v, "", "ape_m")
            rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: every test sequence)")
    ap.add_argument("--variants", nargs="*", default=["full"], choices=LEARNED,
                    help="learned variants to take apart (default: full)")
    args = ap.parse_args()

    params, keys = params_and_sequences(args.sequences,
                                        lambda p: [k for k, s in p.sequences.items() if s.role == "test"])
    rows = []
    for k in keys:
        print(f"{k} ...", file=sys.stderr, flush=True)
        rows += sequence_rows(params, k, args.variants)
    if not rows:
        raise SystemExit("no test sequence with ground truth and evaluate metrics: run `dvc repro` first")
    df = pd.DataFrame(rows)
    wide = df.pivot_table(index=["sequence", "variant"], columns="part", values=["ape_m", "ape_in_outage_m"],
                          sort=False, dropna=False)
    table = pd.DataFrame({"sequence": [s for s, _ in wide.index], "variant": [v for _, v in wide.index]})
    refs = df.drop_duplicates(["sequence", "variant"]).set_index(["sequence", "variant"])  # one row per pair
    for metric in ("ape_m", "ape_in_outage_m"):
        table[f"lidar_only {metric}"] = refs.loc[wide.index, f"lidar_only_{metric}"].to_numpy()
        table[f"baseline {metric}"] = refs.loc[wide.index, f"baseline_{metric}"].to_numpy()
        for part in PARTS:
            if (metric, part) in wide:
                table[f"{part} {metric}"] = wide[(metric, part)].to_numpy()
    md = ("# Which part of the learned correction the fused graph gains from\n\n"
          "APE (first pose aligned, m) of the whole sequence (ape_m) and inside the outage spans (ape_in_outage_m) "
          "of each learned variant's graph on parts of its network's correction: all (the pipeline's run), "
          "gyro_varying (gyro whole, accelerometer constant), accel_varying (accelerometer whole, gyro constant), "
          "constant (both constant), none (raw IMU). The constant part is the correction's mean over the "
          "recording; beside them the pipeline's lidar_only and baseline.\n\n"
          + table.to_markdown(index=False, floatfmt=".3f")
          + "\n\nEvery run:\n\n" + df.to_markdown(index=False, floatfmt=".4f"))
    publish("bench_correction_parts", md, df)


if __name__ == "__main__":
    main()
