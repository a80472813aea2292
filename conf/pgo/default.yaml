# Fixed-weight pose graph (paper eq. 6) and pseudo-label selection (docs/math.md).
# Information weights: Omega_ICP = w_icp I6, Omega_IMU = diag(w_rot I3, w_vel I3, w_pos I3).
w_icp: 1000.0        # w1, ICP between-pose [1/rad^2, 1/m^2] (~3 cm per pair)
w_rot: 10000.0       # w2, IMU rotation [1/rad^2] (~0.6 deg per interval, raw gyro bias included)
w_vel: 100.0         # w3, IMU velocity [s^2/m^2] (~0.1 m/s per interval)
w_pos: 1000.0        # w4, IMU position [1/m^2] (~3 cm per interval)
prior_rot: 10000.0   # first node's attitude [1/rad^2]
prior_vel: 100.0     # first node's velocity [s^2/m^2]
prior_pos: 1000000.0 # first node's position [1/m^2]
robust: none         # none | huber | cauchy
robust_scale: 3.0    # kernel scale in sigmas
max_iterations: 20   # LM iterations (per window)
rel_tol: 1.0e-6      # LM stops when an iteration lowers the cost by less than this fraction
window: 0            # N_node; 0 = the whole sequence in one solve
window_prior: 100000000.0  # ties each window to the previous one
gravity: 9.81        # m/s^2, world z up
init_duration: 1.0   # s of the start used for gravity alignment
deskew_overlap: true # select: deskew scans with each candidate's motion before scoring
selection_z: 2.0     # select: ICP must lead PGO's overlap by this many standard errors (0 = plain comparison)
