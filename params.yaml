# KISS-IMU parameters: the file you edit. dvc.yaml reads it; `dvc repro` reruns only the
# stages whose entries changed. Composed from conf/ by:
#   kiss-imu params dataset=sim
# Edit freely; `kiss-imu validate` checks it, and every stage validates it on load.
simulation:
  scenes:
    garden:
      kind: garden
      ground_spacing_m: 1.0
      margin_m: 30.0
      relief_m: 0.4
      relief_wavelength_m: 40.0
      roughness_m: 0.05
      trees_per_ha: 200.0
      bushes_per_ha: 600.0
      walls: 4
      kerbs: true
      clearance_m: 2.5
      degenerate_radius_m: 10.0
      open_radius_m: 30.0
    forest:
      kind: forest
      ground_spacing_m: 1.0
      margin_m: 25.0
      relief_m: 0.8
      relief_wavelength_m: 25.0
      roughness_m: 0.12
      trees_per_ha: 500.0
      bushes_per_ha: 600.0
      walls: 0
      kerbs: false
      clearance_m: 2.0
      degenerate_radius_m: 10.0
      open_radius_m: 20.0
    open:
      kind: open
      ground_spacing_m: 2.0
      margin_m: 30.0
      relief_m: 0.15
      relief_wavelength_m: 60.0
      roughness_m: 0.02
      trees_per_ha: 0.0
      bushes_per_ha: 0.0
      walls: 0
      kerbs: false
      clearance_m: 2.5
      degenerate_radius_m: 10.0
      open_radius_m: 20.0
  platforms:
    wheeled:
      kind: wheeled
      speed_mps: 1.5
      body_height_m: 0.6
      ramp_s: 2.0
      turns_per_min: 2.0
      turn_angle_deg: [60.0, 100.0]
      turn_duration_s: [2.5, 4.0]
      turn_slowdown: 0.5
      meander_deg: 4.0
      gait_hz: 0.0
      bounce_peak_mps2: 0.0
      sway_deg: 0.0
      vibration_hz: 25.0
      vibration_acc: 0.15
      vibration_gyro: 0.003
      T_imu_lidar: [0.1, 0.0, 0.3, 0.004476995, -0.008668593, 0.013127046, 0.999866237]
    quadruped:
      kind: quadruped
      speed_mps: 1.0
      body_height_m: 0.45
      ramp_s: 1.5
      turns_per_min: 4.0
      turn_angle_deg: [40.0, 80.0]
      turn_duration_s: [1.2, 2.0]
      turn_slowdown: 0.6
      meander_deg: 3.0
      gait_hz: 2.0
      bounce_peak_mps2: 8.0
      sway_deg: 0.13
      vibration_hz: 13.0
      vibration_acc: 0.8
      vibration_gyro: 0.02
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
  units:
    xsens:
      seed: 101
      rate_hz: 400.0
      topic: /imu/data
      frame_id: imu_link
      gyro_noise_density: 0.0005
      accel_noise_density: 0.002
      gyro_bias_walk: 2.0e-05
      accel_bias_walk: 0.0002
      gyro_bias_fixed_std: 0.002
      accel_bias_fixed_std: 0.02
      gyro_bias_seq_std: 0.001
      accel_bias_seq_std: 0.01
      gyro_scale_std: 0.002
      accel_scale_std: 0.002
      misalignment_std: 0.001
      g_sensitivity_std: 2.0e-05
      gyro_range: 7.85
      accel_range: 98.0
    ouster_imu:
      seed: 202
      rate_hz: 100.0
      topic: /ouster/imu
      frame_id: os_imu
      gyro_noise_density: 0.00026
      accel_noise_density: 0.0023
      gyro_bias_walk: 4.0e-05
      accel_bias_walk: 0.0004
      gyro_bias_fixed_std: 0.01
      accel_bias_fixed_std: 0.1
      gyro_bias_seq_std: 0.002
      accel_bias_seq_std: 0.03
      gyro_scale_std: 0.005
      accel_scale_std: 0.005
      misalignment_std: 0.002
      g_sensitivity_std: 5.0e-05
      gyro_range: 8.73
      accel_range: 39.2
  lidars:
    vlp16:
      layout: velodyne
      topic: /velodyne_points
      frame_id: velodyne
      beams: 16
      vfov_deg: [-15.0, 15.0]
      columns: 900
      rate_hz: 10.0
      min_range_m: 0.5
      max_range_m: 100.0
      range_noise_m: 0.02
      dropout: 0.02
      point_step: 22
    os1_32:
      layout: ouster
      topic: /ouster/points
      frame_id: os_sensor
      beams: 32
      vfov_deg: [-22.5, 22.5]
      columns: 512
      rate_hz: 10.0
      min_range_m: 0.5
      max_range_m: 120.0
      range_noise_m: 0.03
      dropout: 0.05
      point_step: 48
  sequences:
    wheeled_train:
      scene: garden
      platform: wheeled
      unit: xsens
      lidar: vlp16
      seed: 11
      duration_s: 60.0
      format: ros1
    wheeled_turns:
      scene: garden
      platform: wheeled
      unit: xsens
      lidar: vlp16
      seed: 12
      duration_s: 40.0
      format: mcap
      motion:
        turns_per_min: 5.0
        turn_angle_deg: [80.0, 130.0]
        turn_duration_s: [2.0, 3.0]
    wheeled_open:
      scene: garden
      platform: wheeled
      unit: xsens
      lidar: vlp16
      seed: 13
      duration_s: 40.0
      format: sqlite3
      motion:
        turns_per_min: 1.0
      degenerate_s: [30.0, 40.0]
    quadruped_train:
      scene: forest
      platform: quadruped
      unit: ouster_imu
      lidar: os1_32
      seed: 21
      duration_s: 60.0
      format: mcap
    quadruped_aggressive:
      scene: forest
      platform: quadruped
      unit: ouster_imu
      lidar: os1_32
      seed: 22
      duration_s: 40.0
      format: mcap
      motion:
        gait_scale: 1.6
        turns_per_min: 8.0
        turn_duration_s: [0.8, 1.2]
    quadruped_terrain:
      scene: garden
      platform: quadruped
      unit: ouster_imu
      lidar: os1_32
      seed: 23
      duration_s: 40.0
      format: mcap
      motion:
        turns_per_min: 1.0
      degenerate_s: [34.0, 40.0]
icp:
  backend: kiss_icp
  max_range: 100.0
  min_range: 0.0
  deskew: imu
  imu_max_gap: 0.05
  static_speed: 0.15
  static_rate: 0.02
  min_points: 100
  max_speed: 10.0
  max_rotation_rate: 6.0
  num_threads: 1
  voxel_size: 1.0
  max_points_per_voxel: 20
  max_iterations: 500
  convergence_criterion: 0.0001
  initial_threshold: 2.0
  min_motion_th: 0.1
  gicp_type: GICP
  gicp_downsampling: 0.25
  gicp_neighbors: 10
  gicp_max_correspondence: 1.0
  gicp_voxel_resolution: 1.0
  gicp_max_iterations: 30
  degeneracy_voxel: 1.0
  degeneracy_neighbors: 10
  min_degeneracy: 0.08
  information_sigma_floor: 0.01
overlap:
  voxel_size: 0.2
  distance: 0.3
  max_range: 100.0
refine:
  enabled: true
  map_warmup_s: 15.0
pgo:
  w_icp: 1.0
  w_rot: 1.0
  w_vel: 1.0
  w_pos: 1.0
  integration: midpoint
  icp_fallback_sigma_rot: 0.002
  icp_fallback_sigma_trans: 0.02
  variance_estimation: 3
  icp_errors: scan
  icp_drift: auto
  icp_coupling: residuals
  icp_rotation_groups: tilt_yaw
  imu_noise: recording
  repreintegrate_gyro: 0.001
  repreintegrate_acc: 0.01
  static_speed: 0.05
  static_rate: 0.02
  prior_rot: 10000.0
  prior_vel: 100.0
  prior_pos: 1000000.0
  robust: huber
  robust_scale: 3.0
  max_iterations: 20
  rel_tol: 1.0e-06
  window: 0
  window_prior: 100000000.0
  gravity: 9.81
  init_duration: 1.0
labels:
  source: pgo
  deskew_overlap: true
  selection_z: 2.0
gmm:
  window_s: 0.2
  features: [gyro_mean_z, gyro_norm_mean, gyro_norm_std, acc_lin_norm_mean, acc_lin_norm_std]
  gravity_lowpass_s: 2.0
  min_samples_per_window: 3
  k_min: 1
  k_max: 10
  fixed_k: null
  min_component_share: 0.01
  min_component_windows: 10
  covariance_type: full
  reg_covar: 1.0e-06
  n_init: 3
  max_iter: 300
  tol: 0.0001
  seed: 0
  beta: 0.999
  hist_bins: 40
train:
  epochs: 10
  batch_size: 64
  lr: 0.003
  lr_schedule: constant
  lr_final_ratio: 0.0
  weight_decay: 0.0
  grad_clip: 1.0
  epsilon: 0.001
  label_anchor: pgo
  segment_intervals: 5
  data_ratio: 1.0
  val_fraction: 0.2
  min_intervals: 8
  refresh_every: 0
  gravity: 9.81
  learned_bias_prior_scale: 1.0
  seed: 0
  threads: 1
  device: auto
  network:
    context: 50
    conv_channels: 32
    conv_kernel: 5
    conv_layers: 2
    gru_hidden: 32
    gru_layers: 1
    gyro_scale: 0.017453292519943295
    acc_scale: 0.1
    gyro_eta_init: null
    acc_eta_init: null
    gyro_eta_floor: 1.0e-10
    acc_eta_floor: 1.0e-08
    eta_log_range: 12.0
evaluate:
  rpe_interval_s: 0.2
  drift_horizons_s: [1.0, 5.0, 10.0]
  max_time_diff_s: 0.01
  max_imu_gap_s: 0.05
  kappa_r: 1.0
  kappa_p: 1.0
  tau_R: 1.0
  tau_v: 1.0
  tau_p: 1.0
  imu_information: full
  min_variance: 1.0e-12
  auto_outages:
    spans: 2
    duration_s: 5.0
report:
  title: KISS-IMU evaluation report
  max_plot_points: 1500
  ttest_pairs:
  - [lidar_only, baseline]
  - [lidar_only, full]
  - [baseline, full]
  - [plain, gmm]
  - [gmm, full]
  - [adaptive, full]
  significance: 0.05
  rpe_tolerance: 0.015
scaling:
  default:
    cpus: 1
    memory_gb: 2
  resources:
    simulate:
      cpus: 1
      memory_gb: 2
    extract:
      cpus: 1
      memory_gb: 2
    icp:
      cpus: 2
      memory_gb: 2
    pgo:
      cpus: 1
      memory_gb: 2
    refine:
      cpus: 2
      memory_gb: 2
    select:
      cpus: 1
      memory_gb: 2
    gmm:
      cpus: 1
      memory_gb: 2
    motion:
      cpus: 1
      memory_gb: 2
    train:
      cpus: 1
      memory_gb: 4
    evaluate:
      cpus: 1
      memory_gb: 2
    report:
      cpus: 1
      memory_gb: 2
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
      T_imu_lidar: [0.1, 0.0, 0.3, 0.004476995, -0.008668593, 0.013127046, 0.999866237]
    ground_truth:
      path: gt.tum
      format: tum
      frame: imu
  wheeled_turns:
    dataset: wheeled
    role: test
    root: data/raw/wheeled_turns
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
      T_imu_lidar: [0.1, 0.0, 0.3, 0.004476995, -0.008668593, 0.013127046, 0.999866237]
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
      T_imu_lidar: [0.1, 0.0, 0.3, 0.004476995, -0.008668593, 0.013127046, 0.999866237]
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
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
    ground_truth:
      path: gt.tum
      format: tum
      frame: imu
  quadruped_aggressive:
    dataset: quadruped
    role: test
    root: data/raw/quadruped_aggressive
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
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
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
      T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -7.615e-05]
    ground_truth:
      path: gt.tum
      format: tum
      frame: imu
datasets:
  wheeled:
    platform: wheeled
    description: wheeled robot in a garden, VLP-16, 400 Hz IMU
    paper_name: Botanic Garden
    imu_noise:
      gyro_noise_density: 0.0005
      gyro_random_walk: 2.0e-05
      accel_noise_density: 0.002
      accel_random_walk: 0.0002
      gyro_bias_sigma: 0.0022
      accel_bias_sigma: 0.022
  quadruped:
    platform: legged
    description: trotting quadruped in a forest, Ouster OS1-32 and its 100 Hz IMU
    paper_name: DiTer
    imu_noise:
      gyro_noise_density: 0.00026
      gyro_random_walk: 4.0e-05
      accel_noise_density: 0.0023
      accel_random_walk: 0.0004
      gyro_bias_sigma: 0.0102
      accel_bias_sigma: 0.104
dataset_names: [wheeled, quadruped]
trained_variants: [plain, gmm, supervised]
variants: [lidar_only, baseline, plain, gmm, adaptive, full, supervised]
