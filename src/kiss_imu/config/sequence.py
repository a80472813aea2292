"""`sequences.<key>`: one recording and how to read it (see docs/extraction.md)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator, model_validator

from kiss_imu.config.base import Section


class LidarTopic(Section):
    topic: str = Field(description="sensor_msgs/PointCloud2 topic")
    time_field: str = Field("auto", description="per-point time field; auto detects time/t/timestamp; "
                                                "'none' gives every point the header stamp")
    time_unit: Literal["auto", "s", "ms", "us", "ns"] = Field(
        "auto", description="unit of time_field (auto: s for time/timestamp, ns for t)")
    time_reference: Literal["auto", "relative", "absolute"] = Field(
        "auto", description="relative: offsets from the header stamp; absolute: per-point time since epoch")
    stamp: Literal["start", "end"] = Field(
        "start", description="whether the header stamp marks the sweep start or its end (relative times only)")
    min_points: int = Field(100, ge=1, le=10_000_000,
                            description="scans with fewer kept points are skipped and counted")
    drop_zero_points: bool = Field(True, description="drop points at exactly (0,0,0) (Ouster no-return)")
    max_sweep_s: float = Field(1.0, gt=0, le=2.0,
                               description="a sweep spanning longer than this is a time-unit error")


class ImuTopic(Section):
    topic: str = Field(description="sensor_msgs/Imu topic")
    gyro_unit: Literal["rad/s", "deg/s"] = Field("rad/s", description="unit of angular_velocity")
    accel_unit: Literal["m/s^2", "g"] = Field("m/s^2", description="unit of linear_acceleration")
    gap_warn_s: float = Field(0.05, gt=0, le=60, description="IMU gaps longer than this are reported")
    gravity: float = Field(9.81, gt=0, le=20, description="expected static specific-force magnitude, m/s^2")
    gravity_tolerance: float = Field(1.0, gt=0, le=9,
                                     description="warn when the static |a| differs from gravity by more")


class Extrinsic(Section):
    T_imu_lidar: list[float] = Field(
        default_factory=lambda: [0, 0, 0, 0, 0, 0, 1],
        description="pose of the LiDAR in the IMU frame: 16 numbers row-major 4x4, or x y z qx qy qz qw")
    from_tf_static: bool = Field(False, description="take T_imu_lidar from /tf_static in the bag instead")

    @field_validator("T_imu_lidar")
    @classmethod
    def _shape(cls, v: list[float]) -> list[float]:
        if len(v) not in (7, 16):
            raise ValueError(f"expected 16 numbers (4x4 row-major) or 7 (x y z qx qy qz qw), got {len(v)}")
        # NaN compares False, so the rigidity checks downstream would let it through.
        bad = [i for i, x in enumerate(v) if not math.isfinite(x)]
        if bad:
            raise ValueError(f"expected finite numbers; entries {bad} are {[v[i] for i in bad]}")
        return v


class GroundTruth(Section):
    format: Literal["tum", "kitti", "csv", "topic"] = Field("tum", description="ground-truth source kind")
    path: str = Field("", description="file relative to the sequence root (tum, kitti, csv)")
    topic: str = Field("", description="PoseStamped/Odometry topic in the bag (format: topic)")
    times_path: str = Field("", description="KITTI: one time per line in seconds, relative to the root")
    time_offset_s: float = Field(0.0, ge=-1e10, le=1e10, description="seconds added to file times (KITTI's start at 0)")
    columns: dict[str, str] = Field(
        default_factory=dict,
        description="CSV: map of t,x,y,z,qx,qy,qz,qw to the file's column names (missing keys: same name)")
    csv_time_unit: Literal["s", "ms", "us", "ns"] = Field("s", description="unit of the CSV time column")
    frame: Literal["imu", "lidar"] = Field("imu", description="which sensor's pose the source gives")

    @model_validator(mode="after")
    def _source(self) -> "GroundTruth":
        if self.format == "topic" and not self.topic:
            raise ValueError("format 'topic' needs `topic`")
        if self.format != "topic" and not self.path:
            raise ValueError(f"format {self.format!r} needs `path`")
        if self.format == "kitti" and not self.times_path:
            raise ValueError("format 'kitti' needs `times_path` (KITTI poses carry no times)")
        bad = set(self.columns) - {"t", "x", "y", "z", "qx", "qy", "qz", "qw"}
        if bad:
            raise ValueError(f"columns: unknown keys {sorted(bad)}; expected t,x,y,z,qx,qy,qz,qw")
        return self


class OutageSpan(Section):
    """A LiDAR outage: ICP edges overlapping [start_s, start_s + duration_s) are withheld."""

    start_s: float = Field(ge=0, description="seconds after the sequence's first IMU sample")
    duration_s: float = Field(gt=0, le=3600, description="length of the outage in seconds")


class SequenceParams(Section):
    dataset: str
    role: Literal["train", "test"]
    root: str = Field(description="directory (or file) holding the recording; a DVC dependency")
    bag: str = Field(description="bag path relative to root: a ROS1 .bag, a directory of split ROS1 "
                                 ".bag files, or a ROS2 directory (sqlite3 or MCAP)")
    lidar: LidarTopic
    imu: ImuTopic
    extrinsic: Extrinsic = Field(default_factory=Extrinsic)
    ground_truth: GroundTruth | None = None
    paper_name: str = ""
    outages: list[OutageSpan] | None = Field(
        None, description="LiDAR outage spans of the evaluation's outage scenario; [] for none; absent: "
                          "evaluate.auto_outages' rule on a test sequence, none on a training one")

    @field_validator("outages")
    @classmethod
    def _outages_do_not_overlap(cls, v: list[OutageSpan] | None) -> list[OutageSpan] | None:
        ordered = sorted(v or [], key=lambda s: s.start_s)
        for a, b in zip(ordered, ordered[1:]):
            if a.start_s + a.duration_s > b.start_s:
                raise ValueError(f"spans starting at {a.start_s} s and {b.start_s} s overlap")
        return v
