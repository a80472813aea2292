"""Streaming extraction of one sequence: a recording -> imu, scans, points, gt, extract.json.

Messages are read once in bag order. Scans go to points.parquet (one row group each) one
message late (`scan_sink`), so memory holds two clouds at a time; the IMU stream (56 bytes a
sample) is kept in compact arrays and repaired at the end (sort, de-duplicate, gaps).
Everything is written inside `atomic_dir`: an error anywhere leaves no partial artifact.
"""

from __future__ import annotations

import logging
from array import array
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from scipy.spatial.transform import Rotation

from kiss_imu.config.sequence import SequenceParams
from kiss_imu.errors import InputError, ParamsError
from kiss_imu.io.artifacts import atomic_dir, write_json, write_table
from kiss_imu.io.bag import connections_for, iter_messages, open_bag
from kiss_imu.io.bias_truth import write_bias_truth
from kiss_imu.io.groundtruth import (POSE_MSGTYPES, clean_poses, pose_from_msg, read_groundtruth_file,
                                     to_imu_frame)
from kiss_imu.io.scan_sink import ScanSink, stamp_ns
from kiss_imu.io.scans import ScanWriter

log = logging.getLogger(__name__)

PC2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
TF = "tf2_msgs/msg/TFMessage"
STANDARD_GRAVITY = 9.80665
MAX_TIMES = 100  # repair times listed per kind in extract.json (the count is always exact)


def extrinsic_matrix(values: list[float], where: str = "extrinsic.T_imu_lidar") -> np.ndarray:
    """4x4 T_imu_lidar from 16 numbers (row-major) or 7 (x y z qx qy qz qw)."""
    v = np.asarray(values, dtype=np.float64)
    if not np.isfinite(v).all():
        raise ParamsError(f"{where} = {values}: expected finite numbers")
    if v.size == 7:
        q = v[3:]
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise ParamsError(f"{where} = {values}: quaternion norm {np.linalg.norm(q):.6f}, expected 1")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
        T[:3, 3] = v[:3]
        return T
    if v.size != 16:
        raise ParamsError(f"{where} = {values}: expected 16 or 7 numbers, got {v.size}")
    T = v.reshape(4, 4)
    R = T[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or \
            np.abs(T[3] - [0, 0, 0, 1]).max() > 0:
        raise ParamsError(f"{where} = {values}: not a rigid transform (rotation must be orthonormal with "
                          f"det +1, last row 0 0 0 1)")
    return T


class _Repairs:
    """Counted repairs with (capped) times, in a fixed order for byte-identical JSON."""

    def __init__(self) -> None:
        self.items: dict[str, dict] = {}

    def add(self, kind: str, t_ns: int, count: int = 1, **extra: Any) -> None:
        r = self.items.setdefault(kind, {"kind": kind, "count": 0, "times_ns": []})
        r["count"] += count
        if len(r["times_ns"]) < MAX_TIMES:
            r["times_ns"].append(int(t_ns))
            for k, v in extra.items():
                r.setdefault(k, []).append(v)

    def as_list(self) -> list[dict]:
        return [self.items[k] for k in sorted(self.items)]


class _ImuBuffer:
    def __init__(self, where: str = "IMU") -> None:
        self.where = where
        self.t = array("q")
        self.bag_t = array("q")  # receive (bag) times: what an unset or reset stamp is checked against
        self.v = [array("d") for _ in range(6)]
        self.frame = ""

    def add(self, msg: Any, bag_t_ns: int) -> None:
        if not self.frame:
            self.frame = msg.header.frame_id.lstrip("/")
        t = stamp_ns(msg.header)
        # sensor_msgs/Imu: -1 in a covariance's element 0 means the field holds no estimate.
        for field in ("angular_velocity_covariance", "linear_acceleration_covariance"):
            cov = getattr(msg, field, None)
            if cov is not None and len(cov) and float(cov[0]) == -1.0:
                raise InputError(f"{self.where}: the message stamped {t} ns has {field}[0] = -1, which "
                                 f"sensor_msgs/Imu defines as 'no estimate of this field'; expected measured "
                                 f"rates and specific forces (is this an orientation-only topic?)")
        self.t.append(t)
        self.bag_t.append(int(bag_t_ns))
        w, a = msg.angular_velocity, msg.linear_acceleration
        for col, x in zip(self.v, (w.x, w.y, w.z, a.x, a.y, a.z)):
            col.append(float(x))


OFF_CLOCK_S = 1.0  # a stamp this far from its neighbours' stamp-to-receive offset is not on their clock
_OFF_CLOCK_BLOCK = 1000  # samples per block whose median offset is the reference (clock drift is slow)


def off_clock(t_ns: np.ndarray, bag_t_ns: np.ndarray) -> np.ndarray:
    """Bool mask of samples whose header stamp is off the stream's clock (an unset stamp of 0, a
    reset): stamp minus receive time more than OFF_CLOCK_S from its block's median. The median is
    per block of samples, so a constant offset (another machine's clock) or a slow drift passes."""
    off = np.asarray(t_ns, np.int64) - np.asarray(bag_t_ns, np.int64)
    bad = np.zeros(len(off), dtype=bool)
    n = _OFF_CLOCK_BLOCK
    for a in range(0, len(off), n):
        ref = off[max(0, min(a, len(off) - n)):a + n]  # the last, short block is judged with a full one
        bad[a:a + n] = np.abs(off[a:a + n] - np.median(ref)) > OFF_CLOCK_S * 1e9
    return bad


def repair_imu(t_ns: np.ndarray, values: np.ndarray, gap_s: float, repairs: _Repairs, where: str = "IMU"):
    """Drop non-finite samples, sort, drop duplicate stamps, report gaps. Counts go to `repairs`.
    Stamps that jump back by more than `gap_s` are no receive-order jitter (a clock reset, two
    streams on one topic): an InputError, since sorting them in would interleave two motions."""
    finite = np.isfinite(values).all(axis=1)
    if finite.all() and np.all(t_ns[1:] > t_ns[:-1]):
        # The usual case: nothing to repair, so no copies of an hour-long stream.
        _report_gaps(t_ns, gap_s, repairs)
        return t_ns, values
    for t in t_ns[~finite]:
        repairs.add("imu_nonfinite_dropped", t)
    t_ns, values = t_ns[finite], values[finite]
    running = np.maximum.accumulate(t_ns) if len(t_ns) else t_ns
    late = np.zeros(len(t_ns), dtype=bool)
    late[1:] = t_ns[1:] < running[:-1]
    if late.any():
        back = np.zeros(len(t_ns), dtype=np.int64)
        back[1:] = running[:-1] - t_ns[1:]
        k = int(np.argmax(back))
        if back[k] > gap_s * 1e9:
            raise InputError(f"{where}: the stamps jump back by {back[k] * 1e-9:.6f} s at sample {k} ({t_ns[k]} ns, "
                             f"after {running[k - 1]} ns); expected increasing stamps, or reordering within "
                             f"imu.gap_warn_s = {gap_s:g} s (receive-order jitter, which is sorted and counted)")
    for t in t_ns[late]:
        repairs.add("imu_out_of_order_sorted", t)
    order = np.argsort(t_ns, kind="stable")
    t_ns, values = t_ns[order], values[order]
    dup = np.zeros(len(t_ns), dtype=bool)
    dup[1:] = t_ns[1:] == t_ns[:-1]
    for t in t_ns[dup]:
        repairs.add("imu_duplicate_dropped", t)
    t_ns, values = t_ns[~dup], values[~dup]
    _report_gaps(t_ns, gap_s, repairs)
    return t_ns, values


def _report_gaps(t_ns: np.ndarray, gap_s: float, repairs: _Repairs) -> None:
    d = np.diff(t_ns)
    for i in np.flatnonzero(d > gap_s * 1e9):
        repairs.add("imu_gap", t_ns[i], gap_s=round(float(d[i]) * 1e-9, 9))


def check_imu_units(t_ns: np.ndarray, values: np.ndarray, imu: Any) -> tuple[list[str], float]:
    """Compare the static |a| (samples with little rotation) with gravity; warn on unit mistakes."""
    warnings = []
    gyro_norm = np.linalg.norm(values[:, :3], axis=1)
    acc_norm = np.linalg.norm(values[:, 3:], axis=1)
    static = gyro_norm < 0.05
    mag = float(np.median(acc_norm[static] if static.sum() >= 10 else acc_norm))
    if abs(mag - imu.gravity) > imu.gravity_tolerance:
        hint = ""
        if abs(mag * STANDARD_GRAVITY - imu.gravity) <= imu.gravity_tolerance:
            hint = "; it looks like g: set imu.accel_unit: g"
        elif abs(mag / STANDARD_GRAVITY - imu.gravity) <= imu.gravity_tolerance:
            hint = "; it looks like m/s^2 already: set imu.accel_unit: m/s^2"
        warnings.append(f"static acceleration magnitude {mag:.3f} m/s^2 differs from gravity {imu.gravity} "
                        f"by more than {imu.gravity_tolerance} (imu.accel_unit = {imu.accel_unit!r}){hint}")
    # 2000 deg/s is the largest range of common MEMS gyros: above that, rad/s was really deg/s.
    if imu.gyro_unit == "rad/s" and gyro_norm.size and float(gyro_norm.max()) > np.deg2rad(2000):
        warnings.append(f"angular rate up to {gyro_norm.max():.1f} rad/s exceeds 2000 deg/s: "
                        f"is imu.gyro_unit really 'rad/s' (not 'deg/s')?")
    for w in warnings:
        log.warning("IMU %s: %s", imu.topic, w)
    return warnings, mag


def lookup_tf(transforms: list[tuple[str, str, np.ndarray]], target: str, source: str) -> np.ndarray | None:
    """T_target_source from (parent, child, T_parent_child) edges, walking the tree both ways."""
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for parent, child, T in transforms:
        graph.setdefault(parent, []).append((child, T))
        graph.setdefault(child, []).append((parent, np.linalg.inv(T)))
    seen, queue = {target}, deque([(target, np.eye(4))])
    while queue:  # breadth-first from target: T_target_frame accumulates along the path
        frame, T = queue.popleft()
        if frame == source:
            return T
        for nxt, T_edge in graph.get(frame, []):
            if nxt not in seen:
                seen.add(nxt)
                queue.append((nxt, T @ T_edge))
    return None


def _tf_edges(msg: Any) -> list[tuple[str, str, np.ndarray]]:
    out = []
    for ts in msg.transforms:
        tr, q = ts.transform.translation, ts.transform.rotation
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        T[:3, 3] = [tr.x, tr.y, tr.z]
        out.append((ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/"), T))
    return out


def _rate(t_ns: np.ndarray) -> float:
    return float(1e9 / np.median(np.diff(t_ns))) if len(t_ns) > 1 else 0.0


def extract_sequence(bag: str | Path, seq: SequenceParams, out_dir: str | Path, root: str | Path = ".",
                     key: str = "<key>", progress: Callable[[int, int], None] | None = None) -> dict:
    """Extract one recording into `out_dir` (written atomically). Returns the extract.json content.

    `root` is the directory ground-truth file paths are relative to; `key` names the
    sequence in error messages (sequences.<key>...); `progress(done, total)` is called
    every 100 messages (the stage feeds a tqdm bar).
    """
    bag, out_dir, root = Path(bag), Path(out_dir), Path(root)
    repairs = _Repairs()
    gt = seq.ground_truth
    with open_bag(bag) as reader:
        lidar_conns = connections_for(reader, bag, seq.lidar.topic, [PC2], f"sequences.{key}.lidar.topic")
        imu_conns = connections_for(reader, bag, seq.imu.topic, [IMU], f"sequences.{key}.imu.topic")
        conns = lidar_conns + imu_conns
        tf_conns, gt_conns = [], []
        if seq.extrinsic.from_tf_static:
            tf_conns = connections_for(reader, bag, "/tf_static", [TF],
                                       f"sequences.{key}.extrinsic.from_tf_static")
            conns += tf_conns
        if gt is not None and gt.format == "topic":
            gt_conns = connections_for(reader, bag, gt.topic, list(POSE_MSGTYPES),
                                       f"sequences.{key}.ground_truth.topic")
            conns += gt_conns
        lidar_ids = {c.id for c in lidar_conns}
        imu_ids = {c.id for c in imu_conns}
        tf_ids = {c.id for c in tf_conns}
        with atomic_dir(out_dir) as tmp:
            writer = ScanWriter(tmp)
            sink = ScanSink(writer, seq.lidar, bag, key, repairs)
            imu = _ImuBuffer(f"recording {bag}, topic {seq.imu.topic}")
            tf_edges: list = []
            gt_rows: list = []
            gt_child = ""  # an Odometry's child_frame_id: which frame its poses are of
            total = sum(int(c.msgcount) for c in conns)
            for done, (conn, bag_t, msg) in enumerate(iter_messages(reader, bag, conns), 1):
                if progress is not None and (done % 100 == 0 or done == total):
                    progress(done, total)
                if conn.id in lidar_ids:
                    sink.add(msg)
                elif conn.id in imu_ids:
                    imu.add(msg, bag_t)
                elif conn.id in tf_ids:
                    tf_edges += _tf_edges(msg)
                else:
                    gt_rows.append(pose_from_msg(msg))
                    gt_child = gt_child or str(getattr(msg, "child_frame_id", "")).lstrip("/")
            sink.finish()
            if writer.n == 0:
                raise InputError(f"recording {bag}, topic {seq.lidar.topic}: no scan kept out of "
                                 f"{sink.n_msgs} messages (repairs: {repairs.as_list()}); check "
                                 f"sequences.{key}.lidar.min_points")
            writer.close()
            n_imu = len(imu.t)
            t_imu, vals = _imu_table(imu, seq, repairs)
            if len(t_imu) < 2:  # counted after the repairs, which drop non-finite samples
                raise InputError(f"recording {bag}, topic {seq.imu.topic}: {len(t_imu)} usable IMU samples of "
                                 f"{n_imu} messages (repairs: {repairs.as_list()}); expected at least 2")
            _check_one_clock(bag, seq, t_imu, writer)
            warnings, g_mag = check_imu_units(t_imu, vals, seq.imu)
            flat = sink.flat_sweeps_warning(np.asarray(writer.rows, dtype=np.int64).reshape(-1, 5))
            if flat:
                log.warning(flat)
                warnings.append(flat)
            write_table(pa.table({"t_ns": t_imu, **{c: vals[:, i] for i, c in
                                                    enumerate(["gx", "gy", "gz", "ax", "ay", "az"])}}),
                        tmp / "imu.parquet")
            T, source = _extrinsic(seq, key, bag, tf_edges, imu.frame, sink.frame)
            n_gt = 0
            if gt is not None:
                _check_gt_frame(gt, gt_child, imu.frame, sink.frame, bag, key)
                n_gt = _write_gt(gt, gt_rows, root, T, tmp, repairs, bag)
            n_bias = write_bias_truth(root, tmp)  # simulator recordings only
            scans = _scan_index_summary(writer)
            summary = {
                "recording": bag.name,
                "lidar": {"topic": seq.lidar.topic, "frame_id": sink.frame, "fields": sink.fields,
                          "time_layout": sink.layout.describe(), "messages": sink.n_msgs,
                          "scans_kept": writer.n, "points_kept": sink.n_points,
                          "rate_hz": round(_rate(scans), 6)},
                "imu": {"topic": seq.imu.topic, "frame_id": imu.frame, "messages": len(imu.t),
                        "samples_kept": int(len(t_imu)), "rate_hz": round(_rate(t_imu), 6),
                        "gyro_unit": seq.imu.gyro_unit, "accel_unit": seq.imu.accel_unit,
                        "static_accel_norm": round(g_mag, 6)},
                "ground_truth": {"poses": n_gt, "format": gt.format if gt else None,
                                 "frame": gt.frame if gt else None},
                "bias_truth": {"samples": n_bias},
                "time_span": _span(t_imu, writer),
                "T_imu_lidar": [float(x) for x in T.reshape(-1)],
                "extrinsic_source": source,
                "repairs": repairs.as_list(),
                "warnings": warnings,
            }
            write_json(summary, tmp / "extract.json")
    for r in summary["repairs"]:
        log.warning("%s: repair %s x%d, first at %d ns (all in extract.json)", bag.name, r["kind"], r["count"],
                    r["times_ns"][0])
    log.info("extracted %s: %d scans, %d IMU samples, %d repair kinds", bag, writer.n, len(t_imu),
             len(summary["repairs"]))
    return summary


def _imu_table(imu: _ImuBuffer, seq: SequenceParams, repairs: _Repairs):
    t = np.frombuffer(imu.t, dtype=np.int64).copy()
    vals = np.stack([np.frombuffer(c, dtype=np.float64) for c in imu.v], axis=1)
    imu.v = []  # the packed buffers are copied into `vals`: free them before any repair copies
    bad = off_clock(t, np.frombuffer(imu.bag_t, dtype=np.int64))
    if bad.any():
        for t_bad in t[bad]:
            repairs.add("imu_stamp_off_clock_dropped", t_bad)
        log.warning("%s: %d IMU sample(s) stamped more than %g s off the stream's stamp-to-receive offset "
                    "(an unset or reset stamp; the first at %d ns) dropped", imu.where, int(bad.sum()), OFF_CLOCK_S,
                    int(t[bad][0]))
        t, vals = t[~bad], vals[~bad]
    if seq.imu.gyro_unit == "deg/s":
        vals[:, :3] = np.deg2rad(vals[:, :3])
    if seq.imu.accel_unit == "g":
        vals[:, 3:] *= STANDARD_GRAVITY
    return repair_imu(t, vals, seq.imu.gap_warn_s, repairs, imu.where)


def _extrinsic(seq: SequenceParams, key: str, bag: Path, edges: list, imu_frame: str, lidar_frame: str):
    if not seq.extrinsic.from_tf_static:
        return extrinsic_matrix(seq.extrinsic.T_imu_lidar, f"sequences.{key}.extrinsic.T_imu_lidar"), "params"
    T = lookup_tf(edges, imu_frame, lidar_frame)
    if T is None:
        frames = sorted({f for p, c, _ in edges for f in (p, c)})
        raise InputError(f"recording {bag}: /tf_static has no path from IMU frame {imu_frame!r} to LiDAR "
                         f"frame {lidar_frame!r}; frames found: {frames}; set sequences.{key}.extrinsic."
                         f"T_imu_lidar and from_tf_static: false")
    return T, "tf_static"


def _check_gt_frame(gt: Any, child: str, imu_frame: str, lidar_frame: str, bag: Path, key: str) -> None:
    """An Odometry ground truth names the frame its poses are of (child_frame_id). Where that is the
    other sensor's frame, `ground_truth.frame` is wrong: mapped as the declared one, every pose would
    be off by the extrinsic (0.3 m and 90 deg in the review's recording)."""
    other = {"imu": lidar_frame, "lidar": imu_frame}[gt.frame]
    own = {"imu": imu_frame, "lidar": lidar_frame}[gt.frame]
    if child and other and child == other and child != own:
        right = "lidar" if gt.frame == "imu" else "imu"
        raise InputError(f"recording {bag}: ground-truth topic {gt.topic} gives poses of frame {child!r} (its "
                         f"child_frame_id), the {right.upper() if right == 'imu' else 'LiDAR'}'s frame, but "
                         f"sequences.{key}.ground_truth.frame = {gt.frame!r}; expected frame: {right}")


def _write_gt(gt: Any, rows: list, root: Path, T: np.ndarray, out: Path, repairs: _Repairs, bag: Path) -> int:
    if gt.format == "topic":
        if not rows:
            raise InputError(f"recording {bag}: ground-truth topic {gt.topic!r} has no messages")
        t = np.array([r[0] for r in rows], dtype=np.int64)
        xyz, q = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
        source = f"{bag}:{gt.topic}"
    else:
        t, xyz, q = read_groundtruth_file(gt, root)
        source = str(root / gt.path)
    t, xyz, q, late, dup = clean_poses(t, xyz, q, source)
    for kind, times in (("gt_out_of_order_sorted", late), ("gt_duplicate_dropped", dup)):
        for t_bad in times:
            repairs.add(kind, int(t_bad))
    xyz, q = to_imu_frame(xyz, q, gt.frame, T)
    write_table(pa.table({"t_ns": t, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                          "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]}), out / "gt.parquet")
    return int(len(t))


def _check_one_clock(bag: Path, seq: SequenceParams, t_imu: np.ndarray, writer: ScanWriter) -> None:
    """The scans and the IMU must overlap in time: disjoint spans mean two clocks (an IMU stamped
    from its power-up, a LiDAR from the epoch), which no later stage could pair."""
    s0, s1 = int(writer.rows[0][1]), int(writer.rows[-1][2])
    if s1 < int(t_imu[0]) or s0 > int(t_imu[-1]):
        raise InputError(f"recording {bag}: the scans of {seq.lidar.topic} span [{s0}, {s1}] ns and the IMU "
                         f"samples of {seq.imu.topic} [{int(t_imu[0])}, {int(t_imu[-1])}] ns, which do not "
                         f"overlap; expected both stamped on one clock")


def _scan_index_summary(writer: ScanWriter) -> np.ndarray:
    return np.array([r[3] for r in writer.rows], dtype=np.int64)


def _span(t_imu: np.ndarray, writer: ScanWriter) -> dict:
    scans_start = int(writer.rows[0][1])
    scans_end = int(writer.rows[-1][2])
    return {"imu_start_ns": int(t_imu[0]), "imu_end_ns": int(t_imu[-1]),
            "scans_start_ns": scans_start, "scans_end_ns": scans_end,
            "duration_s": round((max(int(t_imu[-1]), scans_end) - min(int(t_imu[0]), scans_start)) * 1e-9, 9)}
