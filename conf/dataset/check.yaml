# @package _global_
# Check: a configuration the project never tunes on. Other IMU units (consumer MEMS parts with 5x
# the noise densities, 5x the bias random walk and 5x the turn-on bias of the default data's units,
# at other rates), each platform in the other scene, other seeds. Every accuracy claim made on the
# default data is checked here too (README, docs/report.md): `kiss-imu params dataset=check`.
simulation:
  units:
    consumer_a:   # a BMI088-class part on the wheeled robot, 200 Hz
      seed: 303
      rate_hz: 200.0
      topic: /imu/data
      frame_id: imu_link
      gyro_noise_density: 0.0025
      accel_noise_density: 0.01
      gyro_bias_walk: 1.0e-04
      accel_bias_walk: 0.001
      gyro_bias_fixed_std: 0.01
      accel_bias_fixed_std: 0.1
      gyro_bias_seq_std: 0.005
      accel_bias_seq_std: 0.05
      gyro_scale_std: 0.005
      accel_scale_std: 0.005
      misalignment_std: 0.003
      g_sensitivity_std: 1.0e-04
      gyro_range: 17.4
      accel_range: 156.0
    consumer_b:   # an ICM-20948-class part on the quadruped, 100 Hz
      seed: 404
      rate_hz: 100.0
      topic: /ouster/imu
      frame_id: os_imu
      gyro_noise_density: 0.0013
      accel_noise_density: 0.0115
      gyro_bias_walk: 2.0e-04
      accel_bias_walk: 0.002
      gyro_bias_fixed_std: 0.05
      accel_bias_fixed_std: 0.5
      gyro_bias_seq_std: 0.01
      accel_bias_seq_std: 0.15
      gyro_scale_std: 0.01
      accel_scale_std: 0.01
      misalignment_std: 0.004
      g_sensitivity_std: 2.0e-04
      gyro_range: 17.4
      accel_range: 78.4
  sequences:
    check_wheeled_train:
      scene: forest
      platform: wheeled
      unit: consumer_a
      lidar: vlp16
      seed: 31
      duration_s: 40.0
      format: ros1
    check_wheeled_test:
      scene: forest
      platform: wheeled
      unit: consumer_a
      lidar: vlp16
      seed: 32
      duration_s: 40.0
      format: sqlite3
      motion:
        turns_per_min: 4.0
    check_quadruped_train:
      scene: garden
      platform: quadruped
      unit: consumer_b
      lidar: os1_32
      seed: 41
      duration_s: 40.0
      format: mcap
    check_quadruped_test:
      scene: garden
      platform: quadruped
      unit: consumer_b
      lidar: os1_32
      seed: 42
      duration_s: 40.0
      format: mcap
      motion:
        gait_scale: 1.3
        turns_per_min: 6.0
    check_quadruped_test_s43:  # another realization of check_quadruped_test (seed 43): one decides nothing
      scene: garden
      platform: quadruped
      unit: consumer_b
      lidar: os1_32
      seed: 43
      duration_s: 40.0
      format: mcap
      motion:
        gait_scale: 1.3
        turns_per_min: 6.0
    check_quadruped_test_s44:  # another realization of check_quadruped_test (seed 44): one decides nothing
      scene: garden
      platform: quadruped
      unit: consumer_b
      lidar: os1_32
      seed: 44
      duration_s: 40.0
      format: mcap
      motion:
        gait_scale: 1.3
        turns_per_min: 6.0
    check_quadruped_test_s45:  # another realization of check_quadruped_test (seed 45): one decides nothing
      scene: garden
      platform: quadruped
      unit: consumer_b
      lidar: os1_32
      seed: 45
      duration_s: 40.0
      format: mcap
      motion:
        gait_scale: 1.3
        turns_per_min: 6.0
# Sequence entries as `kiss-imu add` would write them; imu_noise: each unit's own model.
sequences:
  check_wheeled_train:
    bag: recording.bag
    dataset: check_wheeled
    extrinsic:
      T_imu_lidar: [0.1, 0.0, 0.3, 0.004476995, -0.008668593, 0.013127046, 0.999866237]
    ground_truth: {format: tum, frame: imu, path: gt.tum}
    imu: {topic: /imu/data}
    lidar: {stamp: end, time_field: time, time_reference: relative, time_unit: s,
      topic: /velodyne_points}
    role: train
    root: data/raw/check_wheeled_train
  check_wheeled_test:
    bag: recording
    dataset: check_wheeled
    extrinsic:
      T_imu_lidar: [0.1, 0.0, 0.3, 0.004476995, -0.008668593, 0.013127046, 0.999866237]
    ground_truth: {format: tum, frame: imu, path: gt.tum}
    imu: {topic: /imu/data}
    lidar: {stamp: end, time_field: time, time_reference: relative, time_unit: s,
      topic: /velodyne_points}
    role: test
    root: data/raw/check_wheeled_test
  check_quadruped_train:
    bag: recording
    dataset: check_quadruped
    extrinsic:
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
    ground_truth: {format: tum, frame: imu, path: gt.tum}
    imu: {topic: /ouster/imu}
    lidar: {stamp: start, time_field: t, time_reference: relative, time_unit: ns,
      topic: /ouster/points}
    role: train
    root: data/raw/check_quadruped_train
  check_quadruped_test:
    bag: recording
    dataset: check_quadruped
    extrinsic:
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
    ground_truth: {format: tum, frame: imu, path: gt.tum}
    imu: {topic: /ouster/imu}
    lidar: {stamp: start, time_field: t, time_reference: relative, time_unit: ns,
      topic: /ouster/points}
    role: test
    root: data/raw/check_quadruped_test
  check_quadruped_test_s43:
    bag: recording
    dataset: check_quadruped
    extrinsic:
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
    ground_truth: {format: tum, frame: imu, path: gt.tum}
    imu: {topic: /ouster/imu}
    lidar: {stamp: start, time_field: t, time_reference: relative, time_unit: ns,
      topic: /ouster/points}
    role: test
    root: data/raw/check_quadruped_test_s43
  check_quadruped_test_s44:
    bag: recording
    dataset: check_quadruped
    extrinsic:
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
    ground_truth: {format: tum, frame: imu, path: gt.tum}
    imu: {topic: /ouster/imu}
    lidar: {stamp: start, time_field: t, time_reference: relative, time_unit: ns,
      topic: /ouster/points}
    role: test
    root: data/raw/check_quadruped_test_s44
  check_quadruped_test_s45:
    bag: recording
    dataset: check_quadruped
    extrinsic:
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
    ground_truth: {format: tum, frame: imu, path: gt.tum}
    imu: {topic: /ouster/imu}
    lidar: {stamp: start, time_field: t, time_reference: relative, time_unit: ns,
      topic: /ouster/points}
    role: test
    root: data/raw/check_quadruped_test_s45
datasets:
  check_wheeled:
    platform: wheeled
    description: 'check: wheeled robot in a forest, VLP-16, 200 Hz consumer IMU'
    paper_name: Botanic Garden
    imu_noise: {gyro_noise_density: 0.0025, gyro_random_walk: 0.0001, accel_noise_density: 0.01,
      accel_random_walk: 0.001, gyro_bias_sigma: 0.0112, accel_bias_sigma: 0.112}
  check_quadruped:
    platform: legged
    description: 'check: trotting quadruped in a garden, OS1-32, 100 Hz consumer IMU'
    paper_name: DiTer
    imu_noise: {gyro_noise_density: 0.0013, gyro_random_walk: 0.0002, accel_noise_density: 0.0115,
      accel_random_walk: 0.002, gyro_bias_sigma: 0.051, accel_bias_sigma: 0.522}
dataset_names: [check_wheeled, check_quadruped]
