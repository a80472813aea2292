# LiDAR odometry (the `icp` section; docs/icp.md, ranges in src/kiss_imu/config/icp.py).
backend: kiss_icp            # kiss_icp (scan-to-map, KISS-ICP's Python API) | small_gicp (scan-to-scan)
max_range: 100.0             # points farther than this are dropped [m]
min_range: 0.0               # points closer than this are dropped (robot body) [m]
deskew: imu                  # imu (gyro rotation + previous edge's velocity) | constant_velocity (KISS-ICP's) | none
imu_max_gap: 0.05            # an IMU gap over this inside a sweep: that sweep at constant velocity (counted) [s]
static_speed: 0.15           # imu deskew: leading edges slower than this [m/s] (a still VLP-16 in clutter: up to 1 cm per pair) ...
static_rate: 0.02            # ... and turning slower than this [rad/s] are the static start (its mean gyro = bias)
min_points: 100              # scans with fewer points in range are not registered; their edge is flagged
max_speed: 10.0              # fastest platform speed [m/s]; faster edges are flagged implausible
max_rotation_rate: 6.0       # fastest platform turn rate [rad/s]; faster edges are flagged implausible
num_threads: 1               # registration threads; 1 keeps the edges byte-identical run to run
# KISS-ICP (its defaults; voxel_size = max_range / 100 as KISS-ICP derives it)
voxel_size: 1.0              # map voxel [m]
max_points_per_voxel: 20     # points kept per map voxel
max_iterations: 500          # ICP iteration cap
convergence_criterion: 1.0e-04  # stop when the update's norm is below
initial_threshold: 2.0       # initial adaptive correspondence threshold [m]
min_motion_th: 0.1           # motion below which the adaptive threshold is not updated [m]
# small_gicp
gicp_type: GICP              # GICP (KD-tree) | VGICP (Gaussian voxel map)
gicp_downsampling: 0.25      # voxel downsampling resolution [m]
gicp_neighbors: 10           # neighbours per covariance
gicp_max_correspondence: 1.0 # max correspondence distance [m]
gicp_voxel_resolution: 1.0   # VGICP voxel [m]
gicp_max_iterations: 30      # iteration cap; not converged -> edge flagged
# degeneracy indicator (both backends)
degeneracy_voxel: 1.0        # voxel of the points the indicator uses [m]
degeneracy_neighbors: 10     # neighbours per normal
min_degeneracy: 0.08         # lower -> edge flagged 'degenerate' (open field 0.045, open stretches of the default 0.11-0.16, rich 0.21-0.30); 0 = off
# per-edge 6x6 information (point-to-plane residuals of the registered pose; docs/icp.md)
information_sigma_floor: 0.01  # floor of the residual std that scales the information [m] (~ range noise)
