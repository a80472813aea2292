# The stage graph. Paths must agree with stages/layout.py (tests/test_layout.py checks).
# Per-sequence stages declare only their own `sequences.<key>` entry plus the sections
# they read, so editing one sequence reruns only that sequence's stages.
stages:
  simulate:
    foreach: ${simulation.sequences}
    do:
      cmd: python stages/simulate.py ${key}
      deps:
        - stages/simulate.py
        - stages/_stage.py  # every stage: how it runs and writes (tests/test_dvc_lock.py checks imports)
        - src/kiss_imu/cpu_paths.py  # every stage: the numeric libraries' pinned CPU paths
        - stages/layout.py
        - src/kiss_imu/config/sim.py  # the defaults of the params it reads
        - src/kiss_imu/sim
        - src/kiss_imu/io
        - src/kiss_imu/information
      params:
        - simulation.sequences.${key}
        - simulation.scenes.${item.scene}
        - simulation.platforms.${item.platform}
        - simulation.units.${item.unit}
        - simulation.lidars.${item.lidar}
      outs:
        - data/raw/${key}

  extract:
    foreach: ${sequences}
    do:
      cmd: python stages/extract.py ${key}
      deps:
        - stages/extract.py
        - stages/_stage.py
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/sequence.py  # the defaults of the params it reads
        - src/kiss_imu/io
        - src/kiss_imu/information
        - ${item.root}
      params:
        - sequences.${key}
      outs:
        - data/extract/${item.dataset}/${item.role}/${key}

  icp:
    foreach: ${sequences}
    do:
      cmd: python stages/icp.py ${key}
      deps:
        - stages/icp.py
        - stages/_stage.py
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/icp.py  # the defaults of the params it reads
        - src/kiss_imu/lie.py
        - src/kiss_imu/io
        - src/kiss_imu/lidar
        - src/kiss_imu/information
        - data/extract/${item.dataset}/${item.role}/${key}
      params:
        - icp
        - overlap
      outs:
        - data/icp/${item.dataset}/${item.role}/${key}.parquet

  pgo:
    foreach: ${sequences}
    do:
      cmd: python stages/pgo.py ${key}
      deps:
        - stages/pgo.py
        - stages/_stage.py  # its imu_noise: the dataset's noise model
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/dataset.py  # the defaults of the params it reads
        - src/kiss_imu/config/pgo.py
        - src/kiss_imu/lie.py
        - src/kiss_imu/io
        - src/kiss_imu/imu
        - src/kiss_imu/graph
        - src/kiss_imu/information
        - data/extract/${item.dataset}/${item.role}/${key}
        - data/icp/${item.dataset}/${item.role}/${key}.parquet
      params:
        - pgo
        - datasets.${item.dataset}
      outs:
        - data/pgo/${item.dataset}/${item.role}/${key}.parquet

  refine:
    foreach: ${sequences}
    do:
      cmd: python stages/refine.py ${key}
      deps:
        - stages/refine.py
        - stages/_stage.py  # its imu_noise: the dataset's noise model
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/dataset.py  # the defaults of the params it reads
        - src/kiss_imu/config/icp.py
        - src/kiss_imu/config/pgo.py
        - src/kiss_imu/lie.py
        - src/kiss_imu/io
        - src/kiss_imu/lidar
        - src/kiss_imu/imu
        - src/kiss_imu/graph
        - src/kiss_imu/information
        - data/extract/${item.dataset}/${item.role}/${key}
        - data/icp/${item.dataset}/${item.role}/${key}.parquet
        - data/pgo/${item.dataset}/${item.role}/${key}.parquet
      params:
        - refine
        - icp
        - overlap
        - pgo
        - datasets.${item.dataset}
      outs:
        - data/refine/icp/${item.dataset}/${item.role}/${key}.parquet
        - data/refine/pgo/${item.dataset}/${item.role}/${key}.parquet

  select:
    foreach: ${sequences}
    do:
      cmd: python stages/select_labels.py ${key}
      deps:
        - stages/select_labels.py
        - stages/_stage.py
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/icp.py  # the defaults of the params it reads
        - src/kiss_imu/config/labels.py
        - src/kiss_imu/labels
        - src/kiss_imu/lidar
        - src/kiss_imu/graph
        - src/kiss_imu/imu
        - src/kiss_imu/information
        - src/kiss_imu/io
        - src/kiss_imu/lie.py
        - data/extract/${item.dataset}/${item.role}/${key}
        - data/refine/icp/${item.dataset}/${item.role}/${key}.parquet
        - data/refine/pgo/${item.dataset}/${item.role}/${key}.parquet
      params:
        - overlap
        - labels  # the source and the overlap rule
      outs:
        - data/labels/${item.dataset}/${item.role}/${key}.parquet

  gmm:
    foreach: ${datasets}
    do:
      cmd: python stages/gmm.py ${key}
      deps:
        - stages/gmm.py
        - stages/_stage.py
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/gmm.py  # the defaults of the params it reads
        - src/kiss_imu/motion
        - src/kiss_imu/io
        - src/kiss_imu/information
        - data/extract/${key}/train
      params:
        - gmm
      outs:
        - data/gmm/${key}

  motion:
    foreach: ${datasets}
    do:
      cmd: python stages/motion.py ${key}
      deps:
        - stages/motion.py
        - stages/_stage.py
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/gmm.py  # the defaults of the params it reads
        - src/kiss_imu/motion
        - src/kiss_imu/io
        - src/kiss_imu/information
        - data/extract/${key}
        - data/gmm/${key}
      params:
        - gmm
      outs:
        - data/motion/${key}.json

  train:
    matrix:
      dataset: ${dataset_names}
      variant: ${trained_variants}
    cmd: python stages/train.py ${item.dataset} ${item.variant}
    deps:
      - stages/train.py
      - stages/_stage.py  # its imu_noise: the dataset's noise model
      - src/kiss_imu/cpu_paths.py
      - stages/layout.py
      - src/kiss_imu/config/dataset.py  # the defaults of the params it reads
      - src/kiss_imu/config/icp.py
      - src/kiss_imu/config/labels.py
      - src/kiss_imu/config/pgo.py
      - src/kiss_imu/config/train.py
      - src/kiss_imu/lie.py
      - src/kiss_imu/imu
      - src/kiss_imu/graph
      - src/kiss_imu/information
      - src/kiss_imu/model
      - src/kiss_imu/train
      - src/kiss_imu/motion  # the GMM window weights
      - src/kiss_imu/labels  # the label refresh
      - src/kiss_imu/lidar
      - src/kiss_imu/io
      - data/extract/${item.dataset}/train
      - data/refine/icp/${item.dataset}/train
      - data/refine/pgo/${item.dataset}/train
      - data/labels/${item.dataset}/train
      - data/gmm/${item.dataset}
    params:
      - train
      - pgo  # the label refresh's graph; pgo.imu_noise: where the densities start
      - overlap
      - labels  # the label refresh's source
      - datasets.${item.dataset}
    outs:
      - models/${item.dataset}/${item.variant}/model.pt
    metrics:
      - models/${item.dataset}/${item.variant}/metrics.json:
          cache: false
    plots:
      - models/${item.dataset}/${item.variant}/curves.csv:
          cache: false

  evaluate:
    foreach: ${sequences}
    do:
      cmd: python stages/evaluate.py ${key}
      deps:
        - stages/evaluate.py
        - stages/_stage.py  # its imu_noise: the dataset's noise model
        - src/kiss_imu/cpu_paths.py
        - stages/layout.py
        - src/kiss_imu/config/dataset.py  # the defaults of the params it reads
        - src/kiss_imu/config/evaluate.py
        - src/kiss_imu/config/params.py
        - src/kiss_imu/config/pgo.py
        - src/kiss_imu/config/sequence.py
        - src/kiss_imu/config/train.py
        - src/kiss_imu/eval
        - src/kiss_imu/graph
        - src/kiss_imu/imu
        - src/kiss_imu/information
        - src/kiss_imu/model
        - src/kiss_imu/io  # the TUM trajectories it writes and reads
        - src/kiss_imu/lie.py
        - models/${item.dataset}
        - data/extract/${item.dataset}/${item.role}/${key}
        - data/refine/icp/${item.dataset}/${item.role}/${key}.parquet
      params:
        - sequences.${key}
        - datasets.${item.dataset}
        - evaluate
        - pgo
        - variants
        - trained_variants
        - train.device  # where the networks run
        - train.learned_bias_prior_scale  # the learned variants' residual-bias prior
      outs:
        - data/eval/${item.dataset}/${item.role}/${key}

  report:
    cmd: python stages/report.py
    deps:
      - params.yaml  # the page shows it verbatim: any edit (a section no stage here reads, a comment) rebuilds it
      - stages/report.py
      - stages/_stage.py
      - src/kiss_imu/cpu_paths.py
      - stages/layout.py
      - src/kiss_imu/config/dataset.py  # the defaults of the params it reads
      - src/kiss_imu/config/evaluate.py
      - src/kiss_imu/config/labels.py
      - src/kiss_imu/config/params.py
      - src/kiss_imu/config/sequence.py
      - src/kiss_imu/report
      - src/kiss_imu/eval
      - src/kiss_imu/labels  # label_errors.csv and the label tables
      - src/kiss_imu/io  # every trajectory and ground-truth read
      - src/kiss_imu/lie.py
      - src/kiss_imu/graph  # imported with the information table (what a change there may alter)
      - src/kiss_imu/imu
      - src/kiss_imu/information
      - src/kiss_imu/lidar
      - data/eval
      - data/extract  # the simulator's true biases (bias_truth.parquet)
      - data/gmm
      - data/motion
      - data/labels
      - data/refine/pgo
      - models
    params:
      - report
      - evaluate
      - variants
      - sequences
      - datasets
      - labels  # named in the pseudo-label section
    outs:
      - reports/index.html:
          cache: false
      - reports/metrics.csv:
          cache: false
      - reports/label_errors.csv:
          cache: false
      - reports/ttests.csv:
          cache: false
