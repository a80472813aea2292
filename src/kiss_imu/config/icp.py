"""`icp` and `overlap` sections (see docs/icp.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from kiss_imu.config.base import Section


class IcpParams(Section):
    backend: Literal["kiss_icp", "small_gicp"] = Field(
        "kiss_icp", description="registration backend: KISS-ICP (scan-to-map) or small_gicp (scan-to-scan)")
    max_range: float = Field(100.0, gt=0, le=1000, description="points farther than this (m) are dropped")
    min_range: float = Field(0.0, ge=0, le=100, description="points closer than this (m) are dropped (robot body)")
    deskew: Literal["imu", "constant_velocity", "none"] = Field(
        "imu", description="motion-compensate each sweep from its per-point times: with the gyro's rotation and "
                           "the previous relative pose's velocity (imu), KISS-ICP's constant velocity, or not")
    imu_max_gap: float = Field(0.05, gt=0, le=10,
                               description="IMU gap (s) inside a sweep beyond which it is deskewed at constant "
                                           "velocity instead (counted repair)")
    static_speed: float = Field(0.15, ge=0, le=10, description="imu deskew: leading edges slower than this (m/s) "
                                                               "and turning less than static_rate are the static "
                                                               "start, whose mean gyro rate is the bias (a still "
                                                               "16-beam sensor in clutter registers with up to 1 cm "
                                                               "per 0.1 s pair)")
    static_rate: float = Field(0.02, ge=0, le=10, description="imu deskew: static start turn rate bound (rad/s)")
    min_points: int = Field(100, ge=3, le=10_000_000,
                            description="a scan with fewer points in range is not registered (edge flagged)")
    max_speed: float = Field(10.0, gt=0, le=100,
                             description="fastest platform speed (m/s); a faster edge is flagged implausible")
    max_rotation_rate: float = Field(6.0, gt=0, le=50,
                                     description="fastest platform turn rate (rad/s); faster edges are flagged")
    num_threads: int = Field(1, ge=1, le=256,
                             description="registration threads; 1 keeps artifacts byte-identical")
    # KISS-ICP
    voxel_size: float = Field(1.0, gt=0, le=10, description="KISS-ICP map voxel size (m); KISS default max_range/100")
    max_points_per_voxel: int = Field(20, ge=1, le=1000, description="KISS-ICP points kept per map voxel")
    max_iterations: int = Field(500, ge=1, le=10_000, description="KISS-ICP ICP iteration cap")
    convergence_criterion: float = Field(1e-4, gt=0, le=1, description="KISS-ICP stop when the update norm is below")
    initial_threshold: float = Field(2.0, gt=0, le=100, description="KISS-ICP initial adaptive threshold (m)")
    min_motion_th: float = Field(0.1, ge=0, le=10, description="KISS-ICP motion below which the threshold is not updated (m)")
    # small_gicp
    gicp_type: Literal["GICP", "VGICP"] = Field("GICP", description="small_gicp factor: GICP (KD-tree) or VGICP (voxel map)")
    gicp_downsampling: float = Field(0.25, gt=0, le=10, description="small_gicp voxel downsampling resolution (m)")
    gicp_neighbors: int = Field(10, ge=5, le=100, description="small_gicp neighbours for covariance estimation")
    gicp_max_correspondence: float = Field(1.0, gt=0, le=100, description="small_gicp max correspondence distance (m)")
    gicp_voxel_resolution: float = Field(1.0, gt=0, le=10, description="small_gicp VGICP voxel size (m)")
    gicp_max_iterations: int = Field(30, ge=1, le=1000, description="small_gicp iteration cap (not converged -> flagged)")
    # degeneracy indicator (both backends)
    degeneracy_voxel: float = Field(1.0, gt=0, le=10, description="voxel (m) of the points the degeneracy indicator uses")
    degeneracy_neighbors: int = Field(10, ge=5, le=100, description="neighbours per normal for the degeneracy indicator")
    min_degeneracy: float = Field(0.08, ge=0, le=0.34,
                                  description="edges whose degeneracy indicator is below are flagged 'degenerate' (0: off)")
    # per-edge information (point-to-plane, on the degeneracy voxel set; docs/icp.md)
    information_sigma_floor: float = Field(
        0.01, gt=0, le=1,
        description="floor (m) of the point-to-plane residual std that scales each edge's information: "
                    "about a LiDAR's range noise (1 cm), so a near-perfect fit does not give unbounded information")

    @field_validator("deskew", mode="before")
    @classmethod
    def _deskew_bool(cls, v):
        # params.yaml before 'imu' existed said true/false
        return {True: "constant_velocity", False: "none"}.get(v, v) if isinstance(v, bool) else v

    @model_validator(mode="after")
    def _ranges(self) -> "IcpParams":
        if self.min_range >= self.max_range:
            raise ValueError(f"min_range = {self.min_range} must be below max_range = {self.max_range}")
        return self


class RefineParams(Section):
    """The refine stage (its own section, so that editing it reruns only refine and what follows)."""

    enabled: bool = Field(True, description="after the pgo stage, deskew every sweep again with the graph's "
                                            "trajectory, register again and re-solve the graph on those edges; "
                                            "off: the refine stage passes the icp and pgo artifacts through")
    map_warmup_s: float = Field(15.0, ge=0, le=600, description="KISS-ICP's first local map for the refinement "
                                "pass: a backward pass over the first 2 x this many seconds of scans registers "
                                "them from the latest to the first, and the scans of the first this-many seconds, "
                                "at those poses, fill the map the forward pass starts from (docs/icp.md, 'Map "
                                "warm-up'); 0 = start with an empty map")


class OverlapParams(Section):
    voxel_size: float = Field(0.2, gt=0, le=10,
                              description="voxel (m) both scans are reduced to before scoring (paper: 0.04)")
    distance: float = Field(0.3, gt=0, le=10,
                            description="a point overlaps if its nearest neighbour is closer than this (m) (paper: 0.06)")
    max_range: float = Field(100.0, gt=0, le=1000, description="points farther than this (m) are not scored")
