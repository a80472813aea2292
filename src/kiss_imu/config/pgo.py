"""`pgo` section: the fixed-weight pose graph (paper eq. 6) and pseudo-label selection (docs/math.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from kiss_imu.config.base import Section


class PgoParams(Section):
    # Fixed information weights of the training-time graph (paper: Omega = w I).
    w_icp: float = Field(1e3, gt=0, le=1e12, description="w1: ICP between-pose information (rot and trans) [1/rad^2, 1/m^2]")
    w_rot: float = Field(1e4, gt=0, le=1e12, description="w2: IMU rotation information [1/rad^2]")
    w_vel: float = Field(1e2, gt=0, le=1e12, description="w3: IMU velocity information [s^2/m^2]")
    w_pos: float = Field(1e3, gt=0, le=1e12, description="w4: IMU position information [1/m^2]")
    # Prior on the first node (fixes the gauge: position, yaw; anchors the gravity-aligned attitude).
    prior_rot: float = Field(1e4, gt=0, le=1e14, description="prior information on the first node's attitude [1/rad^2]")
    prior_vel: float = Field(1e2, gt=0, le=1e14, description="prior information on the first node's velocity [s^2/m^2]")
    prior_pos: float = Field(1e6, gt=0, le=1e14, description="prior information on the first node's position [1/m^2]")
    robust: Literal["none", "huber", "cauchy"] = Field("none", description="robust kernel on ICP and IMU factors")
    robust_scale: float = Field(3.0, gt=0, le=1e3, description="robust kernel scale, in whitened residual units (sigmas)")
    max_iterations: int = Field(20, ge=1, le=1000, description="Levenberg-Marquardt iteration cap (per window)")
    # 1e-6: per-edge relative poses within ~1e-6 m of the fully converged graph (bench_pgo);
    # a long chain's far end keeps creeping along its drift valley below that.
    rel_tol: float = Field(1e-6, gt=0, lt=1, description="LM stops once an iteration lowers the cost by less than this fraction")
    window: int = Field(0, ge=0, le=10_000_000,
                        description="N_node: solve windows of this many nodes sharing a boundary node; 0 = whole sequence")
    window_prior: float = Field(1e8, gt=0, le=1e14,
                                description="information of the prior tying a window's first node to the previous window")
    gravity: float = Field(9.81, gt=0, le=20, description="gravity magnitude [m/s^2]; world z up")
    init_duration: float = Field(1.0, gt=0, le=60, description="seconds at the start used to align the attitude with gravity")
    # select stage
    deskew_overlap: bool = Field(True, description="select: deskew both scans with each candidate's motion before scoring overlap")
    selection_z: float = Field(2.0, ge=0, le=10, description="select: ICP's overlap must beat PGO's by this many standard "
                               "errors, else PGO is chosen (0 = the paper's plain comparison)")

    @field_validator("window")
    @classmethod
    def _window(cls, v: int) -> int:
        if v == 1:
            raise ValueError("window = 1: expected 0 (whole sequence) or >= 2 nodes")
        return v
