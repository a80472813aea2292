# @package _global_
# A Botanic-Garden-like recording set (ROS1 bags): wheeled robot, Velodyne VLP-16 on
# /velodyne_points, 400 Hz IMU on /imu/data. Use with `kiss-imu params dataset=botanic_garden`.
# YOU MUST FILL IN: `root` (where your bags are), `bag` (file name per sequence), the
# extrinsic T_imu_lidar from the dataset's calibration files (or from_tf_static: true if
# your bags carry /tf_static), and ground_truth (or delete it: only evaluation needs it).
# Run `kiss-imu inspect BAG` to check topics, rates and the cloud's point-time field.
# Sequence keys below are examples; add one entry per bag, at least one with role: train.
datasets:
  botanic_garden:
    platform: wheeled
    description: wheeled robot in a botanic garden, VLP-16 and a 400 Hz IMU (ROS1 bags)
    paper_name: Botanic Garden
    # The IMU's noise model (Kalibr imu.yaml quantities). Datasheet values below; better, measure
    # your unit: record it static for 2-3 h and run an Allan-variance tool (e.g. allan_variance_ros
    # or imu_utils): the -1/2 slope read at tau = 1 s gives the noise density, the +1/2 slope at
    # tau = 3 s the random walk. Kalibr's advice holds here too: inflate datasheet values a few
    # times for a unit on a vibrating robot. The graph also rescales the information per
    # recording from its own residuals (docs/math.md), but it starts from these.
    imu_noise:  # Xsens MTi-680G datasheet: gyro 0.007 deg/s/sqrt(Hz), in-run bias 8 deg/h; accel 60 ug/sqrt(Hz)
      gyro_noise_density: 1.22e-4    # rad/s/sqrt(Hz)
      gyro_random_walk: 2.0e-5       # rad/s^2/sqrt(Hz) (not on the datasheet: a MTi-class value)
      accel_noise_density: 5.9e-4    # m/s^2/sqrt(Hz)
      accel_random_walk: 1.0e-4      # m/s^3/sqrt(Hz) (not on the datasheet: a MTi-class value)
      gyro_bias_sigma: 0.003         # rad/s, turn-on spread
      accel_bias_sigma: 0.05         # m/s^2
dataset_names:
- botanic_garden
sequences:
  bg_1005_00:
    dataset: botanic_garden
    role: train
    root: data/recordings/botanic_garden    # FILL IN: directory holding the bags
    bag: 1005_00.bag                         # FILL IN: bag file (or a directory of split .bag files)
    lidar:
      topic: /velodyne_points
      # velodyne_pointcloud: `time` float32 seconds. Drivers differ on the stamp: negative
      # offsets from a stamp at the sweep end, or positive offsets from a stamp at its start.
      # `kiss-imu inspect` shows the field; set stamp to match your driver.
      time_field: time
      time_unit: s
      time_reference: relative
      stamp: start
      min_points: 1000
    imu:
      topic: /imu/data
      gyro_unit: rad/s
      accel_unit: m/s^2
      gap_warn_s: 0.01                       # 4 missed samples at 400 Hz
    extrinsic:
      # FILL IN: pose of the LiDAR in the IMU frame (x y z qx qy qz qw or 16 numbers row-major).
      T_imu_lidar: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
      from_tf_static: false
    ground_truth:
      format: tum                            # FILL IN: tum | kitti | csv | topic
      path: 1005_00_gt.txt                   # FILL IN: relative to root
      frame: imu                             # which sensor's pose the file gives: imu | lidar
  bg_1006_01:
    dataset: botanic_garden
    role: test
    root: data/recordings/botanic_garden
    bag: 1006_01.bag
    lidar:
      topic: /velodyne_points
      time_field: time
      time_unit: s
      time_reference: relative
      stamp: start
      min_points: 1000
    imu:
      topic: /imu/data
      gap_warn_s: 0.01
    extrinsic:
      T_imu_lidar: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    ground_truth:
      format: tum
      path: 1006_01_gt.txt
      frame: imu
    # outages: [{start_s: 20.0, duration_s: 5.0}]  # optional LiDAR outages ([] for none); absent: evaluate.auto_outages
