"""Bad input found in review: point times on the wrong clock or unit, PCL padding fields, clouds
whose fields change, a glitched stamp, unusable IMU streams, interrupted split bags and NaN
extrinsics. Each gives a clear error, or a counted repair that loses nothing else."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
from pydantic import ValidationError

import bagfactory as bf
from kiss_imu.errors import InputError
from kiss_imu.io.extract import extract_sequence

T0 = 1_700_000_000_000_000_000


def _recording(tmp_path, n_scans=10, cloud=None, fmt="ros1", imu_vals=None):
    """IMU at 200 Hz and n_scans Velodyne-layout sweeps; `cloud(k, msg, sweep, ts)` may replace scan k's message."""
    rng = np.random.default_rng(0)
    ts = bf.typestore(fmt)
    imu_t = T0 + np.arange(0, (n_scans + 1) * bf.SWEEP_NS, 5_000_000)
    vals = imu_vals if imu_vals is not None else np.tile([0, 0, 0, 0, 0, 9.81], (len(imu_t), 1))
    msgs = [("/imu", "sensor_msgs/msg/Imu", int(t), bf.imu_msg(ts, int(t), v[:3], v[3:])) for t, v in zip(imu_t, vals)]
    sweeps = []
    for k in range(n_scans):
        sw = bf.make_sweep(rng, T0 + k * bf.SWEEP_NS, nan_fraction=0)
        sweeps.append(sw)
        msg = bf.cloud_msg(ts, sw, "velodyne", rng=rng)
        if cloud is not None:
            msg = cloud(k, msg, sw, ts)
        msgs.append(("/points", "sensor_msgs/msg/PointCloud2", T0 + (k + 1) * bf.SWEEP_NS, msg))
    msgs.sort(key=lambda m: m[2])
    return bf.write_bag(bf.bag_path(tmp_path, fmt), fmt, msgs), sweeps


def _custom_cloud(ts, sw, fields, step, values):
    """A cloud of `sw` with the given (name, datatype, offset) fields, including PCL's '_' padding."""
    rng = np.random.default_rng(1)
    named = [f for f in fields if f[0] != "_"]
    recs = bf.cloud_bytes(values, named, step, False, rng)
    T = ts.types
    pf = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=1) for n, d, o in fields]
    return T["sensor_msgs/msg/PointCloud2"](
        header=bf.header(ts, sw.stamp_ns, "lidar"), height=1, width=len(recs), fields=pf, is_bigendian=False,
        point_step=step, row_step=step * len(recs), data=recs.reshape(-1).copy(), is_dense=True)


def _xyz(sw):
    return {"x": sw.xyz[:, 0], "y": sw.xyz[:, 1], "z": sw.xyz[:, 2]}


def _kept_stamps(out):
    return pq.read_table(out / "scans.parquet").column("stamp_ns").to_pylist()


def _nothing_left(out):
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")] == []


def test_offsets_in_an_absolute_field_are_an_error_naming_the_field(tmp_path):
    # A 'timestamp' field (auto: absolute seconds) that holds offsets from the stamp: read as is, every
    # point would sit in 1970 while the scans' stamps are in 2023.
    fields = [("x", bf.F32, 0), ("y", bf.F32, 4), ("z", bf.F32, 8), ("timestamp", bf.F64, 16)]
    path, _ = _recording(tmp_path, 3, lambda k, m, sw, ts: _custom_cloud(
        ts, sw, fields, 24, {**_xyz(sw), "timestamp": (sw.t_ns - sw.stamp_ns) * 1e-9}))
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"rec.bag, topic /points, cloud at 1700000000000000000 ns: point times lie "
                                         r"1700000000.000 s from the header stamp with field 'timestamp' read as s "
                                         r"absolute; expected them within lidar.max_sweep_s 1.0 s"):
        extract_sequence(path, bf.sequence_params(), out)
    _nothing_left(out)
    # Told the truth, the same recording extracts with the written point times.
    s = extract_sequence(path, bf.sequence_params(lidar={"time_reference": "relative"}), out)
    assert s["lidar"]["scans_kept"] == 3


def test_a_float_t_field_under_auto_is_an_error_and_its_unit_param_reads_it(tmp_path):
    # Ouster's 't' is integer ns; a float 't' in seconds read as ns would give every point one time.
    fields = [("x", bf.F32, 0), ("y", bf.F32, 4), ("z", bf.F32, 8), ("t", bf.F64, 16)]
    path, sweeps = _recording(tmp_path, 3, lambda k, m, sw, ts: _custom_cloud(
        ts, sw, fields, 24, {**_xyz(sw), "t": (sw.t_ns - sw.stamp_ns) * 1e-9}))
    with pytest.raises(InputError, match=r"time field 't' has datatype 8 \(f8\), but time_unit auto reads 't' as "
                                         r"integer ns; set sequences.<key>.lidar.time_unit"):
        extract_sequence(path, bf.sequence_params(), tmp_path / "a")
    extract_sequence(path, bf.sequence_params(lidar={"time_unit": "s"}), tmp_path / "b")
    scans = pq.read_table(tmp_path / "b" / "scans.parquet").to_pandas()
    assert scans["t_start_ns"].tolist() == [int(sw.t_ns.min()) for sw in sweeps]
    assert scans["t_end_ns"].tolist() == [int(sw.t_ns.max()) for sw in sweeps]


def test_sweeps_with_one_time_for_all_points_are_warned_about(tmp_path):
    # time_unit 'ns' on a field holding seconds: each offset (< 0.1) rounds to 0 ns.
    path, _ = _recording(tmp_path, 4)
    s = extract_sequence(path, bf.sequence_params(lidar={"time_unit": "ns"}), tmp_path / "out", key="vel")
    assert len(s["warnings"]) == 1
    assert "4 of 4 sweeps span under 1% of the scan period 0.100 s with time field 'time' read as ns" \
        in s["warnings"][0] and "sequences.vel.lidar.time_unit" in s["warnings"][0]
    # The correct unit gives no such warning.
    assert extract_sequence(path, bf.sequence_params(), tmp_path / "ok")["warnings"] == []


def test_pcl_padding_fields_are_skipped(tmp_path):
    # pcl_ros names padding bytes '_', several times in one cloud.
    fields = [("x", bf.F32, 0), ("y", bf.F32, 4), ("z", bf.F32, 8), ("_", bf.U8, 12), ("time", bf.F32, 16),
              ("_", bf.U8, 20)]
    path, sweeps = _recording(tmp_path, 3, lambda k, m, sw, ts: _custom_cloud(
        ts, sw, fields, 24, {**_xyz(sw), "time": (sw.t_ns - sw.stamp_ns) * 1e-9}))
    s = extract_sequence(path, bf.sequence_params(), tmp_path / "out")
    assert s["lidar"]["fields"] == ["x", "y", "z", "time"]
    pts = pq.read_table(tmp_path / "out" / "points.parquet").to_pandas()
    n = len(sweeps[0].xyz)
    np.testing.assert_array_equal(pts[["x", "y", "z"]].to_numpy()[:n], sweeps[0].xyz)
    scans = pq.read_table(tmp_path / "out" / "scans.parquet").to_pandas()
    # float32 seconds hold the offsets to well under a microsecond
    assert np.abs(scans["t_end_ns"].to_numpy() - [sw.t_ns.max() for sw in sweeps]).max() < 1000


def test_a_later_cloud_without_a_field_of_the_first_names_topic_stamp_and_field(tmp_path):
    def drop_intensity(k, m, sw, ts):
        if k == 2:  # e.g. a driver restarted with another configuration
            m.fields[:] = [f for f in m.fields if f.name != "intensity"]
        return m
    path, _ = _recording(tmp_path, 3, drop_intensity)
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"rec.bag, topic /points, cloud at 1700000000200000000 ns: lacks field\(s\) "
                                         r"\['intensity'\] that the first cloud has"):
        extract_sequence(path, bf.sequence_params(), out)
    _nothing_left(out)


def test_a_ring_field_with_count_two_is_an_error(tmp_path):
    def ring_count(k, m, sw, ts):
        for f in m.fields:
            if f.name == "ring":
                f.count = 2
        return m
    path, _ = _recording(tmp_path, 2, ring_count)
    with pytest.raises(InputError, match=r"cloud at 1700000000000000000 ns: field 'ring' has count 2; expected one"):
        extract_sequence(path, bf.sequence_params(), tmp_path / "out")


@pytest.mark.parametrize("dtype, value", [(bf.I16, -1), (bf.F32, 2.5)])
def test_a_ring_that_is_no_laser_index_is_an_error(tmp_path, dtype, value):
    # int16 -1 (a driver's "no ring") cast to uint16 would read as ring 65535; float 2.5 as ring 2.
    fields = [("x", bf.F32, 0), ("y", bf.F32, 4), ("z", bf.F32, 8), ("time", bf.F32, 12), ("ring", dtype, 16)]

    def cloud(k, m, sw, ts):
        ring = (np.arange(len(sw.xyz)) % 16).astype(np.float64)
        if k == 1:
            ring[5] = value
        return _custom_cloud(ts, sw, fields, 20, {**_xyz(sw), "time": (sw.t_ns - sw.stamp_ns) * 1e-9, "ring": ring})
    path, _ = _recording(tmp_path, 3, cloud)
    out = tmp_path / "out"
    with pytest.raises(InputError, match=rf"cloud at 1700000000100000000 ns: field 'ring' holds 1 value\(s\) that "
                                         rf"are no laser ring index \(the first: .*{value}.*\); expected integers 0..65535"):
        extract_sequence(path, bf.sequence_params(), out)
    _nothing_left(out)


def test_one_stamp_glitched_ahead_loses_only_that_scan(tmp_path):
    def glitch(k, m, sw, ts):
        if k == 1:
            m.header.stamp.sec += 3600
        return m
    path, sweeps = _recording(tmp_path, 10, glitch)
    s = extract_sequence(path, bf.sequence_params(), tmp_path / "out")
    assert s["lidar"]["scans_kept"] == 9
    assert [(r["kind"], r["count"], r["times_ns"]) for r in s["repairs"]] == \
        [("scan_stamp_ahead_dropped", 1, [sweeps[1].stamp_ns + 3600 * 10**9])]
    assert _kept_stamps(tmp_path / "out") == [sw.stamp_ns for k, sw in enumerate(sweeps) if k != 1]


def test_a_duplicated_stamp_keeps_the_first_and_counts_the_second(tmp_path):
    def dup(k, m, sw, ts):
        if k == 4:
            m.header.stamp.nanosec -= bf.SWEEP_NS  # the stamp of scan 3
        return m
    path, sweeps = _recording(tmp_path, 6, dup)
    s = extract_sequence(path, bf.sequence_params(), tmp_path / "out")
    assert [(r["kind"], r["count"]) for r in s["repairs"]] == [("scan_out_of_order_dropped", 1)]
    assert _kept_stamps(tmp_path / "out") == [sw.stamp_ns for k, sw in enumerate(sweeps) if k != 4]


def test_stamps_that_jump_back_for_many_scans_are_an_error(tmp_path):
    def reset(k, m, sw, ts):
        if k >= 5:  # a clock reset: every later stamp lies before the first five
            m.header.stamp.sec -= 100
        return m
    path, _ = _recording(tmp_path, 10, reset)
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"rec.bag, topic /points: 5 of 10 clouds have a header stamp not after the "
                                         r"cloud before them \(more than 10%\)"):
        extract_sequence(path, bf.sequence_params(), out)
    _nothing_left(out)


def test_an_empty_first_cloud_without_fields_is_counted(tmp_path):
    def empty(k, m, sw, ts):
        if k == 0:
            return ts.types["sensor_msgs/msg/PointCloud2"](
                header=m.header, height=0, width=0, fields=[], is_bigendian=False, point_step=0, row_step=0,
                data=np.zeros(0, np.uint8), is_dense=True)
        return m
    path, _ = _recording(tmp_path, 4, empty)
    s = extract_sequence(path, bf.sequence_params(), tmp_path / "out")
    assert s["lidar"]["scans_kept"] == 3
    assert [(r["kind"], r["count"], r["times_ns"]) for r in s["repairs"]] == [("empty_scan_skipped", 1, [T0])]


@pytest.mark.parametrize("n_finite", [0, 1])
def test_an_imu_stream_with_under_two_finite_samples_is_an_error(tmp_path, n_finite):
    n = len(np.arange(0, 4 * bf.SWEEP_NS, 5_000_000))
    vals = np.full((n, 6), np.nan)
    vals[:n_finite] = [0, 0, 0, 0, 0, 9.81]
    path, _ = _recording(tmp_path, 3, imu_vals=vals)
    out = tmp_path / "out"
    with pytest.raises(InputError, match=rf"topic /imu: {n_finite} usable IMU samples of {n} messages "
                                         rf"\(repairs: .*'imu_nonfinite_dropped', 'count': {n - n_finite}"):
        extract_sequence(path, bf.sequence_params(), out)
    _nothing_left(out)


def test_an_interrupted_split_bag_part_is_an_error(tmp_path):
    split = tmp_path / "split"
    split.mkdir()
    bf.simple_recording(split, "ros1", n_scans=2)
    (split / "rec.bag").rename(split / "rec_0.bag")
    (split / "rec_1.bag.active").write_bytes(b"#ROSBAG V2.0\n")
    with pytest.raises(InputError, match=r"\['rec_1.bag.active'\] is an interrupted ROS1 recording part; repair it "
                                         r"with `rosbag reindex`"):
        extract_sequence(split, bf.sequence_params(), tmp_path / "out")


@pytest.mark.parametrize("values", [[0, 0, float("nan"), 0, 0, 0, 1], [float("inf")] + [0.0] * 15])
def test_a_non_finite_extrinsic_is_a_params_error(values):
    with pytest.raises(ValidationError, match=r"extrinsic.T_imu_lidar\n  Value error, expected finite numbers"):
        bf.sequence_params(extrinsic={"T_imu_lidar": values})


def test_scans_and_imu_on_two_clocks_are_an_error_naming_both_spans(tmp_path):
    # the IMU stamped from its power-up (5 s), the LiDAR from the epoch
    n = len(np.arange(0, 4 * bf.SWEEP_NS, 5_000_000))
    imu_t = 5_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000
    rec = bf.simple_recording(tmp_path, "ros1", n_scans=3, t0_ns=T0, imu_t=imu_t,
                              imu_vals=np.tile([0, 0, 0, 0, 0, 9.81], (n, 1)))
    out = tmp_path / "out"
    with pytest.raises(InputError, match=rf"rec.bag: the scans of /points span \[{T0}, \d+\] ns and the IMU samples of "
                                         rf"/imu \[5000000000, \d+\] ns, which do not overlap; expected both stamped "
                                         rf"on one clock"):
        extract_sequence(rec.path, bf.sequence_params(), out)
    _nothing_left(out)


def test_ground_truth_out_of_order_and_repeated_poses_are_counted_at_their_times(tmp_path):
    rec = bf.simple_recording(tmp_path, "ros1", n_scans=3, t0_ns=T0)
    t = T0 + np.arange(6, dtype=np.int64) * 50_000_000
    rows = [t[0], t[2], t[1], t[3], t[3], t[4], t[5]]  # t1 after t2; t3 twice
    text = "".join(f"{r // 10**9}.{r % 10**9:09d} {k} 0 0 0 0 0 1\n" for k, r in enumerate(rows))
    (tmp_path / "gt.tum").write_text(text)
    s = extract_sequence(rec.path, bf.sequence_params(ground_truth={"format": "tum", "path": "gt.tum"}),
                         tmp_path / "out", root=tmp_path)
    got = {r["kind"]: (r["count"], r["times_ns"]) for r in s["repairs"] if r["kind"].startswith("gt_")}
    assert got == {"gt_out_of_order_sorted": (1, [int(t[1])]), "gt_duplicate_dropped": (1, [int(t[3])])}
    gt = pq.read_table(tmp_path / "out" / "gt.parquet").to_pandas()
    assert gt["t_ns"].tolist() == t.tolist() and gt["x"].tolist() == [0, 2, 1, 3, 5, 6]  # the first t3 kept
