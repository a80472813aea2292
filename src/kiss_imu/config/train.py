"""`train` section: the IMU network (`train.network`) and the training stage.

Defaults are sized so that one default training run takes about half a minute on one
CPU core (the whole pipeline trains six models). The paper's settings are 30 epochs and
train-data ratios of 1.0, 0.6 and 0.2; see docs/training.md.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from kiss_imu.config.base import Section


class NetworkParams(Section):
    """CNN-GRU encoder over raw IMU samples (paper Fig. 3); saved with the weights."""

    context: int = Field(50, ge=0, le=2000,
                         description="IMU samples of left context the encoder sees before each interval")
    conv_channels: int = Field(32, ge=4, le=512, description="channels of each causal 1-D convolution")
    conv_kernel: int = Field(5, ge=1, le=63, description="kernel length (samples) of the causal convolutions")
    conv_layers: int = Field(2, ge=1, le=8, description="number of causal convolution layers before the GRU")
    gru_hidden: int = Field(32, ge=4, le=512, description="GRU hidden size")
    gru_layers: int = Field(1, ge=1, le=4, description="stacked GRU layers")
    gyro_scale: float = Field(math.radians(1.0), gt=0, le=1.0,
                              description="rad/s per unit of the gyro correction head, at least (AirIMU-like: 1 deg/s); "
                              "the train stage raises it to the dataset unit's gyro_bias_sigma where that is larger")
    acc_scale: float = Field(0.1, gt=0, le=10.0,
                             description="m/s^2 per unit of the accelerometer correction head, at least (0.1 m/s^2); "
                             "the train stage raises it to the dataset unit's accel_bias_sigma where that is larger")
    gyro_eta_init: float | None = Field(None, gt=0, le=1.0,
                                        description="gyro noise density eta at init, (rad/s)^2/Hz; variance = eta/dt; "
                                        "null: the dataset's noise model's gyro_noise_density^2, raised to the training recordings' "
                                        "in-motion density where pgo.imu_noise is recording")
    acc_eta_init: float | None = Field(None, gt=0, le=100.0,
                                       description="accelerometer noise density eta at init, (m/s^2)^2/Hz; null: "
                                       "accel_noise_density^2 of the dataset's noise model, raised as the gyro's")
    gyro_eta_floor: float = Field(1e-10, gt=0, le=1e-2, description="lower bound of the gyro eta, (rad/s)^2/Hz")
    acc_eta_floor: float = Field(1e-8, gt=0, le=1.0, description="lower bound of the accelerometer eta, (m/s^2)^2/Hz")
    eta_log_range: float = Field(12.0, gt=0, le=30.0,
                                 description="eta = eta_init * exp(u) + floor with u clipped to +-this")


class TrainParams(Section):
    epochs: int = Field(10, ge=1, le=1000, description="training epochs (paper: 30)")
    batch_size: int = Field(64, ge=1, le=65536, description="intervals (or segments) per optimisation step")
    lr: float = Field(3e-3, gt=0, le=1.0, description="Adam learning rate (the peak, under a schedule)")
    lr_schedule: Literal["constant", "cosine"] = Field(
        "constant", description="constant = lr at every step; cosine = lr annealed over the run's steps "
        "towards lr_final_ratio x lr (half a cosine, per step)")
    lr_final_ratio: float = Field(0.0, ge=0, le=1.0, description="cosine: the lr the last step tends to, as a share of lr")
    weight_decay: float = Field(0.0, ge=0, le=1.0, description="Adam weight decay")
    grad_clip: float = Field(1.0, ge=0, le=1e6, description="gradient-norm clip (0 = none)")
    epsilon: float = Field(1e-3, ge=0, le=100.0,
                           description="weight of the Gaussian-NLL terms (paper eq. 10's epsilon)")
    label_anchor: Literal["chain", "pgo"] = Field(
        "pgo", description="interval start states: chain = labels chained (paper), pgo = the PGO node at t_i")
    segment_intervals: int = Field(5, ge=1, le=50,
                                   description="consecutive scan intervals propagated as one segment (1 = paper)")
    data_ratio: float = Field(1.0, gt=0, le=1.0,
                              description="share of each training sequence's labels used (paper: 1.0, 0.6, 0.2)")
    val_fraction: float = Field(0.2, ge=0, lt=0.9,
                                description="tail share of each training sequence held out for validation")
    min_intervals: int = Field(8, ge=1, le=10**7, description="fewest usable training intervals accepted")
    refresh_every: int = Field(0, ge=0, le=1000,
                               description="re-run PGO + overlap selection with the network every N epochs (0 = never)")
    gravity: float = Field(9.81, gt=0, le=30.0, description="gravity magnitude, m/s^2; world z is up")
    learned_bias_prior_scale: float = Field(1.0, gt=0, le=10.0, description="graphs with a learned IMU correction "
                                            "(training-time refresh, learned variants in evaluate): the residual bias's "
                                            "prior is the unit's turn-on spread times this")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of weight init and batch order")
    threads: int = Field(1, ge=1, le=256, description="torch CPU threads (the pipeline shares few cores)")
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto = cuda when available")
    network: NetworkParams = Field(default_factory=NetworkParams)
