"""What a sample of a bag's sweeps and IMU messages says about the params a sequence needs.

Reads the first `n_sweeps` clouds of every PointCloud2 topic and the first `n_imu` messages of
every Imu topic (the start of a recording is where a robot usually stands still, which the
|a|-at-rest check needs), and all of /tf_static. Clouds are decoded with kiss_imu.io's
PointCloud2 code, so what is reported here is what extraction will read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kiss_imu.io.bag import iter_messages, list_topics, open_bag
from kiss_imu.io.extract import IMU, PC2, STANDARD_GRAVITY, TF, _tf_edges, lookup_tf
from kiss_imu.io.scan_sink import stamp_ns
from kiss_imu.io.pointcloud2 import AUTO_LAYOUTS, UNIT_NS, cloud_array

GRAVITY = 9.81
GRAVITY_TOL = 1.0        # m/s^2: the extraction's own default (imu.gravity_tolerance)
STATIC_RATE = 0.05       # rad/s: samples slower than this count as at rest (as in extraction)
MAX_SWEEP_S = 1.0        # lidar.max_sweep_s default: a longer span is a unit mistake


@dataclass
class CloudSurvey:
    topic: str
    count: int
    frame: str = ""
    fields: list[str] = field(default_factory=list)
    sampled: int = 0
    organised: bool = False
    height: int = 0
    width: int = 0
    points: list[int] = field(default_factory=list)      # per sampled sweep, as written
    n_zero: int = 0
    n_nonfinite: int = 0
    period_s: float = 0.0                                 # median header-stamp spacing
    time_field: str | None = None
    time_unit: str = "s"
    time_reference: str = "none"
    offset_min_s: float = 0.0                             # point time minus header stamp, over the sample
    offset_max_s: float = 0.0
    span_s: float = 0.0                                   # median per-sweep span of point times
    stamp: str = "start"                                  # inferred convention (relative times)
    stamp_note: str = ""

    @property
    def n_points(self) -> int:
        return int(sum(self.points))

    @property
    def kept_min(self) -> int:
        """Fewest points a sampled sweep keeps after zero and non-finite returns are dropped."""
        return int(min(self._kept)) if self._kept else 0

    _kept: list[int] = field(default_factory=list, repr=False)


@dataclass
class ImuSurvey:
    topic: str
    count: int
    frame: str = ""
    sampled: int = 0
    rate_hz: float = 0.0
    jitter_pct: float = 0.0          # std of the stamp spacing over its median
    max_dev_ms: float = 0.0          # largest |spacing - median|
    gaps: int = 0                    # spacings longer than twice the median
    longest_gap_s: float = 0.0
    not_increasing: int = 0          # repeated or backward stamps
    static_samples: int = 0
    accel_norm: float = 0.0          # median |a| at rest (all samples if fewer than 10 at rest), as written
    accel_unit: str | None = None    # "m/s^2", "g", or None when neither fits
    gyro_max: float = 0.0            # largest |w| in the sample, as written


@dataclass
class BagSurvey:
    path: Path
    clouds: dict[str, CloudSurvey]
    imus: dict[str, ImuSurvey]
    tf_edges: list[tuple[str, str, np.ndarray]]
    n_sweeps: int
    n_imu: int

    def T_imu_lidar(self, lidar: str, imu: str) -> np.ndarray | None:
        """T_imu_lidar from /tf_static for the two topics' frames, or None without a path."""
        c, i = self.clouds[lidar], self.imus[imu]
        if not self.tf_edges or not c.frame or not i.frame:
            return None
        return lookup_tf(self.tf_edges, i.frame, c.frame)


def survey_bag(path: str | Path, n_sweeps: int = 20, n_imu: int = 4000) -> BagSurvey:
    path = Path(path)
    with open_bag(path) as reader:
        topics = list_topics(reader)
        clouds = {t.topic: _survey_cloud(reader, path, t.topic, t.count, n_sweeps)
                  for t in topics if t.msgtype == PC2}
        imus = {t.topic: _survey_imu(reader, path, t.topic, t.count, n_imu) for t in topics if t.msgtype == IMU}
        edges: list = []
        tf = [c for c in reader.connections if c.topic == "/tf_static" and c.msgtype == TF]
        # An empty connection list would make rosbags read every message: only ask when there is one.
        for _, _, msg in iter_messages(reader, path, tf) if tf else ():
            edges += _tf_edges(msg)
    return BagSurvey(path, clouds, imus, edges, n_sweeps, n_imu)


def _first(reader: Any, path: Path, topic: str, n: int):
    conns = [c for c in reader.connections if c.topic == topic]
    for i, (_, _, msg) in enumerate(iter_messages(reader, path, conns)):
        if i >= n:
            return
        yield msg


def _survey_cloud(reader: Any, path: Path, topic: str, count: int, n: int) -> CloudSurvey:
    s = CloudSurvey(topic, count)
    stamps, lo, hi, spans = [], [], [], []
    for msg in _first(reader, path, topic, n):
        stamp = stamp_ns(msg.header)
        arr = cloud_array(msg)
        if s.sampled == 0:
            s.frame = msg.header.frame_id.lstrip("/")
            s.fields = list(arr.dtype.names or ())
            s.height, s.width = int(msg.height), int(msg.width)
            s.organised = s.height > 1
            found = [f for f in AUTO_LAYOUTS if f in s.fields]
            if found:
                s.time_field = found[0]
                s.time_unit, s.time_reference = AUTO_LAYOUTS[found[0]]
        s.sampled += 1
        stamps.append(stamp)
        s.points.append(len(arr))
        xyz = np.stack([arr[c].astype(np.float64) for c in "xyz"], axis=1) if len(arr) else np.zeros((0, 3))
        finite = np.isfinite(xyz).all(axis=1)
        t = None
        if s.time_field is not None:
            t = arr[s.time_field].astype(np.float64) * (UNIT_NS[s.time_unit] * 1e-9)  # seconds
            finite &= np.isfinite(t)
        zero = finite & (xyz == 0.0).all(axis=1)
        s.n_nonfinite += int((~finite).sum())
        s.n_zero += int(zero.sum())
        kept = finite & ~zero
        s._kept.append(int(kept.sum()))
        if t is not None and kept.any():
            tk = t[kept]
            if s.time_reference == "absolute":
                tk = tk - stamp * 1e-9
            lo.append(float(tk.min()))
            hi.append(float(tk.max()))
            spans.append(float(tk.max() - tk.min()))
    if len(stamps) > 1:
        s.period_s = float(np.median(np.diff(stamps))) * 1e-9
    if lo:
        s.offset_min_s, s.offset_max_s, s.span_s = min(lo), max(hi), float(np.median(spans))
        s.stamp, s.stamp_note = _stamp_convention(s)
    return s


def _stamp_convention(s: CloudSurvey) -> tuple[str, str]:
    """What the offsets' sign says about the header stamp (docs/extraction.md, 'Per-point time')."""
    lo, hi = s.offset_min_s, s.offset_max_s
    rng = f"point time - stamp in [{lo:+.6f}, {hi:+.6f}] s"
    if s.time_reference == "absolute":
        where = "start" if abs(lo) <= abs(hi) else "end"
        return "start", f"{rng}: absolute times, the stamp is nearest the sweep {where} (extraction ignores it)"
    if hi <= 0.0 and lo < 0.0:
        return "end", f"{rng}: offsets <= 0 count back from the stamp, so the stamp marks the sweep end"
    if lo >= 0.0:
        return "start", (f"{rng}: offsets >= 0 count from the stamp, so the stamp marks the sweep start "
                         "(if your driver stamps the sweep end and still counts from its start, set stamp: end)")
    return "start", f"{rng}: offsets of both signs, the stamp lies inside the sweep; points are placed at stamp + offset"


def _survey_imu(reader: Any, path: Path, topic: str, count: int, n: int) -> ImuSurvey:
    s = ImuSurvey(topic, count)
    t, v = [], []
    for msg in _first(reader, path, topic, n):
        if not s.frame:
            s.frame = msg.header.frame_id.lstrip("/")
        w, a = msg.angular_velocity, msg.linear_acceleration
        t.append(stamp_ns(msg.header))
        v.append((w.x, w.y, w.z, a.x, a.y, a.z))
    s.sampled = len(t)
    if s.sampled < 2:
        return s
    t_ns, vals = np.asarray(t, dtype=np.int64), np.asarray(v, dtype=np.float64)
    d = np.diff(t_ns).astype(np.float64) * 1e-9
    s.not_increasing = int((d <= 0).sum())
    d = d[d > 0]
    if d.size:
        med = float(np.median(d))
        s.rate_hz = 1.0 / med
        s.jitter_pct = float(np.std(d) / med * 100.0)
        s.max_dev_ms = float(np.abs(d - med).max() * 1e3)
        long = d > 2.0 * med
        s.gaps = int(long.sum())
        s.longest_gap_s = float(d.max()) if s.gaps else 0.0
    gyro = np.linalg.norm(vals[:, :3], axis=1)
    acc = np.linalg.norm(vals[:, 3:], axis=1)
    static = gyro < STATIC_RATE
    s.static_samples = int(static.sum())
    s.accel_norm = float(np.median(acc[static] if s.static_samples >= 10 else acc))
    s.gyro_max = float(gyro.max())
    if abs(s.accel_norm - GRAVITY) <= GRAVITY_TOL:
        s.accel_unit = "m/s^2"
    elif abs(s.accel_norm * STANDARD_GRAVITY - GRAVITY) <= GRAVITY_TOL:
        s.accel_unit = "g"
    return s
