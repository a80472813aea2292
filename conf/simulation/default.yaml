# Shared simulator definitions (the `simulation` section). Dataset presets (conf/dataset/*.yaml)
# add `simulation.sequences`. Keys and ranges: src/kiss_imu/config/sim.py; docs/simulator.md.
scenes:
  garden:   # Botanic-Garden-like: uneven ground, dense trees and bushes, kerbed paths, a few walls
    kind: garden
    ground_spacing_m: 1.0
    margin_m: 30.0
    relief_m: 0.4
    relief_wavelength_m: 40.0
    roughness_m: 0.05
    # Dense enough that objects, not the ground rings (which move with the sensor), dominate
    # KISS-ICP: at 40/60 per ha wheeled pairs came out 3-18 % short (docs/simulator.md, realism).
    trees_per_ha: 200.0
    bushes_per_ha: 600.0
    walls: 4
    kerbs: true
    clearance_m: 2.5
    degenerate_radius_m: 10.0
    open_radius_m: 30.0      # cleared within, thinned over a second 30 m: the dense garden must not anchor ICP there
  forest:   # DiTer-like: rough ground, dense trees and undergrowth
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
  open:     # nearly featureless field: LiDAR registration degenerates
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
  wheeled:  # mostly straight, occasional sharp turns (long-tailed rates)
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
  quadruped:  # trot: 2 Hz stride, touchdown impacts, 0.2 deg total sway, sudden yaw turns
    kind: quadruped
    speed_mps: 1.0           # Spot-class trot; at 0.8 m/s per-pair noise inflated |t_icp| by 10-24 %
    body_height_m: 0.45
    ramp_s: 1.5
    turns_per_min: 4.0
    turn_angle_deg: [40.0, 80.0]
    turn_duration_s: [1.2, 2.0]
    turn_slowdown: 0.6
    meander_deg: 3.0
    gait_hz: 2.0
    bounce_peak_mps2: 8.0
    sway_deg: 0.13           # roll, pitch 0.13 + yaw 0.065 deg std: 0.2 deg total, as a real trot log (RECIPES.md)
    vibration_hz: 13.0
    vibration_acc: 0.8
    vibration_gyro: 0.02
    T_imu_lidar: [0.15, 0.0, 0.12, -0.01745224, -0.004362645, 0.999838177, -0.00007615]
units:
  xsens:    # MTi-class unit of the wheeled robot
    seed: 101
    rate_hz: 400.0
    topic: /imu/data
    frame_id: imu_link
    gyro_noise_density: 5.0e-4
    accel_noise_density: 2.0e-3
    gyro_bias_walk: 2.0e-5
    accel_bias_walk: 2.0e-4
    gyro_bias_fixed_std: 2.0e-3
    accel_bias_fixed_std: 2.0e-2
    gyro_bias_seq_std: 1.0e-3
    accel_bias_seq_std: 1.0e-2
    gyro_scale_std: 2.0e-3
    accel_scale_std: 2.0e-3
    misalignment_std: 1.0e-3
    g_sensitivity_std: 2.0e-5
    gyro_range: 7.85
    accel_range: 98.0
  ouster_imu:  # ICM-20948-class IMU inside the Ouster
    seed: 202
    rate_hz: 100.0
    topic: /ouster/imu
    frame_id: os_imu
    gyro_noise_density: 2.6e-4
    accel_noise_density: 2.3e-3
    gyro_bias_walk: 4.0e-5
    accel_bias_walk: 4.0e-4
    gyro_bias_fixed_std: 1.0e-2
    accel_bias_fixed_std: 1.0e-1
    gyro_bias_seq_std: 2.0e-3
    accel_bias_seq_std: 3.0e-2
    gyro_scale_std: 5.0e-3
    accel_scale_std: 5.0e-3
    misalignment_std: 2.0e-3
    g_sensitivity_std: 5.0e-5
    gyro_range: 8.73
    accel_range: 39.2
lidars:
  vlp16:    # VLP-16-like; 900 columns (0.4 deg) keeps ICP and disk small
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
  os1_32:   # Ouster-OS1-32-like at 512 columns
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
sequences: {}
