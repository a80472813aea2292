# Top of the composition that `kiss-imu params` turns into params.yaml.
# Groups: one file per section default; `dataset` presets set sequences and datasets
# (and may override any section, e.g. the tiny preset shortens training).
defaults:
  - simulation: default
  - icp: default
  - overlap: default
  - refine: default
  - pgo: default
  - labels: default
  - gmm: default
  - train: default
  - evaluate: default
  - report: default
  - scaling: default
  - dataset: sim
  - _self_

trained_variants: [plain, gmm, supervised]
variants: [lidar_only, baseline, plain, gmm, adaptive, full, supervised]  # lidar_only: the ICP edges chained, the reference
