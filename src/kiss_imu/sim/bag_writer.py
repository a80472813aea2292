"""Write simulated sweeps and IMU samples as real rosbags (ROS2 MCAP/sqlite3 or ROS1) with rosbags.

Two driver conventions, so extraction is exercised with both:
- velodyne: x y z intensity float32 @0/4/8/12, ring uint16 @16, time float32 @18 = seconds
  relative to the header stamp, stamp = the sweep's last column (offsets <= 0);
  unorganised (height 1), misses omitted; point_step 22 or 32 (padded).
- ouster: x y z float32 @0/4/8, intensity float32 @16, t uint32 @20 (ns from sweep start),
  reflectivity uint16 @24, ring uint16 @26, ambient uint16 @28, range uint32 @32 (mm),
  point_step 48; organised (height = beams, width = columns), misses as NaN xyz;
  stamp = sweep start.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kiss_imu.sim.lidar import Sweep

F32, U16, U32 = 7, 4, 6  # sensor_msgs/PointField datatype codes

VELODYNE_FIELDS = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 12, F32),
                   ("ring", 16, U16), ("time", 18, F32)]
OUSTER_FIELDS = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 16, F32), ("t", 20, U32),
                 ("reflectivity", 24, U16), ("ring", 26, U16), ("ambient", 28, U16), ("range", 32, U32)]
_NP = {F32: "<f4", U16: "<u2", U32: "<u4"}


def point_dtype(fields: list[tuple[str, int, int]], step: int) -> np.dtype:
    return np.dtype({"names": [f[0] for f in fields], "formats": [_NP[f[2]] for f in fields],
                     "offsets": [f[1] for f in fields], "itemsize": step})


def velodyne_points(sw: Sweep, step: int) -> tuple[int, np.ndarray]:
    """(stamp ns from recording start, structured points): column-major, hits only."""
    stamp = int(sw.column_ns[-1])
    hit = sw.hit.T  # (C, B): column-major order as the driver emits firings
    pts = np.zeros(int(hit.sum()), point_dtype(VELODYNE_FIELDS, step))
    xyz = sw.xyz.transpose(1, 0, 2)[hit]
    pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    pts["intensity"] = sw.intensity.T[hit]
    beams, cols = sw.range_m.shape
    pts["ring"] = np.broadcast_to(np.arange(beams, dtype=np.uint16)[None], (cols, beams))[hit]
    dt = (sw.column_ns - stamp) / 1e9
    pts["time"] = np.broadcast_to(dt[:, None], (cols, beams))[hit]
    return stamp, pts


def ouster_points(sw: Sweep) -> tuple[int, np.ndarray]:
    """(stamp ns from recording start, structured (beams, columns) image), NaN xyz on misses."""
    stamp = int(sw.column_ns[0])
    beams, cols = sw.range_m.shape
    pts = np.zeros((beams, cols), point_dtype(OUSTER_FIELDS, 48))
    pts["x"], pts["y"], pts["z"] = sw.xyz[..., 0], sw.xyz[..., 1], sw.xyz[..., 2]
    pts["intensity"] = sw.intensity
    pts["t"] = np.broadcast_to((sw.column_ns - stamp).astype(np.uint32)[None], (beams, cols))
    pts["reflectivity"] = np.round(sw.intensity).astype(np.uint16)
    pts["ring"] = np.arange(beams, dtype=np.uint16)[:, None]
    pts["ambient"] = np.where(sw.hit, 50, 20).astype(np.uint16)
    pts["range"] = np.where(sw.hit, np.round(np.nan_to_num(sw.range_m) * 1000.0), 0).astype(np.uint32)
    return stamp, pts


class BagWriter:
    """One writer for the three formats; messages must come in time order."""

    def __init__(self, path: Path, fmt: str, compress: bool = False):
        from rosbags.typesys import Stores, get_typestore

        self.fmt = fmt
        self.ros1 = fmt == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # the ROS1 store lacks it: its one-line definition
            from rosbags.typesys import get_types_from_msg
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        if self.ros1:
            from rosbags.rosbag1 import Writer
            self.w = Writer(path)
            if compress:
                self.w.set_compression(Writer.CompressionFormat.LZ4)
        else:
            from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(path, version=9, storage_plugin=plugin)
            if compress:  # MCAP compresses its chunks natively; sqlite3 bags compress each message
                mode = CompressionMode.STORAGE if fmt == "mcap" else CompressionMode.MESSAGE
                self.w.set_compression(mode, CompressionFormat.ZSTD)
        self.conns: dict[str, object] = {}
        self._seq: dict[str, int] = {}
        self._covs: dict[float, np.ndarray] = {}
        T = self.ts.types
        self.Time, self.Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
        self.V3, self.Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        self.Field, self.Cloud = T["sensor_msgs/msg/PointField"], T["sensor_msgs/msg/PointCloud2"]
        self.Imu = T["sensor_msgs/msg/Imu"]

    def __enter__(self) -> "BagWriter":
        self.w.open()
        return self

    def __exit__(self, *exc) -> None:
        self.w.close()

    def _header(self, topic: str, t_ns: int, frame: str):
        stamp = self.Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if self.ros1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return self.Header(seq=seq, stamp=stamp, frame_id=frame)
        return self.Header(stamp=stamp, frame_id=frame)

    def _write(self, topic: str, msgtype: str, t_ns: int, msg) -> None:
        if topic not in self.conns:
            kw = {"latching": 1} if (self.ros1 and topic == "/tf_static") else {}
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts, **kw)
        data = self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)
        self.w.write(self.conns[topic], t_ns, data)

    def tf_static(self, t_ns: int, parent: str, child: str, xyz_quat: list[float]) -> None:
        T = self.ts.types
        tr = T["geometry_msgs/msg/Transform"](translation=self.V3(*xyz_quat[:3]), rotation=self.Q(*xyz_quat[3:]))
        ts = T["geometry_msgs/msg/TransformStamped"](header=self._header("/tf_static", t_ns, parent),
                                                      child_frame_id=child, transform=tr)
        self._write("/tf_static", "tf2_msgs/msg/TFMessage", t_ns, T["tf2_msgs/msg/TFMessage"](transforms=[ts]))

    def _cov(self, var: float) -> np.ndarray:
        """Row-major 3x3 diagonal covariance (cached: one array per distinct variance)."""
        if var not in self._covs:
            self._covs[var] = np.diag([var] * 3).ravel()
        return self._covs[var]

    def imu(self, topic: str, frame: str, t_ns: int, gyro: np.ndarray, accel: np.ndarray,
            gyro_var: float, accel_var: float) -> None:
        msg = self.Imu(header=self._header(topic, t_ns, frame), orientation=self.Q(0.0, 0.0, 0.0, 1.0),
                       orientation_covariance=np.array([-1.0] + [0.0] * 8),  # -1: no orientation estimate
                       angular_velocity=self.V3(*map(float, gyro)),
                       angular_velocity_covariance=self._cov(gyro_var),
                       linear_acceleration=self.V3(*map(float, accel)),
                       linear_acceleration_covariance=self._cov(accel_var))
        self._write(topic, "sensor_msgs/msg/Imu", t_ns, msg)

    def cloud(self, topic: str, frame: str, t_ns: int, pts: np.ndarray, fields: list, organised: bool) -> None:
        height, width = (pts.shape if organised else (1, pts.size))
        step = pts.dtype.itemsize
        msg = self.Cloud(header=self._header(topic, t_ns, frame), height=height, width=width,
                         fields=[self.Field(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
                         is_bigendian=False, point_step=step, row_step=step * width,
                         data=np.frombuffer(pts.tobytes(), np.uint8), is_dense=not organised)
        self._write(topic, "sensor_msgs/msg/PointCloud2", t_ns, msg)
