"""gmm@<dataset>: fit the motion GMM on the dataset's training sequences and weight their windows.

Writes layout.gmm_dir(dataset)/: model.json (scaler, GMM, class weights), bic.csv,
weights.parquet (one row per window of every training sequence), occupancy.csv (paper
Fig. 6: component shares before and after balancing) and summary.json.
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

import numpy as np
import pandas as pd

import layout
from kiss_imu.io.artifacts import atomic_dir, write_json, write_table, write_text
from kiss_imu.motion.descriptors import imu_file_descriptors
from kiss_imu.motion.gmm import fit_motion_model
from kiss_imu.motion.weights import occupancy


def sequence_descriptors(params, seq: str, cfg):
    return imu_file_descriptors(layout.extract_dir(params, seq) / "imu.parquet", cfg["features"],
                                cfg["window_s"], cfg["gravity_lowpass_s"], cfg["min_samples_per_window"])


def csv_text(df: pd.DataFrame) -> str:
    return df.to_csv(index=False, lineterminator="\n")


def main(params, argv):
    dataset = _stage.one_key(argv, params.datasets, "datasets")
    cfg = params.gmm
    seqs = params.sequences_of(dataset, "train")
    settings = {"features": cfg.features, "window_s": cfg.window_s,
                "gravity_lowpass_s": cfg.gravity_lowpass_s,
                "min_samples_per_window": cfg.min_samples_per_window}
    descs = {seq: sequence_descriptors(params, seq, settings) for seq in seqs}
    values = np.concatenate([d.values for d in descs.values()])
    fit = fit_motion_model(values, cfg.features, cfg, np.random.default_rng(cfg.seed),
                           source=f"dataset {dataset!r} training windows ({len(values)} from {seqs})")
    k = fit.model.n_components

    n_per = [len(d) for d in descs.values()]
    weights = pd.DataFrame({
        "sequence": np.repeat(seqs, n_per),
        "window": np.concatenate([np.arange(n, dtype=np.int32) for n in n_per]),
        "t_start_ns": np.concatenate([d.t_start_ns for d in descs.values()]),
        "t_end_ns": np.concatenate([d.t_end_ns for d in descs.values()]),
        "weight": fit.weights,
        "component": np.argmax(fit.resp, axis=1).astype(np.int32),
        **{f"resp_{g}": fit.resp[:, g] for g in range(k)},
    })
    raw, balanced = occupancy(fit.resp, fit.weights)
    occ = pd.DataFrame({"component": np.arange(k, dtype=np.int32), "mix_weight": fit.model.mix_weights,
                        "n_g": fit.model.counts, "class_weight": fit.model.class_weights,
                        "raw_share": raw, "balanced_share": balanced})
    bic = pd.DataFrame(fit.bic)
    bic["chosen"] = bic["k"] == k
    summary = {
        "dataset": dataset, "sequences": seqs, "k": k, "features": list(cfg.features),
        "windows": {s: len(d) for s, d in descs.items()},
        "skipped_windows": {s: d.n_skipped for s, d in descs.items()},
        "weight_min": float(fit.weights.min()), "weight_max": float(fit.weights.max()),
        "weight_mean": float(fit.weights.mean()),
    }
    with atomic_dir(layout.gmm_dir(dataset)) as out:
        write_json(fit.model.to_json(), out / "model.json")
        write_text(csv_text(bic), out / "bic.csv")
        write_table(weights, out / "weights.parquet")
        write_text(csv_text(occ), out / "occupancy.csv")
        write_json(summary, out / "summary.json")


if __name__ == "__main__":
    _stage.run(main)
