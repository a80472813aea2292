# Training of the IMU network (docs/training.md). Sized for ~15 s per model on one CPU
# core; the paper trains 30 epochs (epochs: 30) with data_ratio 1.0, 0.6 or 0.2.
epochs: 10                # training epochs (paper: 30); measured: docs/training.md, "Training recipe"
batch_size: 64            # intervals (or segments) per optimisation step (measured, as epochs)
lr: 0.003                 # Adam learning rate (measured, as epochs); the peak under a schedule
lr_schedule: constant     # constant | cosine (annealed towards lr_final_ratio x lr; measured: no gain)
lr_final_ratio: 0.0       # cosine: the share of lr the last step tends to
weight_decay: 0.0         # Adam weight decay
grad_clip: 1.0            # gradient-norm clip (0 = none)
epsilon: 0.001            # weight of the Gaussian-NLL terms (paper eq. 10)
label_anchor: pgo         # interval start states: pgo = PGO node at t_i (default), chain = chained labels (paper)
segment_intervals: 5      # consecutive scan intervals propagated as one sample (1 = paper; 5 measured)
data_ratio: 1.0           # share of each training sequence's labels used (paper: 1.0 / 0.6 / 0.2)
val_fraction: 0.2         # tail share of each training sequence held out for validation
min_intervals: 8          # fewest usable training samples accepted
refresh_every: 0          # re-run PGO + selection with the network every N epochs (0 = keep select's labels)
gravity: 9.81             # gravity magnitude [m/s^2], world z up; must equal pgo.gravity
learned_bias_prior_scale: 1.0  # residual-bias prior of graphs on a learned correction (refresh, learned variants) = turn-on spread x this (docs/math.md)
seed: 0                   # weight init and batch order
threads: 1                # torch CPU threads
device: auto              # auto | cpu | cuda
network:
  context: 50             # IMU samples of left context before each interval
  conv_channels: 32       # causal 1-D convolution channels
  conv_kernel: 5          # convolution kernel length [samples]
  conv_layers: 2          # convolution layers before the GRU
  gru_hidden: 32          # GRU hidden size
  gru_layers: 1           # stacked GRU layers
  gyro_scale: 0.017453292519943295  # rad/s per unit of the gyro correction head (1 deg/s), at least: raised to the unit's gyro_bias_sigma where larger
  acc_scale: 0.1          # m/s^2 per unit of the accelerometer correction head, at least: raised to accel_bias_sigma where larger
  gyro_eta_init: null     # gyro noise density at init [(rad/s)^2/Hz]; null: the dataset's imu_noise (sigma_g^2), raised to the training recordings' in-motion density (pgo.imu_noise: recording)
  acc_eta_init: null      # accelerometer noise density at init [(m/s^2)^2/Hz]; null: sigma_a^2, raised likewise
  gyro_eta_floor: 1.0e-10 # gyro eta lower bound
  acc_eta_floor: 1.0e-08  # accelerometer eta lower bound
  eta_log_range: 12.0     # eta = eta_init * exp(u) + floor, u clipped to +-12
