"""Is `gmm` better than `plain` beyond training noise? Retrain both with several seeds.

    .venv/bin/python benchmarks/seed_spread.py [--seeds 0 1 2 3] [--datasets NAME ...]   # after `dvc repro`

For every dataset: the train stage's own code (stages/train.py) trains `plain` and `gmm` on the
pipeline's pseudo-labels with train.seed = each seed (models go to a temporary directory; the
pipeline's models/ are not touched), then the IMU-only RPE (paper protocol, the evaluate
stage's definition) of each network on the dataset's unseen sequences. Prints and writes
reports/seed_spread.md and .csv: per seed, the mean unseen RPE of both and their difference.

Balancing is meant for rare motions, which a sequence mean can hide. So the unseen RPE intervals
are also split by how rare their motion is in the training set: an interval is "rare" when its mean
measured rotation rate |gyro| is above the training sequences' `--rare-quantile` (default 0.95)
quantile of the same quantity over their RPE intervals. The rare and common means of both networks
are reported side by side (measured IMU only: no ground truth picks the classes).

`--labels truth` trains both on the simulator's truth instead of the pseudo-labels (every label
state swapped, benchmarks/label_parts.py's part `truth`): whether balancing pays where the labels
are exact, which separates the labels' quality on the rare motions from the weighting itself.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))


def _interval_rate(t_imu, imu, e) -> tuple[np.ndarray, np.ndarray]:
    """(interval start times, mean |gyro| over each interval) of the RPE protocol's intervals."""
    from kiss_imu.eval.metrics import cut_intervals

    iv = cut_intervals(t_imu, e.rpe_interval_s, e.max_imu_gap_s)
    c = np.r_[0.0, np.cumsum(np.linalg.norm(imu[:, :3], axis=1))]
    return t_imu[iv.start], (c[iv.end + 1] - c[iv.start]) / (iv.end - iv.start + 1)


def rare_rate(params, dataset: str, quantile: float) -> float:
    """The training sequences' `quantile` of the per-interval mean rotation rate (rad/s)."""
    import evaluate as ev

    rates = [_interval_rate(*ev.sequence_inputs(params, seq)[:2], params.evaluate)[1]
             for seq in params.sequences_of(dataset, "train")]
    return float(np.quantile(np.concatenate(rates), quantile))


def rare_weight(params, dataset: str, rare: float) -> tuple[int, int, float, float]:
    """How the gmm stage weighs the training windows whose mean |gyro| (the descriptor
    gyro_norm_mean of the same windows) is above `rare`: (rare windows, all windows, their mean
    weight over the others', their share of the summed weight)."""
    import evaluate as ev
    import layout
    from kiss_imu.motion.descriptors import window_descriptors

    w = pd.read_parquet(layout.gmm_dir(dataset) / "weights.parquet")
    is_rare = np.zeros(len(w), bool)
    for seq in params.sequences_of(dataset, "train"):
        t, imu = ev.sequence_inputs(params, seq)[:2]
        d = window_descriptors(t, imu[:, :3], imu[:, 3:], params.gmm.window_s, ("gyro_norm_mean",),
                               min_samples=params.gmm.min_samples_per_window, source=seq)
        rate = dict(zip(d.t_start_ns.tolist(), d.values[:, 0].tolist()))
        rows = np.flatnonzero(w["sequence"].to_numpy() == seq)
        is_rare[rows] = [rate[k] > rare for k in w["t_start_ns"].to_numpy()[rows].tolist()]
    weight = w["weight"].to_numpy(np.float64)
    return (int(is_rare.sum()), len(w), float(weight[is_rare].mean() / weight[~is_rare].mean()),
            float(weight[is_rare].sum() / weight.sum()))


def unseen_rpe_mm(params, dataset: str, variant: str, rare: float = np.inf) -> dict[str, float]:
    """{seq: mean RPE mm, seq_rare / seq_common: over intervals whose mean |gyro| is above / not above `rare`}."""
    import evaluate as ev
    from kiss_imu.eval.metrics import interval_errors

    out = {}
    for seq in params.sequences_of(dataset, "test"):
        t_imu, imu, _, gt = ev.sequence_inputs(params, seq)
        if gt is None:
            continue
        gyro, acc, _ = ev.corrected_imu(dataset, variant, imu, {})
        e = params.evaluate
        err = interval_errors(t_imu, gyro, acc, gt, e.rpe_interval_s, params.pgo.gravity, e.max_imu_gap_s,
                              integration=params.pgo.integration)  # the evaluate stage's step
        out[seq] = 1e3 * err.mean
        t0, rate = _interval_rate(t_imu, imu, e)
        is_rare = np.isin(err.t_start_ns, t0[rate > rare])
        out[f"{seq}_rare"] = 1e3 * float(err.errors[is_rare].mean()) if is_rare.any() else float("nan")
        out[f"{seq}_common"] = 1e3 * float(err.errors[~is_rare].mean()) if (~is_rare).any() else float("nan")
        out[f"{seq}_rare_share"] = float(is_rare.mean())
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--datasets", nargs="+", default=None, help="datasets to retrain (default: all of params.yaml)")
    ap.add_argument("--rare-quantile", type=float, default=0.95,
                    help="training-set quantile of the per-interval rotation rate above which an unseen interval is rare")
    ap.add_argument("--labels", choices=("pseudo", "truth"), default="pseudo",
                    help="what both networks train on: the pipeline's pseudo-labels or the simulator's truth")
    args = ap.parse_args()
    import layout
    import train as train_stage
    from bench_icp_drift import publish
    from label_parts import states_with
    from kiss_imu.config import load_params

    base = load_params(ROOT / "params.yaml")
    datasets = args.datasets or base.dataset_names
    unknown = sorted(set(datasets) - set(base.dataset_names))
    if unknown:
        raise SystemExit(f"--datasets {unknown}: not in params.yaml; expected some of {base.dataset_names}")
    rows, weights_note = [], []
    labelled_states = train_stage.sequence_states
    if args.labels == "truth":
        train_stage.sequence_states = states_with("truth", labelled_states)
    with tempfile.TemporaryDirectory(prefix="seed_spread.") as tmp:
        layout.MODELS = Path(tmp)  # retrained models stay out of the pipeline's models/
        for dataset in datasets:
            rare = rare_rate(base, dataset, args.rare_quantile)
            n_rare, n_all, ratio, share = rare_weight(base, dataset, rare)
            weights_note.append(f"{dataset}: {n_rare} of {n_all} training windows rare, {ratio:.1f}x the others' "
                                f"mean weight, {100 * share:.0f} % of the summed weight")
            for seed in args.seeds:
                params = base.model_copy(update={"train": base.train.model_copy(update={"seed": seed})})
                row = {"dataset": dataset, "seed": seed, "rare_rate_rad_s": rare}
                for variant in ("plain", "gmm"):
                    train_stage.main(params, [dataset, variant])
                    rpe = unseen_rpe_mm(params, dataset, variant, rare)
                    seqs = [k for k in rpe if not k.endswith(("_rare", "_common", "_rare_share"))]
                    row.update({f"{variant}_{k}_mm" if not k.endswith("_share") else k: v for k, v in rpe.items()})
                    for part in ("", "_rare", "_common"):
                        row[f"{variant}{part}_mean_mm"] = float(np.nanmean([rpe[f"{q}{part}"] for q in seqs]))
                for part in ("", "_rare", "_common"):
                    row[f"gmm_minus_plain{part}_pct"] = 100 * (row[f"gmm{part}_mean_mm"] / row[f"plain{part}_mean_mm"] - 1)
                rows.append(row)
                print(f"{dataset} seed {seed}: plain {row['plain_mean_mm']:.3f} mm, gmm {row['gmm_mean_mm']:.3f} mm "
                      f"({row['gmm_minus_plain_pct']:+.1f} %); rare intervals {row['gmm_minus_plain_rare_pct']:+.1f} %, "
                      f"common {row['gmm_minus_plain_common_pct']:+.1f} %", flush=True)
    train_stage.sequence_states = labelled_states
    df = pd.DataFrame(rows)
    summary = df.groupby("dataset").agg(plain_min=("plain_mean_mm", "min"), plain_max=("plain_mean_mm", "max"),
                                        gmm_min=("gmm_mean_mm", "min"), gmm_max=("gmm_mean_mm", "max"),
                                        gmm_better=("gmm_minus_plain_pct", lambda x: int((x < 0).sum())))
    summary["gmm_better"] = summary["gmm_better"].astype(str)  # a count: keep it out of floatfmt
    shares = ", ".join(f"{c[:-len('_rare_share')]} {100 * df[c].dropna().iloc[0]:.1f} %"
                       for c in df.columns if c.endswith("_rare_share"))
    md = (f"# plain vs gmm across training seeds (mean IMU-only RPE over unseen sequences, mm; trained on the "
          f"{'pseudo-labels' if args.labels == 'pseudo' else 'truth'})\n\n"
          + df[["dataset", "seed", "plain_mean_mm", "gmm_mean_mm", "gmm_minus_plain_pct"]].to_markdown(index=False, floatfmt=".3f")
          + f"\n\nThe same split by motion: rare = intervals whose mean |gyro| is above the training sequences' "
          f"{args.rare_quantile:g} quantile (rare_rate_rad_s); share of rare intervals per unseen sequence: {shares}. "
          f"How the gmm stage weighs the training windows above the same rate: {'; '.join(weights_note)}.\n\n"
          + df[["dataset", "seed", "rare_rate_rad_s", "plain_rare_mean_mm", "gmm_rare_mean_mm", "gmm_minus_plain_rare_pct",
                "plain_common_mean_mm", "gmm_common_mean_mm", "gmm_minus_plain_common_pct"]].to_markdown(index=False, floatfmt=".3f")
          + "\n\nSpread per dataset (gmm_better: seeds where gmm < plain):\n\n" + summary.to_markdown(floatfmt=".3f"))
    publish("seed_spread", md, df, f"--seeds {' '.join(map(str, args.seeds))} --rare-quantile {args.rare_quantile:g} "
                                   f"--labels {args.labels}" + (f" --datasets {' '.join(args.datasets)}" if args.datasets else ""))


if __name__ == "__main__":
    main()
