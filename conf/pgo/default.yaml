# The pose graph (paper eq. 6) of the pgo, refine and evaluate stages (docs/math.md); the overlap rule is in labels/.
# Information from sensor models (docs/math.md): each ICP edge's registration information, the
# IMU noise model's propagated covariance (datasets.<name>.imu_noise). w1..w4 are dimensionless
# multipliers on them (the paper's fixed-weight ablations); 1 = trust the models.
w_icp: 1.0           # w1, on each ICP edge's information
w_rot: 1.0           # w2, on the IMU rotation information
w_vel: 1.0           # w3, on the IMU velocity information
w_pos: 1.0           # w4, on the IMU position information
integration: midpoint  # IMU step: midpoint (second order) | zoh (eq. 3 as printed); benchmarks/bench_integration.py
icp_fallback_sigma_rot: 0.002    # rad, for ICP edges whose artifact carries no information
icp_fallback_sigma_trans: 0.02   # m
variance_estimation: 3 # rounds of per-recording variance-component estimation (0 = the models as they are; per phase)
icp_errors: scan     # ICP error model: scan (each scan's registration error a state, shared by its two edges) | edge (docs/math.md)
icp_drift: auto      # persistent ICP translation errors as states where the residuals show them (with scan, variance_estimation > 0) | off
icp_coupling: residuals  # ICP rotation-translation coupling: residuals (the recording's own, per recording) | registration
icp_rotation_groups: tilt_yaw  # ICP rotation variance groups: tilt_yaw (yaw about the vertical IMU axis apart) | one
imu_noise: recording # IMU white noise: max(model, the recording's in-motion densities) | model (docs/math.md)
repreintegrate_gyro: 0.001  # rad/s: integrate an IMU factor again once its gyro bias moved this far
repreintegrate_acc: 0.01    # m/s^2: the same for the accelerometer bias
static_speed: 0.05   # m/s: leading edges slower than this (and static_rate) are the static start
static_rate: 0.02    # rad/s
prior_rot: 10000.0   # first node's attitude [1/rad^2]
prior_vel: 100.0     # first node's velocity [s^2/m^2]
prior_pos: 1000000.0 # first node's position [1/m^2]
robust: huber        # none | huber | cauchy, on ICP factors
robust_scale: 3.0    # kernel scale in sigmas
max_iterations: 20   # LM iterations (per window)
rel_tol: 1.0e-6      # LM stops when an iteration lowers the cost by less than this fraction
window: 0            # N_node; 0 = the whole sequence in one solve
window_prior: 100000000.0  # ties each window to the previous one
gravity: 9.81        # m/s^2, world z up
init_duration: 1.0   # s of the start used for gravity alignment
