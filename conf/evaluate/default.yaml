# evaluate: adaptive-PGO evaluation and the paper's metrics (docs/report.md).
rpe_interval_s: 0.2        # RPE interval; each starts from ground-truth pose and velocity (paper: 0.2 s)
drift_horizons_s: [1.0, 5.0, 10.0]  # IMU-only dead-reckoning horizons of the drift metric
max_time_diff_s: 0.01      # largest time difference when associating estimate and ground-truth poses
max_imu_gap_s: 0.05        # RPE/drift intervals spanning a larger IMU gap are skipped (counted)
kappa_r: 1.0               # eq. 11: multiplier on each ICP edge's rotation information, per unit overlap
kappa_p: 1.0               # eq. 11: multiplier on each ICP edge's translation information, per unit overlap
tau_R: 1.0                 # eq. 11: scale of the IMU rotation information (1 = trust the propagated covariance)
tau_v: 1.0                 # eq. 11: scale of the IMU velocity information
tau_p: 1.0                 # eq. 11: scale of the IMU position information
imu_information: full      # full: tau-scaled Sigma^-1, its cross-correlations kept (docs/report.md); block: inverse of each 3x3 block of Sigma
min_variance: 1.0e-12      # eigenvalue floor of propagated covariances before inversion (counted repair)
# Explicit spans belong to their sequence: sequences.<key>.outages: [{start_s, duration_s}] (s after its
# first IMU sample; [] for none) wins over this rule and reruns only that sequence's evaluation.
auto_outages:              # every test (unseen) sequence without explicit spans: one span per equal slot (docs/report.md)
  spans: 2                 # spans per sequence; 0 turns the rule off
  duration_s: 5.0          # length of each span
