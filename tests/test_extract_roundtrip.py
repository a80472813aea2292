"""Round trips over every bag format and the Velodyne, Ouster and absolute-time layouts.

Expected point times are computed independently from what the bag holds: the exact binary
value of each stored float (fractions.Fraction) or integer, never through the decoder.
"""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pyarrow.parquet as pq
import pytest

import bagfactory as bf
from kiss_imu.io.extract import extract_sequence
from kiss_imu.io.scans import ScanReader, read_extrinsic, read_imu


def _stored_times(sweep: bf.Sweep, layout: str, stamp_mode: str) -> np.ndarray:
    """Absolute point times as the bag stores them, converted exactly (independent of the decoder)."""
    stamp = sweep.stamp_ns + (0 if stamp_mode == "start" else bf.SWEEP_NS)
    origin = sweep.stamp_ns if stamp_mode == "end_positive" else stamp
    if layout == "ouster":
        return sweep.t_ns.copy()  # uint32 ns from the sweep start: exact
    if layout == "absolute":
        return np.array([round(Fraction(float(v)) * 10**9) for v in sweep.t_ns * 1e-9], dtype=np.int64)
    rel = ((sweep.t_ns - origin) * 1e-9).astype(np.float32)
    off = np.array([round(Fraction(float(v)) * 10**9) for v in rel], dtype=np.int64)
    if stamp_mode == "end_positive":
        off -= off.max()  # the latest point of the message is at the stamp
    return stamp + off


CASES = [(fmt, lay) for fmt in bf.FORMATS for lay in bf.LAYOUTS]


@pytest.mark.parametrize("fmt,layout", CASES)
def test_round_trip_point_for_point(tmp_path, fmt, layout):
    stamp_mode = "end" if layout == "velodyne" else "start"  # Velodyne: negative offsets from the end
    rec = bf.simple_recording(tmp_path, fmt, layout, stamp_mode=stamp_mode, seed=len(fmt) * 7 + len(layout))
    out = tmp_path / "out"
    summary = extract_sequence(rec.path, bf.sequence_params(layout, stamp=stamp_mode), out)
    reader = ScanReader(out)
    assert reader.n == len(rec.sweeps)
    n_dropped = 0
    for (i, xyz, dt_s), sweep in zip(reader, rec.sweeps):
        k = sweep.keep
        n_dropped += int((~k).sum())
        assert np.array_equal(xyz, sweep.xyz[k].astype(np.float64))
        want_t = _stored_times(sweep, layout, stamp_mode)[k]
        row = reader.index.iloc[i]
        assert row.t_start_ns == want_t.min() and row.t_end_ns == want_t.max()
        assert row.n_points == k.sum()
        got_t = row.t_start_ns + np.rint(dt_s * 1e9).astype(np.int64)
        assert np.array_equal(got_t, want_t)
        # stored times are within float rounding of the truth: far below one firing step
        assert np.abs(got_t - sweep.t_ns[k]).max() < 1000 < bf.SWEEP_NS // 64
        assert dt_s.min() == 0.0
    pts = pq.ParquetFile(out / "points.parquet")
    assert pts.num_row_groups == reader.n
    g = pts.read_row_group(1, columns=["ring", "intensity"])
    k = rec.sweeps[1].keep
    assert np.array_equal(g.column("ring").to_numpy(), rec.sweeps[1].ring[k])
    assert np.array_equal(g.column("intensity").to_numpy(), rec.sweeps[1].intensity[k])
    imu = read_imu(out)
    assert np.array_equal(imu.t_ns.to_numpy(), rec.imu_t)
    assert np.array_equal(imu[["gx", "gy", "gz", "ax", "ay", "az"]].to_numpy(), rec.imu)
    assert np.array_equal(read_extrinsic(out), np.eye(4))
    on_disk = json.loads((out / "extract.json").read_text())
    assert on_disk == json.loads(json.dumps(summary))
    rep = {r["kind"]: r for r in on_disk["repairs"]}
    assert rep["nonfinite_points_dropped"]["count"] == n_dropped
    assert on_disk["imu"]["rate_hz"] == pytest.approx(200.0)
    assert on_disk["lidar"]["rate_hz"] == pytest.approx(10.0)


@pytest.mark.parametrize("stamp_mode", ["start", "end", "end_positive"])
def test_velodyne_stamp_conventions(tmp_path, stamp_mode):
    """Offsets from a start stamp, negative offsets from an end stamp, positive offsets with an end stamp."""
    rec = bf.simple_recording(tmp_path, "ros1-lz4", "velodyne", stamp_mode=stamp_mode, seed=5)
    stamp = "start" if stamp_mode == "start" else "end"
    extract_sequence(rec.path, bf.sequence_params("velodyne", stamp=stamp), tmp_path / "out")
    reader = ScanReader(tmp_path / "out")
    for (i, xyz, dt_s), sweep in zip(reader, rec.sweeps):
        want = _stored_times(sweep, "velodyne", stamp_mode)[sweep.keep]
        got = reader.index.t_start_ns[i] + np.rint(dt_s * 1e9).astype(np.int64)
        assert np.array_equal(got, want)
        # against the truth, within float32 rounding. With positive offsets and an end stamp
        # the sweep's length is unknown: the latest firing is put on the stamp, which the
        # simulated sensor reached one firing step (SWEEP_NS / 64) after it.
        shift = bf.SWEEP_NS // 64 if stamp_mode == "end_positive" else 0
        assert np.abs(got - sweep.t_ns[sweep.keep] - shift).max() < 1000


def test_end_stamped_positive_offsets_keep_their_times_when_a_sweeps_tail_has_no_returns(tmp_path):
    """A driver that drops no-return points sends a sweep that ends on open sky without its last
    points: its own latest offset is short of the sweep, which shifted all its point times later by
    the missing part (25 ms here). The topic's recent sweeps give the length instead."""
    fmt, t0 = "ros1", 1_700_000_000_123_456_789
    ts, rng = bf.typestore(fmt), np.random.default_rng(3)
    imu_t = t0 + np.arange(0, 7 * bf.SWEEP_NS, 5_000_000, dtype=np.int64)
    msgs = [("/imu", "sensor_msgs/msg/Imu", int(t), bf.imu_msg(ts, int(t), [0.0, 0.0, 0.0], [0.0, 0.0, 9.81]))
            for t in imu_t]
    sweeps = []
    for k in range(6):
        sw = bf.make_sweep(rng, t0 + k * bf.SWEEP_NS, nan_fraction=0.0)
        if k == 3:  # the last quarter of the sweep saw nothing
            m = sw.t_ns - sw.stamp_ns < 3 * bf.SWEEP_NS // 4
            sw = bf.Sweep(sw.stamp_ns, sw.xyz[m], sw.t_ns[m], sw.ring[m], sw.intensity[m])
        sweeps.append(sw)
        msgs.append(("/points", "sensor_msgs/msg/PointCloud2", sw.stamp_ns + bf.SWEEP_NS,
                     bf.cloud_msg(ts, sw, "velodyne", "end_positive", organised=False)))
    msgs.sort(key=lambda m: m[2])
    path = bf.write_bag(bf.bag_path(tmp_path, fmt), fmt, msgs)
    extract_sequence(path, bf.sequence_params("velodyne", stamp="end"), tmp_path / "out")
    reader = ScanReader(tmp_path / "out")
    assert reader.n == 6
    for (i, xyz, dt_s), sweep in zip(reader, sweeps):
        got = reader.index.t_start_ns[i] + np.rint(dt_s * 1e9).astype(np.int64)
        # every sweep, the short one too, one firing step late (see the test above), within float32
        assert np.abs(got - sweep.t_ns - bf.SWEEP_NS // 64).max() < 1000, i


def test_big_endian_and_row_padded_clouds(tmp_path):
    rec = bf.simple_recording(tmp_path, "mcap", "ouster", big_endian=True, row_pad=24)
    extract_sequence(rec.path, bf.sequence_params("ouster"), tmp_path / "out")
    for (i, xyz, dt_s), sweep in zip(ScanReader(tmp_path / "out"), rec.sweeps):
        assert np.array_equal(xyz, sweep.xyz[sweep.keep].astype(np.float64))
        assert np.array_equal(np.rint(dt_s * 1e9).astype(np.int64), sweep.t_ns[sweep.keep] - sweep.t_ns[sweep.keep].min())


def test_extraction_is_byte_identical(tmp_path):
    rec = bf.simple_recording(tmp_path, "sqlite3", "velodyne")
    p = bf.sequence_params("velodyne")
    extract_sequence(rec.path, p, tmp_path / "a")
    extract_sequence(rec.path, p, tmp_path / "b")
    names = sorted(f.name for f in (tmp_path / "a").iterdir())
    assert names == ["extract.json", "imu.parquet", "points.parquet", "scans.parquet"]
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_split_ros1_recording_reads_all_parts(tmp_path):
    """A directory of .bag files (a split recording) is read as one, in time order."""
    whole = bf.simple_recording(tmp_path, "ros1", "velodyne", n_scans=4)
    split = tmp_path / "split"
    split.mkdir()
    from kiss_imu.io.bag import iter_messages, open_bag
    with open_bag(whole.path) as r:
        msgs = [(c.topic, c.msgtype, t, m) for c, t, m in iter_messages(r, whole.path, r.connections)]
    mid = len(msgs) // 2
    bf.write_bag(split / "rec_0.bag", "ros1", msgs[:mid])
    bf.write_bag(split / "rec_1.bag", "ros1", msgs[mid:])
    p = bf.sequence_params("velodyne")
    extract_sequence(whole.path, p, tmp_path / "a")
    extract_sequence(split, p, tmp_path / "b")
    for name in ("points.parquet", "scans.parquet", "imu.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_empty_and_sparse_scans_are_skipped_and_counted(tmp_path):
    rec = bf.simple_recording(tmp_path, "mcap", "ouster", n_scans=5, empty_scans=(1, 3))
    s = extract_sequence(rec.path, bf.sequence_params("ouster"), tmp_path / "out")
    reader = ScanReader(tmp_path / "out")
    assert reader.n == 3
    assert reader.index.stamp_ns.tolist() == [rec.sweeps[k].stamp_ns for k in (0, 2, 4)]
    assert reader.index.scan.tolist() == [0, 1, 2]
    rep = {r["kind"]: r for r in s["repairs"]}
    assert rep["empty_scan_skipped"]["count"] == 2
    assert rep["empty_scan_skipped"]["times_ns"] == [rec.sweeps[1].stamp_ns, rec.sweeps[3].stamp_ns]
    # min_points above a sweep's size: every scan is sparse -> a clear error, no artifact
    with pytest.raises(Exception, match="no scan kept out of 5 messages.*min_points"):
        extract_sequence(rec.path, bf.sequence_params("ouster", lidar={"min_points": 10_000}), tmp_path / "o2")
    assert not (tmp_path / "o2").exists()
