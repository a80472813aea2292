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
