# @package _global_
# Tiny: one training and one test sequence (with an open, degenerate stretch) per dataset, 15-20 s
# each, so the whole graph runs in a few minutes; the tests use it. The open stretches cover
# the short test sequences almost entirely (all samples degenerate).
simulation:
  sequences:
    wheeled_train:
      scene: garden
      platform: wheeled
      unit: xsens
      lidar: vlp16
      seed: 11
      duration_s: 20.0
      format: ros1
      motion:
        turns_per_min: 4.0
    wheeled_open:
      scene: garden
      platform: wheeled
      unit: xsens
      lidar: vlp16
      seed: 13
      duration_s: 15.0
      format: sqlite3
      motion:
        turns_per_min: 1.0
      degenerate_s:
      - 9.0
      - 15.0
    quadruped_train:
      scene: forest
      platform: quadruped
      unit: ouster_imu
      lidar: os1_32
      seed: 21
      duration_s: 20.0
      format: mcap
    quadruped_terrain:
      scene: garden
      platform: quadruped
      unit: ouster_imu
      lidar: os1_32
      seed: 23
      duration_s: 15.0
      format: mcap
      motion:
        turns_per_min: 1.0
      degenerate_s:
      - 11.0
      - 15.0
sequences:
  wheeled_train:
    dataset: wheeled
    role: train
    root: data/raw/wheeled_train
    bag: recording.bag
    lidar:
      topic: /velodyne_points
      time_field: time
      time_unit: s
      time_reference: relative
      stamp: end
    imu:
      topic: /imu/data
    extrinsic:
      T_imu_lidar:
      - 0.1
      - 0.0
      - 0.3
      - 0.004476995
      - -0.008668593
      - 0.013127046
      - 0.999866237
    ground_truth:
      path: gt.tum
      format: tum
      frame: imu
  wheeled_open:
    dataset: wheeled
    role: test
    root: data/raw/wheeled_open
    bag: recording
    lidar:
      topic: /velodyne_points
      time_field: time
      time_unit: s
      time_reference: relative
      stamp: end
    imu:
      topic: /imu/data
    extrinsic:
      T_imu_lidar:
      - 0.1
      - 0.0
      - 0.3
      - 0.004476995
      - -0.008668593
      - 0.013127046
      - 0.999866237
    ground_truth:
      path: gt.tum
      format: tum
      frame: imu
  quadruped_train:
    dataset: quadruped
    role: train
    root: data/raw/quadruped_train
    bag: recording
    lidar:
      topic: /ouster/points
      time_field: t
      time_unit: ns
      time_reference: relative
      stamp: start
    imu:
      topic: /ouster/imu
    extrinsic:
      T_imu_lidar:
      - 0.15
      - 0.0
      - 0.12
      - -0.01745224
      - -0.004362645
      - 0.999838177
      - -7.615e-05
    ground_truth:
      path: gt.tum
      format: tum
      frame: imu
  quadruped_terrain:
    dataset: quadruped
    role: test
    root: data/raw/quadruped_terrain
    bag: recording
    lidar:
      topic: /ouster/points
      time_field: t
      time_unit: ns
      time_reference: relative
      stamp: start
    imu:
      topic: /ouster/imu
    extrinsic:
      T_imu_lidar:
      - 0.15
      - 0.0
      - 0.12
      - -0.01745224
      - -0.004362645
      - 0.999838177
      - -7.615e-05
    ground_truth:
      path: gt.tum
      format: tum
      frame: imu
datasets:
  wheeled:
    platform: wheeled
    description: wheeled robot in a garden, VLP-16, 400 Hz IMU
    paper_name: Botanic Garden
    imu_noise:  # the simulated xsens unit's own model (simulation.units.xsens)
      gyro_noise_density: 0.0005
      gyro_random_walk: 2.0e-05
      accel_noise_density: 0.002
      accel_random_walk: 0.0002
      gyro_bias_sigma: 0.0022   # sqrt(fixed^2 + per-sequence^2) = sqrt(0.002^2 + 0.001^2)
      accel_bias_sigma: 0.022
  quadruped:
    platform: legged
    description: trotting quadruped in a forest, Ouster OS1-32 and its 100 Hz IMU
    paper_name: DiTer
    imu_noise:  # the simulated Ouster IMU's own model (simulation.units.ouster_imu)
      gyro_noise_density: 0.00026
      gyro_random_walk: 4.0e-05
      accel_noise_density: 0.0023
      accel_random_walk: 0.0004
      gyro_bias_sigma: 0.0102   # sqrt(0.01^2 + 0.002^2)
      accel_bias_sigma: 0.104   # sqrt(0.1^2 + 0.03^2)
dataset_names:
- wheeled
- quadruped
train:
  epochs: 2  # default 10 (docs/training.md); the tests check the graph's artifacts and bookkeeping, not the models
