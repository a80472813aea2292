"""Is `gmm` better than `plain` beyond training noise? Retrain both with several seeds.

    .venv/bin/python benchmarks/seed_spread.py [--seeds 0 1 2 3]   # after `dvc repro`

For every dataset: the train stage's own code (stages/train.py) trains `plain` and `gmm` on the
pipeline's pseudo-labels with train.seed = each seed (models go to a temporary directory; the
pipeline's models/ are not touched), then the IMU-only RPE (paper protocol, the evaluate
stage's definition) of each network on the dataset's unseen sequences. Prints and writes
reports/seed_spread.md and .csv: per seed, the mean unseen RPE of both and their difference.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))


def unseen_rpe_mm(params, dataset: str, variant: str) -> dict[str, float]:
    import evaluate as ev
    from kiss_imu.eval.metrics import interval_errors

    out = {}
    for seq in params.sequences_of(dataset, "test"):
        t_imu, imu, _, gt = ev.sequence_inputs(params, seq)
        if gt is None:
            continue
        gyro, acc, _ = ev.corrected_imu(dataset, variant, imu, {})
        e = params.evaluate
        out[seq] = 1e3 * interval_errors(t_imu, gyro, acc, gt, e.rpe_interval_s, params.pgo.gravity, e.max_imu_gap_s).mean
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    args = ap.parse_args()
    import layout
    import train as train_stage
    from kiss_imu.config import load_params
    from kiss_imu.io.artifacts import write_text

    base = load_params(ROOT / "params.yaml")
    rows = []
    with tempfile.TemporaryDirectory(prefix="seed_spread.") as tmp:
        layout.MODELS = Path(tmp)  # retrained models stay out of the pipeline's models/
        for dataset in base.dataset_names:
            for seed in args.seeds:
                params = base.model_copy(update={"train": base.train.model_copy(update={"seed": seed})})
                row = {"dataset": dataset, "seed": seed}
                for variant in ("plain", "gmm"):
                    train_stage.main(params, [dataset, variant])
                    rpe = unseen_rpe_mm(params, dataset, variant)
                    row.update({f"{variant}_{k}_mm": v for k, v in rpe.items()})
                    row[f"{variant}_mean_mm"] = float(np.mean(list(rpe.values())))
                row["gmm_minus_plain_pct"] = 100 * (row["gmm_mean_mm"] / row["plain_mean_mm"] - 1)
                rows.append(row)
                print(f"{dataset} seed {seed}: plain {row['plain_mean_mm']:.3f} mm, gmm {row['gmm_mean_mm']:.3f} mm "
                      f"({row['gmm_minus_plain_pct']:+.1f} %)", flush=True)
    df = pd.DataFrame(rows)
    summary = df.groupby("dataset").agg(plain_min=("plain_mean_mm", "min"), plain_max=("plain_mean_mm", "max"),
                                        gmm_min=("gmm_mean_mm", "min"), gmm_max=("gmm_mean_mm", "max"),
                                        gmm_better=("gmm_minus_plain_pct", lambda x: int((x < 0).sum())))
    summary["gmm_better"] = summary["gmm_better"].astype(str)  # a count: keep it out of floatfmt
    md = ("# plain vs gmm across training seeds (mean IMU-only RPE over unseen sequences, mm)\n\n"
          + df[["dataset", "seed", "plain_mean_mm", "gmm_mean_mm", "gmm_minus_plain_pct"]].to_markdown(index=False, floatfmt=".3f")
          + "\n\nSpread per dataset (gmm_better: seeds where gmm < plain):\n\n" + summary.to_markdown(floatfmt=".3f")
          + f"\n\nReproduce: `.venv/bin/python benchmarks/seed_spread.py --seeds {' '.join(map(str, args.seeds))}`\n")
    print(md)
    write_text(md, ROOT / "reports" / "seed_spread.md")
    write_text(df.to_csv(index=False), ROOT / "reports" / "seed_spread.csv")


if __name__ == "__main__":
    main()
