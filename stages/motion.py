"""motion@<dataset>: distances of every sequence's motion to the training motion (paper Fig. 7).

Maps each sequence of the dataset (train and test) into descriptors with the scaling
stored by gmm@<dataset>, and writes layout.motion_path(dataset): per sequence its role,
window count, 1-D Wasserstein distance to the pooled training descriptors per feature
and overall, and its mean GMM responsibilities; plus per-feature histograms (shared edges).
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

import numpy as np

import layout
from kiss_imu.io.artifacts import read_json_checked, write_json
from kiss_imu.motion.descriptors import imu_file_descriptors
from kiss_imu.motion.distances import feature_distances, histograms, overall_distance
from kiss_imu.motion.gmm import MotionModel


def main(params, argv):
    dataset = _stage.one_key(argv, params.datasets, "datasets")
    path = layout.gmm_dir(dataset) / "model.json"
    model = MotionModel.from_json(read_json_checked(path, what="motion model"), str(path))
    # The stored descriptor settings, not today's params: distances must use the fitted mapping.
    desc = model.descriptor
    z = {seq: model.scaler.transform(imu_file_descriptors(
            layout.extract_dir(params, seq) / "imu.parquet", model.scaler.names, desc["window_s"],
            desc["gravity_lowpass_s"], desc["min_samples_per_window"]).values)
         for seq in params.sequences_of(dataset)}
    train = params.sequences_of(dataset, "train")
    z_train = np.concatenate([z[s] for s in train])
    names = model.scaler.names
    sequences = {}
    for seq, zs in z.items():
        per = feature_distances(zs, z_train, names)
        sequences[seq] = {"role": params.sequences[seq].role, "windows": len(zs),
                          "wasserstein": per, "wasserstein_overall": overall_distance(per),
                          "mean_responsibility": model.responsibilities(zs).mean(axis=0).tolist()}
    tests = [s for s in z if params.sequences[s].role == "test"]
    write_json({
        "dataset": dataset, "features": list(names), "train_sequences": train,
        "sequences": sequences,
        "most_different_test": max(tests, key=lambda s: sequences[s]["wasserstein_overall"]) if tests else None,
        "histograms": histograms({"train": z_train, **z}, names, params.gmm.hist_bins),
    }, layout.motion_path(dataset))


if __name__ == "__main__":
    _stage.run(main)
