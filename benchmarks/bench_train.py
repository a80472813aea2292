"""Training throughput (intervals/s), epoch time and inference time per second of IMU data.

Data: the default sequences' shape (60 s, 10 Hz scans, 400 Hz xsens-like and 100 Hz
Ouster-like IMU) from the analytic trajectory of tests/test_train_sim.py with a constant
bias and scale error, exact labels. Default train params (one torch thread, as the
pipeline runs), except the batch sizes compared side by side in the same run.

    .venv/bin/python benchmarks/bench_train.py [--epochs 3] [--duration 60]
    .venv/bin/python benchmarks/bench_train.py --rpe   # after `dvc repro` (or the train stages)

Writes reports/bench_train.md and .csv. --rpe instead scores the trained models of the
pipeline's data/ and models/: IMU-only RPE (paper protocol, 0.2 s intervals from ground
truth, kiss_imu.eval.metrics) of the raw and each model's corrected IMU on every
sequence with ground truth; writes reports/bench_train_rpe.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from kiss_imu.config.train import TrainParams  # noqa: E402
from kiss_imu.io.artifacts import write_text  # noqa: E402
from kiss_imu.model.network import build_network, infer_stream  # noqa: E402
from kiss_imu.train.dataset import build_interval_set, split_indices  # noqa: E402
from kiss_imu.train.loop import fit  # noqa: E402
from test_train_sim import simulate  # noqa: E402

ERR = dict(gyro_bias=(0.01, -0.02, 0.015), gyro_scale=0.02, acc_bias=(0.1, -0.15, 0.2), acc_scale=0.03)


def run_case(rate: float, duration: float, epochs: int, batch: int) -> dict:
    p = TrainParams(epochs=epochs, batch_size=batch)
    seq, _ = simulate(duration_s=duration, rate_hz=rate, **ERR)
    t0 = time.perf_counter()
    ds = build_interval_set([seq], p.network.context, "midpoint")  # the stages' step (pgo.integration)
    build_s = time.perf_counter() - t0
    tr, va = split_indices(len(ds), p.val_fraction, p.data_ratio)
    marks = []
    t0, c0 = time.perf_counter(), time.process_time()
    fit(ds.subset(tr), ds.subset(va), p, on_epoch_end=lambda e: marks.append(time.perf_counter()))
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    epoch_s = np.diff([t0] + marks)
    net = build_network(p.network, 0)
    infer_stream(net, seq.imu[:1000])  # warm-up
    t1 = time.perf_counter()
    infer_stream(net, seq.imu)
    infer_s = time.perf_counter() - t1
    return {"imu_hz": rate, "batch": batch, "train_intervals": len(tr), "val_intervals": len(va),
            "steps_per_interval": int(ds.index.shape[1]), "build_s": build_s,
            "epoch_s": float(np.median(epoch_s)), "train_s": total, "train_cpu_s": cpu,
            "intervals_per_s": len(tr) * epochs / total, "infer_ms_per_imu_s": 1e3 * infer_s / duration}


def rpe_table() -> None:
    import pandas as pd

    sys.path.insert(0, str(ROOT / "stages"))
    import evaluate as ev
    import layout
    from kiss_imu.config import load_params
    from kiss_imu.eval.metrics import interval_errors

    params = load_params(ROOT / "params.yaml")
    e = params.evaluate
    rows = []
    for seq, sp in params.sequences.items():
        t, imu, _, gt = ev.sequence_inputs(params, seq)
        if gt is None:
            continue
        # The evaluate stage's rpe_m: its interval, gravity, gap limit and IMU step from params.
        rpe = lambda gyro, acc: 1e3 * interval_errors(t, gyro, acc, gt, e.rpe_interval_s, params.pgo.gravity,
                                                      e.max_imu_gap_s, integration=params.pgo.integration).mean
        row = {"sequence": seq, "role": sp.role, "raw_mm": rpe(imu[:, :3], imu[:, 3:])}
        for v in params.trained_variants:
            if (layout.model_dir(sp.dataset, v) / "model.pt").exists():
                gyro, acc, _ = ev.corrected_imu(sp.dataset, v, imu, {})
                row[f"{v}_mm"] = rpe(gyro, acc)
                row[f"{v}_change_%"] = 100 * (row[f"{v}_mm"] / row["raw_mm"] - 1)
        rows.append(row)
    df = pd.DataFrame(rows)
    cols = list(df.columns)
    table = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    table += ["| " + " | ".join(f"{x:.3g}" if isinstance(x, float) else str(x) for x in r) + " |"
              for r in df.itertuples(index=False)]
    text = (f"# IMU-only RPE ({params.evaluate.rpe_interval_s:g} s, the evaluate stage's rpe_m) of the raw and "
            "corrected IMU\n\n" + "\n".join(table)
            + "\n\nReproduce: `.venv/bin/python benchmarks/bench_train.py --rpe` after the train stages.\n")
    print(text)
    write_text(text, ROOT / "reports" / "bench_train_rpe.md")
    write_text(df.to_csv(index=False, lineterminator="\n", float_format="%.6g"), ROOT / "reports" / "bench_train_rpe.csv")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rpe", action="store_true", help="score the pipeline's trained models instead")
    a = ap.parse_args()
    if a.rpe:
        rpe_table()
        return
    torch.set_num_threads(TrainParams().threads)
    rows = [run_case(rate, a.duration, a.epochs, batch)
            for rate in (400.0, 100.0) for batch in (TrainParams().batch_size, 256)]
    cols = list(rows[0])
    fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)  # noqa: E731
    md = [f"# Training benchmark ({a.duration:.0f} s sequence, {a.epochs} epochs, 1 thread, CPU)", "",
          "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    md += ["| " + " | ".join(fmt(r[c]) for c in cols) + " |" for r in rows]
    md += ["", "epoch_s: median epoch time incl. validation; intervals_per_s: training intervals processed "
           "per second of training wall time (incl. validation; the machine is shared, so train_cpu_s, "
           "the process CPU time, is the steadier number); infer_ms_per_imu_s: causal stream "
           "inference (infer_stream) time per second of IMU data.",
           "Reproduce: `.venv/bin/python benchmarks/bench_train.py`"]
    text = "\n".join(md) + "\n"
    print(text)
    write_text(text, ROOT / "reports" / "bench_train.md")
    write_text("\n".join([",".join(cols)] + [",".join(fmt(r[c]) for c in cols) for r in rows]) + "\n",
               ROOT / "reports" / "bench_train.csv")


if __name__ == "__main__":
    main()
