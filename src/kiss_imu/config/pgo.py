"""`pgo` section: the pose graph (paper eq. 6) of the pgo, refine and evaluate stages (docs/math.md).

Only settings of the graph itself live here: every pgo and refine stage depends on the whole
section, so a setting that only the select stage or the learned variants read belongs to
`labels` or `train`, where changing it reruns only the stages it affects."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from kiss_imu.config.base import Section, reject_moved


# Keys that left this section, and where they went: a params.yaml written before gets an error naming
# the new place, not a generic unknown-key error.
MOVED = {"selection_z": "labels.selection_z", "deskew_overlap": "labels.deskew_overlap",
         "learned_bias_prior_scale": "train.learned_bias_prior_scale"}


class PgoParams(Section):
    # The paper's w1..w4: dimensionless multipliers on information from sensor models
    # (docs/math.md): each ICP edge's registration information, the IMU noise model's
    # propagated covariance (datasets.<name>.imu_noise).
    w_icp: float = Field(1.0, gt=0, le=1e6, description="w1: multiplier on each ICP edge's information")
    w_rot: float = Field(1.0, gt=0, le=1e6, description="w2: multiplier on the IMU rotation information")
    w_vel: float = Field(1.0, gt=0, le=1e6, description="w3: multiplier on the IMU velocity information")
    w_pos: float = Field(1.0, gt=0, le=1e6, description="w4: multiplier on the IMU position information")
    integration: Literal["midpoint", "zoh"] = Field(
        "midpoint", description="IMU step: midpoint (interpolated samples, second order) or zoh (eq. 3 as printed)")
    icp_fallback_sigma_rot: float = Field(2e-3, gt=0, le=1.0, description="ICP rotation sigma [rad] for edges "
                                          "whose artifact carries no registration information")
    icp_fallback_sigma_trans: float = Field(2e-2, gt=0, le=10.0, description="ICP translation sigma [m] for such edges")
    variance_estimation: int = Field(3, ge=0, le=20, description="rounds of variance-component estimation: per "
                                     "recording, rescale the ICP rotation and translation information so that "
                                     "their residuals match their redundancy (0 = use the models as they are)")
    icp_errors: Literal["scan", "edge"] = Field(
        "scan", description="error model of the ICP edges: 'scan' = each scan's registration error is a state (a "
        "scan-error factor per node) that the two edges meeting there share with opposite signs, plus each edge's "
        "own; 'edge' = independent per edge (docs/math.md, 'Scan errors')")
    icp_drift: Literal["auto", "off"] = Field(
        "auto", description="persistent ICP translation errors (with icp_errors: scan and variance_estimation > 0): "
        "'auto' = where the "
        "recording's residuals correlate beyond lag one, each edge's persistent part is a state, a first-order "
        "Gauss-Markov process along the chain (docs/math.md, 'Persistent edge errors'); 'off' = none")
    icp_coupling: Literal["residuals", "registration"] = Field(
        "residuals", description="rotation-translation coupling of the ICP information (with variance_estimation > "
        "0): 'residuals' = the correlation between the rotation and translation rows of the recording's own "
        "whitened ICP residuals (independent-edge graph), put into every edge's information; 'registration' = the "
        "registration Hessian's as it is (docs/math.md, 'Rotation-translation coupling')")
    icp_rotation_groups: Literal["tilt_yaw", "one"] = Field(
        "tilt_yaw", description="variance groups of the ICP rotation: 'tilt_yaw' = rotation about the IMU axis "
        "closest to the vertical (yaw) scaled apart from the other two (tilt: a sparse LiDAR's rings lock roll and "
        "pitch to the ground); 'one' = one rotation scale (docs/math.md, 'Information from sensor models')")
    imu_noise: Literal["recording", "model"] = Field(
        "recording", description="IMU white-noise densities of fixed-weight graphs: 'recording' = the larger of the "
        "dataset's model and what the recording's IMU measures in motion above one LiDAR interval's band "
        "(vibration, impacts; imu/in_motion.py); 'model' = datasets.<name>.imu_noise as it is")
    repreintegrate_gyro: float = Field(1e-3, gt=0, le=1.0, description="integrate an IMU factor again when its gyro "
                                       "bias estimate moved this far [rad/s] from the one it was integrated with")
    repreintegrate_acc: float = Field(1e-2, gt=0, le=10.0, description="the same for the accelerometer bias [m/s^2]")
    static_speed: float = Field(0.05, gt=0, le=1.0, description="a leading edge with ICP motion below this [m/s] and "
                                "static_rate counts as the static start (gravity and the gyro bias prior)")
    static_rate: float = Field(0.02, gt=0, le=1.0, description="rotation rate bound of the static start [rad/s]")
    # Prior on the first node (fixes the gauge: position, yaw; anchors the gravity-aligned attitude).
    prior_rot: float = Field(1e4, gt=0, le=1e14, description="prior information on the first node's yaw [1/rad^2]; roll and pitch get "
                             "(gravity / the unit's accel turn-on spread)^2, at most this")
    prior_vel: float = Field(1e2, gt=0, le=1e14, description="prior information on the first node's velocity [s^2/m^2]")
    prior_pos: float = Field(1e6, gt=0, le=1e14, description="prior information on the first node's position [1/m^2]")
    robust: Literal["none", "huber", "cauchy"] = Field("huber", description="robust kernel on ICP factors")
    robust_scale: float = Field(3.0, gt=0, le=1e3, description="robust kernel scale, in whitened residual units (sigmas)")
    max_iterations: int = Field(20, ge=1, le=1000, description="Levenberg-Marquardt iteration cap (per window)")
    # 1e-6: on bench_pgo's robot chains LM then stops at the optimum (4 iterations at 10k nodes, per-edge
    # relative translations within 5e-9 m of a 1e-14 solve); on its tumbling stress chain the far end
    # keeps creeping along a drift valley below that, per-edge within 1.2e-4 m (docs/math.md, "Measured").
    rel_tol: float = Field(1e-6, gt=0, lt=1, description="LM stops once an iteration lowers the cost by less than this fraction")
    window: int = Field(0, ge=0, le=10_000_000,
                        description="N_node: solve windows of this many nodes sharing a boundary node; 0 = whole sequence")
    window_prior: float = Field(1e8, gt=0, le=1e14,
                                description="information of the prior tying a window's first node to the previous window")
    gravity: float = Field(9.81, gt=0, le=20, description="gravity magnitude [m/s^2]; world z up")
    init_duration: float = Field(1.0, gt=0, le=60, description="seconds at the start used to align the attitude with gravity")

    @model_validator(mode="before")
    @classmethod
    def _moved(cls, data):
        return reject_moved("pgo", data, MOVED, "move it there (it is not a setting of the pose graph; conf/ shows "
                            "the layout)")

    @field_validator("window")
    @classmethod
    def _window(cls, v: int) -> int:
        if v == 1:
            raise ValueError("window = 1: expected 0 (whole sequence) or >= 2 nodes")
        return v

    @model_validator(mode="after")
    def _window_without_scan_errors(self) -> "PgoParams":
        if self.window and self.icp_errors == "scan":
            raise ValueError(f"window = {self.window} with icp_errors = 'scan': windowed solves do not support scan "
                             "errors; expected window: 0 or icp_errors: edge")
        return self
