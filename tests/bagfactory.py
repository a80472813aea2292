"""Small rosbags written in tests: any format, PointCloud2 layouts of real drivers, IMU, tf, poses.

Every cloud is built from known per-point values (`Sweep`), so tests compare extraction
against what was written. Point times are a linear ramp over the sweep: a point paired
with its neighbour's time would be off by a whole step (tens of microseconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

FORMATS = ("ros1", "ros1-lz4", "ros1-bz2", "sqlite3", "mcap")
F32, F64, U8, U16, U32, I8, I16, I32 = 7, 8, 2, 4, 6, 1, 3, 5
NP = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}

# (fields as (name, datatype, offset), point_step): layouts of real drivers.
LAYOUTS = {
    # velodyne_pointcloud: 4 bytes of padding after z; time float32 s (offset from stamp).
    "velodyne": ([("x", F32, 0), ("y", F32, 4), ("z", F32, 8), ("intensity", F32, 16),
                  ("ring", U16, 20), ("time", F32, 24)], 32),
    # ouster-ros: t uint32 ns from the sweep start, organised rings x columns.
    "ouster": ([("x", F32, 0), ("y", F32, 4), ("z", F32, 8), ("intensity", F32, 16), ("t", U32, 20),
                ("reflectivity", U16, 24), ("ring", U16, 26), ("ambient", U16, 28), ("range", U32, 32)], 48),
    # Hesai-like: absolute float64 seconds per point.
    "absolute": ([("x", F32, 0), ("y", F32, 4), ("z", F32, 8), ("intensity", F32, 12),
                  ("timestamp", F64, 16), ("ring", U16, 24)], 32),
}
SWEEP_NS = 100_000_000


def typestore(fmt: str):
    if not fmt.startswith("ros1"):
        return get_typestore(Stores.ROS2_HUMBLE)
    ts = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # noetic's store lacks tf2_msgs; its definition is one line
        from rosbags.typesys import get_types_from_msg
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


@dataclass
class Sweep:
    """One LiDAR message: what was written and what extraction must return."""
    stamp_ns: int
    xyz: np.ndarray                   # (N,3) float32 as written (may hold NaN)
    t_ns: np.ndarray                  # (N,) true absolute point times
    ring: np.ndarray
    intensity: np.ndarray
    keep: np.ndarray = field(default=None)  # finite and nonzero points

    def __post_init__(self):
        if self.keep is None:
            self.keep = np.isfinite(self.xyz).all(axis=1) & ~(self.xyz == 0).all(axis=1)


def make_sweep(rng: np.random.Generator, t0_ns: int, n_rings: int = 8, n_cols: int = 64,
               nan_fraction: float = 0.1) -> Sweep:
    n = n_rings * n_cols
    xyz = rng.uniform(-20, 20, size=(n, 3)).astype(np.float32)
    bad = rng.random(n) < nan_fraction
    xyz[bad, rng.integers(0, 3, size=bad.sum())] = np.nan
    # Column-major firing order: every ring of a column shares a time, columns step evenly.
    col = np.tile(np.arange(n_cols), n_rings)
    t_ns = t0_ns + (col * (SWEEP_NS // n_cols)).astype(np.int64)
    ring = np.repeat(np.arange(n_rings), n_cols).astype(np.uint16)
    intensity = rng.uniform(0, 255, n).astype(np.float32)
    return Sweep(t0_ns, xyz, t_ns, ring, intensity)


def cloud_bytes(values: dict[str, np.ndarray], fields, point_step: int, big_endian: bool,
                rng: np.random.Generator) -> np.ndarray:
    """Pack per-point values into point_step-byte records; padding filled with random bytes."""
    n = len(next(iter(values.values())))
    buf = rng.integers(0, 256, size=(n, point_step), dtype=np.uint8)
    order = ">" if big_endian else "<"
    for name, dt, off in fields:
        dtype = np.dtype(order + NP[dt])
        raw = np.asarray(values[name]).astype(dtype).view(np.uint8).reshape(n, dtype.itemsize)
        buf[:, off:off + dtype.itemsize] = raw
    return buf


def cloud_msg(ts, sweep: Sweep, layout: str, stamp_mode: str = "start", big_endian: bool = False,
              row_pad: int = 0, organised: bool = True, frame_id: str = "lidar",
              rng: np.random.Generator | None = None):
    """A PointCloud2 of `sweep` in one of LAYOUTS; header stamp at the sweep start or end."""
    rng = rng or np.random.default_rng(0)
    fields, step = LAYOUTS[layout]
    # "end_positive": stamp at the sweep end, offsets still counted from the sweep start.
    stamp = sweep.stamp_ns if stamp_mode == "start" else sweep.stamp_ns + SWEEP_NS
    vals = {"x": sweep.xyz[:, 0], "y": sweep.xyz[:, 1], "z": sweep.xyz[:, 2],
            "intensity": sweep.intensity, "ring": sweep.ring,
            "reflectivity": sweep.ring * 3, "ambient": sweep.ring + 7, "range": sweep.ring * 1000}
    rel = sweep.t_ns - (sweep.stamp_ns if stamp_mode == "end_positive" else stamp)
    vals["time"] = rel * 1e-9                                   # float32: exact to a few ns
    vals["t"] = (sweep.t_ns - sweep.stamp_ns)                   # uint32 ns from sweep start
    vals["timestamp"] = sweep.t_ns * 1e-9                       # float64 absolute seconds
    recs = cloud_bytes(vals, fields, step, big_endian, rng)
    n_rings = int(sweep.ring.max()) + 1
    h, w = (n_rings, len(recs) // n_rings) if organised else (1, len(recs))
    rows = recs.reshape(h, w * step)
    if row_pad:
        rows = np.concatenate([rows, rng.integers(0, 256, size=(h, row_pad), dtype=np.uint8)], axis=1)
    T = ts.types
    pf = [T["sensor_msgs/msg/PointField"](name=nm, offset=off, datatype=dt, count=1) for nm, dt, off in fields]
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(ts, stamp, frame_id), height=h, width=w, fields=pf, is_bigendian=big_endian,
        point_step=step, row_step=w * step + row_pad, data=rows.reshape(-1).copy(), is_dense=False)


def header(ts, t_ns: int, frame_id: str):
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
    if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def imu_msg(ts, t_ns: int, gyro, acc, frame_id: str = "imu", gyro_cov0: float = 0.0):
    T = ts.types
    v3 = T["geometry_msgs/msg/Vector3"]
    gyro_cov = np.zeros(9)
    gyro_cov[0] = gyro_cov0
    return T["sensor_msgs/msg/Imu"](
        header=header(ts, t_ns, frame_id),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9), angular_velocity=v3(x=float(gyro[0]), y=float(gyro[1]),
                                                                z=float(gyro[2])),
        angular_velocity_covariance=gyro_cov,
        linear_acceleration=v3(x=float(acc[0]), y=float(acc[1]), z=float(acc[2])),
        linear_acceleration_covariance=np.zeros(9))


def tf_static_msg(ts, t_ns: int, edges):
    """edges: (parent, child, xyz, quat xyzw) = pose of child in parent."""
    T = ts.types
    out = []
    for parent, child, p, q in edges:
        out.append(T["geometry_msgs/msg/TransformStamped"](
            header=header(ts, t_ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
                rotation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                           w=float(q[3])))))
    return T["tf2_msgs/msg/TFMessage"](transforms=out)


def pose_msg(ts, t_ns: int, p, q, frame_id: str = "world"):
    T = ts.types
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
    return T["geometry_msgs/msg/PoseStamped"](header=header(ts, t_ns, frame_id), pose=pose)


def odom_msg(ts, t_ns: int, p, q, frame_id: str = "world", child: str = "base"):
    T = ts.types
    ps = pose_msg(ts, t_ns, p, q, frame_id)
    twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                         angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
    return T["nav_msgs/msg/Odometry"](
        header=ps.header, child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=ps.pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def write_bag(path: Path, fmt: str, messages) -> Path:
    """messages: iterable of (topic, msgtype, t_ns, msg), written in the order given.

    ROS1 formats write `path` (a .bag file), ROS2 formats a directory.
    """
    ts = typestore(fmt)
    if fmt.startswith("ros1"):
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
        if fmt == "ros1-lz4":
            writer.set_compression(Writer.CompressionFormat.LZ4)
        elif fmt == "ros1-bz2":
            writer.set_compression(Writer.CompressionFormat.BZ2)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = ts.serialize_cdr
    conns = {}
    with writer:
        for topic, msgtype, t_ns, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], t_ns, serialize(msg, msgtype))
    return path


def bag_path(tmp: Path, fmt: str, name: str = "rec") -> Path:
    return tmp / (f"{name}.bag" if fmt.startswith("ros1") else name)


@dataclass
class Recording:
    path: Path
    sweeps: list
    imu_t: np.ndarray
    imu: np.ndarray       # (M,6) gyro, acc as written


def simple_recording(tmp: Path, fmt: str, layout: str = "velodyne", n_scans: int = 4, imu_hz: float = 200.0,
                     stamp_mode: str = "start", seed: int = 0, t0_ns: int = 1_700_000_000_123_456_789,
                     big_endian: bool = False, row_pad: int = 0, extra=(), imu_t=None, imu_vals=None,
                     empty_scans=()) -> Recording:
    """IMU at imu_hz (static, gravity up, small noise) and n_scans sweeps at 10 Hz."""
    rng = np.random.default_rng(seed)
    ts = typestore(fmt)
    duration = n_scans * SWEEP_NS
    if imu_t is None:
        imu_t = t0_ns + np.arange(0, duration + SWEEP_NS, int(1e9 / imu_hz), dtype=np.int64)
    if imu_vals is None:
        imu_vals = np.column_stack([rng.normal(0, 0.01, (len(imu_t), 3)),
                                    rng.normal(0, 0.02, (len(imu_t), 3)) + [0, 0, 9.81]])
    # Bag (receive) times keep the written order even where header stamps do not.
    bag_t = np.maximum.accumulate(np.asarray(imu_t, dtype=np.int64)) + np.arange(len(imu_t))
    msgs = [("/imu", "sensor_msgs/msg/Imu", int(b), imu_msg(ts, int(t), v[:3], v[3:]))
            for b, t, v in zip(bag_t, imu_t, imu_vals)]
    sweeps = []
    for k in range(n_scans):
        t0 = t0_ns + k * SWEEP_NS
        sw = make_sweep(rng, t0, nan_fraction=1.0 if k in empty_scans else 0.1)
        sweeps.append(sw)
        msg = cloud_msg(ts, sw, layout, stamp_mode, big_endian, row_pad, rng=rng)
        msgs.append(("/points", "sensor_msgs/msg/PointCloud2", t0 + SWEEP_NS, msg))
    msgs += [(topic, mt, t, m(ts)) for topic, mt, t, m in extra]
    msgs.sort(key=lambda m: m[2])
    path = write_bag(bag_path(tmp, fmt), fmt, msgs)
    return Recording(path, sweeps, np.asarray(imu_t), np.asarray(imu_vals))


def sequence_params(layout: str = "velodyne", stamp: str = "start", **over):
    """A SequenceParams for simple_recording's topics (min_points small enough for test sweeps)."""
    from kiss_imu.config.sequence import SequenceParams
    d = {"dataset": "d", "role": "train", "root": ".", "bag": "rec",
         "lidar": {"topic": "/points", "stamp": stamp, "min_points": 10},
         "imu": {"topic": "/imu"}}
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    return SequenceParams.model_validate(d)
