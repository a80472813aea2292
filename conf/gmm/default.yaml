# Motion analysis (paper Sec. III-C); see docs/motion.md for each choice.
window_s: 0.2               # motion window dt_w [s], the paper's value
features:                   # descriptor features (kiss_imu.motion.descriptors.FEATURES)
  - gyro_mean_z             # signed yaw rate: left vs right turns
  - gyro_norm_mean          # angular speed: turn sharpness
  - gyro_norm_std           # rotational variation within the window
  - acc_lin_norm_mean       # linear acceleration, gravity removed
  - acc_lin_norm_std        # its variation: vibration, gait impacts
gravity_lowpass_s: 2.0      # moving-average span estimating body gravity [s]
min_samples_per_window: 3   # windows with fewer IMU samples (gaps) are skipped, counted
k_min: 1                    # BIC range of the number of components
k_max: 10
fixed_k: null               # an integer skips BIC
min_component_share: 0.01  # BIC skips K whose smallest component holds < 1% of windows
min_component_windows: 10  # ... or fewer than 10 windows (2 s), and never fewer than a component's parameters (20 here)
covariance_type: full       # full | diag
reg_covar: 1.0e-06          # covariance regularisation (standardised units)
n_init: 3                   # EM restarts per K
max_iter: 300               # EM iterations per restart
tol: 1.0e-04                # EM convergence threshold
seed: 0                     # GMM initialisation seed
beta: 0.999                 # class-balance strength; effective numbers saturate at 1000 windows
hist_bins: 40               # histogram bins per feature for the report
