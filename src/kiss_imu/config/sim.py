"""`simulation`: the embedded default data (scenes, platforms, IMU units, LiDAR models, sequences).

Shared definitions (`scenes`, `platforms`, `units`, `lidars`) are referenced by name from
`sequences.<seq>`; a sim sequence depends on its own entry plus the four named entries.
Names are checked here so a typo fails before any work, naming the key.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from kiss_imu.config.base import Section

Vec3 = tuple[float, float, float]
Range2 = tuple[float, float]


def _ordered(value: Range2, name: str, lo: float = float("-inf"), hi: float = float("inf")) -> Range2:
    if value[0] > value[1]:
        raise ValueError(f"{name} = {list(value)}: expected [low, high] with low <= high")
    if value[0] < lo or value[1] > hi:
        raise ValueError(f"{name} = {list(value)}: expected values within [{lo}, {hi}]")
    return value


_RANGES = {"turn_angle_deg": (0.0, 180.0), "turn_duration_s": (0.2, 30.0), "degenerate_s": (0.0, 3600.0)}


class SceneParams(Section):
    kind: Literal["garden", "forest", "open"] = Field("garden", description="procedural scene type")
    ground_spacing_m: float = Field(1.0, gt=0.1, le=10.0, description="ground mesh grid spacing")
    margin_m: float = Field(30.0, ge=5.0, le=200.0, description="scene extent beyond the path's bounding box")
    relief_m: float = Field(0.6, ge=0.0, le=10.0, description="amplitude of long-wavelength ground undulation")
    relief_wavelength_m: float = Field(40.0, ge=10.0, le=500.0, description="wavelength of that undulation")
    roughness_m: float = Field(0.05, ge=0.0, le=1.0, description="amplitude of short bumps (mesh only, not ridden)")
    trees_per_ha: float = Field(40.0, ge=0.0, le=2000.0, description="tree density")
    bushes_per_ha: float = Field(60.0, ge=0.0, le=5000.0, description="bush density")
    walls: int = Field(4, ge=0, le=100, description="number of wall segments")
    kerbs: bool = Field(True, description="low kerbs along parts of the path (garden paths)")
    clearance_m: float = Field(2.5, ge=0.5, le=20.0, description="no object closer than this to the path")
    degenerate_radius_m: float = Field(10.0, gt=0.0, le=200.0,
                                       description="no object within this radius -> sample labelled degenerate")
    open_radius_m: float = Field(20.0, gt=0.0, le=200.0,
                                 description="objects removed within this distance of a degenerate stretch "
                                             "and thinned linearly over the next as much")


class PlatformParams(Section):
    kind: Literal["wheeled", "quadruped"] = Field("wheeled", description="motion model")
    speed_mps: float = Field(1.5, gt=0.0, le=10.0, description="cruise speed")
    body_height_m: float = Field(0.6, gt=0.0, le=3.0, description="IMU height above the ridden ground")
    ramp_s: float = Field(2.0, gt=0.1, le=10.0, description="speed-up time after the initial rest")
    turns_per_min: float = Field(2.0, ge=0.0, le=60.0, description="mean number of sharp turns per minute")
    turn_angle_deg: Range2 = Field((60.0, 100.0), description="sharp-turn angle range (either sign)")
    turn_duration_s: Range2 = Field((2.0, 3.5), description="sharp-turn duration range")
    turn_slowdown: float = Field(0.5, ge=0.0, le=0.95, description="fraction of speed lost at a turn's middle")
    meander_deg: float = Field(4.0, ge=0.0, le=45.0, description="amplitude of slow heading wander")
    gait_hz: float = Field(2.0, ge=0.0, le=6.0, description="stride frequency (quadruped; 0 = none)")
    bounce_peak_mps2: float = Field(8.0, ge=0.0, le=60.0, description="touchdown impact peak vertical acceleration")
    sway_deg: float = Field(0.2, ge=0.0, le=5.0, description="std of gait roll/pitch sway")
    vibration_hz: float = Field(13.0, gt=0.0, le=200.0, description="body vibration frequency")
    vibration_acc: float = Field(0.5, ge=0.0, le=20.0, description="rms accelerometer vibration while moving (m/s^2)")
    vibration_gyro: float = Field(0.01, ge=0.0, le=2.0, description="rms gyro vibration while moving (rad/s)")
    T_imu_lidar: list[float] = Field(default_factory=lambda: [0.1, 0.0, 0.25, 0.0, 0.0, 0.0, 1.0],
                                     description="LiDAR pose in the IMU frame: x y z qx qy qz qw")

    @field_validator("turn_angle_deg", "turn_duration_s")
    @classmethod
    def _range(cls, v: Range2, info) -> Range2:
        return _ordered(v, info.field_name, *_RANGES[info.field_name])

    @field_validator("T_imu_lidar")
    @classmethod
    def _pose(cls, v: list[float]) -> list[float]:
        if len(v) != 7:
            raise ValueError(f"T_imu_lidar has {len(v)} numbers: expected 7 (x y z qx qy qz qw)")
        n = sum(q * q for q in v[3:]) ** 0.5
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"T_imu_lidar quaternion norm {n:.6f}: expected a unit quaternion")
        return v


class ImuUnitParams(Section):
    seed: int = Field(0, ge=0, description="draws the unit's fixed errors (shared by all its sequences)")
    rate_hz: float = Field(400.0, gt=0.0, le=4000.0, description="sample rate")
    topic: str = Field("/imu/data", pattern=r"^/\S+$", description="bag topic")
    frame_id: str = Field("imu_link", min_length=1, description="header frame id")
    gyro_noise_density: float = Field(2e-4, ge=0.0, le=1.0, description="gyro white noise, rad/s/sqrt(Hz)")
    accel_noise_density: float = Field(2e-3, ge=0.0, le=10.0, description="accel white noise, m/s^2/sqrt(Hz)")
    gyro_bias_walk: float = Field(2e-5, ge=0.0, le=1.0, description="gyro bias random walk, rad/s^2/sqrt(Hz)")
    accel_bias_walk: float = Field(3e-4, ge=0.0, le=10.0, description="accel bias random walk, m/s^3/sqrt(Hz)")
    gyro_bias_fixed_std: float = Field(5e-3, ge=0.0, le=1.0, description="std of the unit's fixed gyro bias")
    accel_bias_fixed_std: float = Field(5e-2, ge=0.0, le=5.0, description="std of the unit's fixed accel bias")
    gyro_bias_seq_std: float = Field(1e-3, ge=0.0, le=1.0, description="std of the per-sequence gyro turn-on bias")
    accel_bias_seq_std: float = Field(2e-2, ge=0.0, le=5.0, description="std of the per-sequence accel turn-on bias")
    gyro_scale_std: float = Field(3e-3, ge=0.0, le=0.2, description="std of gyro scale-factor errors")
    accel_scale_std: float = Field(3e-3, ge=0.0, le=0.2, description="std of accel scale-factor errors")
    misalignment_std: float = Field(1e-3, ge=0.0, le=0.1, description="std of axis misalignment (rad)")
    g_sensitivity_std: float = Field(2e-5, ge=0.0, le=0.01, description="std of gyro g-sensitivity, rad/s per m/s^2")
    gyro_range: float = Field(8.7, gt=0.0, le=100.0, description="gyro saturation, rad/s")
    accel_range: float = Field(78.5, gt=0.0, le=2000.0, description="accel saturation, m/s^2")


class LidarParams(Section):
    layout: Literal["velodyne", "ouster"] = Field("velodyne", description="driver convention of the PointCloud2")
    topic: str = Field("/velodyne_points", pattern=r"^/\S+$", description="bag topic")
    frame_id: str = Field("velodyne", min_length=1, description="header frame id")
    beams: int = Field(16, ge=1, le=256, description="number of beams (rings)")
    vfov_deg: Range2 = Field((-15.0, 15.0), description="lowest and highest beam elevation")
    columns: int = Field(900, ge=8, le=4096, description="azimuth columns per revolution")
    rate_hz: float = Field(10.0, gt=0.0, le=50.0, description="revolutions per second")
    min_range_m: float = Field(0.5, ge=0.0, le=10.0, description="returns nearer than this are misses")
    max_range_m: float = Field(100.0, gt=1.0, le=500.0, description="returns farther than this are misses")
    range_noise_m: float = Field(0.02, ge=0.0, le=1.0, description="std of range noise")
    dropout: float = Field(0.02, ge=0.0, lt=1.0, description="probability a return is lost")
    point_step: int = Field(22, description="bytes per point: velodyne 22 or 32 (padded), ouster 48")

    @field_validator("vfov_deg")
    @classmethod
    def _vfov(cls, v: Range2) -> Range2:
        v = _ordered(v, "vfov_deg")
        if v[0] < -90 or v[1] > 90:
            raise ValueError(f"vfov_deg = {list(v)}: expected elevations within [-90, 90]")
        return v

    @model_validator(mode="after")
    def _step(self) -> "LidarParams":
        allowed = (22, 32) if self.layout == "velodyne" else (48,)
        if self.point_step not in allowed:
            raise ValueError(f"point_step = {self.point_step}: expected one of {list(allowed)} for layout "
                             f"{self.layout!r}")
        if self.min_range_m >= self.max_range_m:
            raise ValueError(f"min_range_m = {self.min_range_m}: expected < max_range_m = {self.max_range_m}")
        return self


class MotionOverrides(Section):
    """Per-sequence changes to the platform's motion (so test sequences differ from training)."""

    turns_per_min: float | None = Field(None, ge=0.0, le=60.0, description="replaces the platform's")
    turn_angle_deg: Range2 | None = Field(None, description="replaces the platform's")
    turn_duration_s: Range2 | None = Field(None, description="replaces the platform's")
    speed_mps: float | None = Field(None, gt=0.0, le=10.0, description="replaces the platform's")
    gait_scale: float = Field(1.0, ge=0.0, le=5.0, description="multiplies bounce, sway and vibration")

    @field_validator("turn_angle_deg", "turn_duration_s")
    @classmethod
    def _range(cls, v: Range2 | None, info) -> Range2 | None:
        return None if v is None else _ordered(v, info.field_name, *_RANGES[info.field_name])


class SimSequence(Section):
    scene: str = Field("garden", min_length=1, description="key of simulation.scenes")
    platform: str = Field("wheeled", min_length=1, description="key of simulation.platforms")
    unit: str = Field("xsens", min_length=1, description="key of simulation.units (the physical IMU)")
    lidar: str = Field("vlp16", min_length=1, description="key of simulation.lidars")
    seed: int = Field(0, ge=0, description="draws scene, trajectory, noise and the per-sequence bias")
    duration_s: float = Field(20.0, gt=3.0, le=3600.0, description="recording length")
    rest_s: float = Field(2.0, ge=0.0, le=60.0, description="initial time at rest")
    motion: MotionOverrides = Field(default_factory=MotionOverrides)
    degenerate_s: Range2 | None = Field(None, description="[start, end] seconds: no objects near the path then")
    format: Literal["mcap", "sqlite3", "ros1"] = Field("mcap", description="bag format")
    compress: bool = Field(True, description="ros1: LZ4 chunks; mcap: zstd chunks; sqlite3: zstd per message")
    imu_errors: bool = Field(True, description="false = ideal IMU (truth at the sample times)")
    start_time_ns: int = Field(1_700_000_000_000_000_000, ge=0, description="epoch of the first sample")

    @field_validator("degenerate_s")
    @classmethod
    def _deg(cls, v: Range2 | None) -> Range2 | None:
        return None if v is None else _ordered(v, "degenerate_s", *_RANGES["degenerate_s"])

    @model_validator(mode="after")
    def _rest(self) -> "SimSequence":
        if self.rest_s >= self.duration_s:
            raise ValueError(f"rest_s = {self.rest_s}: expected < duration_s = {self.duration_s}")
        return self


class SimulationParams(Section):
    scenes: dict[str, SceneParams] = Field(default_factory=dict)
    platforms: dict[str, PlatformParams] = Field(default_factory=dict)
    units: dict[str, ImuUnitParams] = Field(default_factory=dict)
    lidars: dict[str, LidarParams] = Field(default_factory=dict)
    sequences: dict[str, SimSequence] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _names(self) -> "SimulationParams":
        errors = []
        for key, seq in self.sequences.items():
            for field, table in (("scene", self.scenes), ("platform", self.platforms),
                                 ("unit", self.units), ("lidar", self.lidars)):
                name = getattr(seq, field)
                if name not in table:
                    errors.append(f"simulation.sequences.{key}.{field} = {name!r}: expected one of "
                                  f"simulation.{field}s {sorted(table)}")
            if seq.degenerate_s is not None and seq.degenerate_s[1] > seq.duration_s:
                errors.append(f"simulation.sequences.{key}.degenerate_s = {list(seq.degenerate_s)}: "
                              f"expected within [0, duration_s = {seq.duration_s}]")
        if errors:
            raise ValueError("; ".join(errors))
        return self
