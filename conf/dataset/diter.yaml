# @package _global_
# A DiTer++-like recording set: legged robot with an Ouster LiDAR on /ouster/points and
# the Ouster's internal IMU (about 100 Hz) on /ouster/imu, as ROS2 bags (MCAP or sqlite3;
# ROS1 .bag works the same). Use with `kiss-imu params dataset=diter`.
# YOU MUST FILL IN: `root`, `bag` (the ROS2 bag directory per sequence), T_imu_lidar
# (ouster-ros publishes os_imu -> os_lidar on /tf_static: from_tf_static: true uses it),
# accel_unit (some Ouster bags store acceleration in g: extraction warns if |a| at rest is
# not ~9.81), and ground_truth (or delete it). Check a bag first with `kiss-imu inspect BAG`.
datasets:
  diter:
    platform: legged
    description: quadruped robot, Ouster LiDAR with its internal 100 Hz IMU
    paper_name: DiTer
    # The IMU's noise model (Kalibr imu.yaml quantities). Datasheet values below; better, measure
    # your unit: record it static for 2-3 h and run an Allan-variance tool (e.g. allan_variance_ros
    # or imu_utils): the -1/2 slope read at tau = 1 s gives the noise density, the +1/2 slope at
    # tau = 3 s the random walk. Kalibr's advice holds here too: inflate datasheet values a few
    # times for a unit on a vibrating robot. The graph also rescales the information per
    # recording from its own residuals (docs/math.md), but it starts from these.
    imu_noise:  # the Ouster OS1's internal IMU, an ICM-20948-class MEMS part (its datasheet)
      gyro_noise_density: 2.6e-4     # rad/s/sqrt(Hz) (0.015 deg/s/sqrt(Hz))
      gyro_random_walk: 4.0e-5       # rad/s^2/sqrt(Hz)
      accel_noise_density: 2.3e-3    # m/s^2/sqrt(Hz) (230 ug/sqrt(Hz))
      accel_random_walk: 4.0e-4      # m/s^3/sqrt(Hz)
      gyro_bias_sigma: 0.02          # rad/s: static offsets of 0.005-0.02 rad/s are common on these parts
      accel_bias_sigma: 0.2          # m/s^2
dataset_names:
- diter
sequences:
  diter_seq1:
    dataset: diter
    role: train
    root: data/recordings/diter              # FILL IN: directory holding the recordings
    bag: seq1                                 # FILL IN: ROS2 bag directory (holds metadata.yaml)
    lidar:
      topic: /ouster/points
      # ouster-ros: `t` uint32 ns from the sweep start; header stamp = sweep start. Missing
      # returns are (0, 0, 0) in its organised clouds: drop_zero_points removes them.
      time_field: t
      time_unit: ns
      time_reference: relative
      stamp: start
      min_points: 1000
      drop_zero_points: true
    imu:
      topic: /ouster/imu
      gyro_unit: rad/s
      accel_unit: m/s^2                       # FILL IN: g if your driver publishes g
      gap_warn_s: 0.05
    extrinsic:
      T_imu_lidar: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # ignored while from_tf_static is true
      from_tf_static: true
    ground_truth:
      format: csv                             # FILL IN: tum | kitti | csv | topic
      path: seq1_gt.csv                       # FILL IN: relative to root
      columns: {t: time, x: x, y: y, z: z, qx: qx, qy: qy, qz: qz, qw: qw}
      csv_time_unit: s
      frame: lidar                            # poses of the LiDAR: mapped to the IMU frame
  diter_seq2:
    dataset: diter
    role: test
    root: data/recordings/diter
    bag: seq2
    lidar:
      topic: /ouster/points
      time_field: t
      time_unit: ns
      time_reference: relative
      stamp: start
      min_points: 1000
    imu:
      topic: /ouster/imu
    extrinsic:
      from_tf_static: true
    ground_truth:
      format: csv
      path: seq2_gt.csv
      columns: {t: time}
      frame: lidar
