"""PointCloud2 decoding against the values packed into the bytes, and point-time layouts."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from bagfactory import NP, cloud_bytes
from kiss_imu.errors import InputError
from kiss_imu.io.pointcloud2 import (cloud_array, decode_cloud, point_times_ns, resolve_time_layout,
                                     TimeLayout)

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def _msg(fields, step, values, big_endian=False, h=1, row_pad=0, rng=None, stamp_ns=0):
    rng = rng or np.random.default_rng(1)
    recs = cloud_bytes(values, fields, step, big_endian, rng)
    n = len(recs)
    w = n // h
    rows = recs.reshape(h, w * step)
    if row_pad:
        rows = np.concatenate([rows, rng.integers(0, 256, (h, row_pad), dtype=np.uint8)], axis=1)
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="l"), height=h, width=w,
        fields=[T["sensor_msgs/msg/PointField"](name=nm, offset=o, datatype=d, count=1) for nm, d, o in fields],
        is_bigendian=big_endian, point_step=step, row_step=w * step + row_pad,
        data=rows.reshape(-1).copy(), is_dense=False)


def _all_types(rng, n):
    """One field per datatype at unaligned offsets, with values spanning each type's range."""
    fields, vals, off = [], {}, 1  # offset 1: nothing is aligned
    for code, kind in NP.items():
        dt = np.dtype(kind)
        name = f"f{code}"
        if dt.kind == "f":
            v = rng.normal(0, 1e3, n).astype(dt)
        else:
            info = np.iinfo(dt)
            v = rng.integers(info.min, info.max, n, dtype=dt, endpoint=True)
        fields.append((name, code, off))
        vals[name] = v
        off += dt.itemsize + 1  # one padding byte between fields
    return fields, off + 3, vals


@pytest.mark.parametrize("big_endian", [False, True])
def test_every_datatype_decodes_to_the_packed_values(big_endian):
    rng = np.random.default_rng(7)
    fields, step, vals = _all_types(rng, 50)
    arr = cloud_array(_msg(fields, step, vals, big_endian=big_endian))
    for name, v in vals.items():
        assert np.array_equal(arr[name].astype(v.dtype), v), name
    # the decoder must not return byte-swapped garbage for the other endianness
    swapped = cloud_array(_msg(fields, step, vals, big_endian=not big_endian))
    assert np.array_equal(swapped["f6"].astype(np.uint32), vals["f6"])


def test_organised_cloud_with_row_padding_drops_padding_bytes():
    rng = np.random.default_rng(3)
    fields = [("x", 7, 0), ("y", 7, 4), ("z", 7, 8), ("t", 6, 12)]
    n = 6 * 10
    vals = {"x": rng.normal(size=n), "y": rng.normal(size=n), "z": rng.normal(size=n),
            "t": np.arange(n, dtype=np.uint32) * 1000}
    msg = _msg(fields, 20, vals, h=6, row_pad=13, rng=rng)  # 4 bytes point padding, 13 row padding
    arr = cloud_array(msg)
    assert arr.shape == (n,)
    assert np.array_equal(arr["x"], vals["x"].astype(np.float32))
    assert np.array_equal(arr["t"], vals["t"])


def test_count_greater_than_one_is_a_subarray():
    msg = _msg([("x", 7, 0), ("y", 7, 4), ("z", 7, 8)], 16, {"x": np.ones(3), "y": np.ones(3), "z": np.ones(3)})
    msg.fields[0].count = 3  # x now covers x,y,z as float32[3]
    msg.fields[:] = msg.fields[:1]
    assert cloud_array(msg)["x"].shape == (3, 3)


def test_truncated_data_is_an_error_naming_sizes():
    msg = _msg([("x", 7, 0), ("y", 7, 4), ("z", 7, 8)], 12, {c: np.ones(10) for c in "xyz"})
    msg.data = msg.data[:-12]
    with pytest.raises(InputError, match=r"108 bytes.*needs 120"):
        cloud_array(msg)


def test_field_past_point_step_and_unknown_datatype_are_errors():
    msg = _msg([("x", 7, 0), ("y", 7, 4), ("z", 7, 8)], 12, {c: np.ones(2) for c in "xyz"})
    msg.fields[2].offset = 10
    with pytest.raises(InputError, match="'z' at offset 10.*point_step 12"):
        cloud_array(msg)
    msg.fields[2].offset, msg.fields[2].datatype = 8, 9
    with pytest.raises(InputError, match="'z' has datatype 9"):
        cloud_array(msg)


def test_auto_layouts_and_unknown_layout_message():
    assert resolve_time_layout(["x", "time"]) == TimeLayout("time", 10**9, "relative", "start")
    assert resolve_time_layout(["x", "t"], stamp="end") == TimeLayout("t", 1, "relative", "end")
    assert resolve_time_layout(["timestamp"]) == TimeLayout("timestamp", 10**9, "absolute", "start")
    assert resolve_time_layout(["offset_time"], "offset_time", "us", "relative").unit_ns == 1000
    with pytest.raises(InputError, match=r"fields \['x', 'y', 'z', 'stamp_us'\].*lidar.time_field"):
        resolve_time_layout(["x", "y", "z", "stamp_us"], where="rec.bag")
    with pytest.raises(InputError, match=r"'stamp_us' has no known layout.*time_unit"):
        resolve_time_layout(["x", "stamp_us"], time_field="stamp_us")
    with pytest.raises(InputError, match=r"'tt' is not a field.*\['x', 't'\]"):
        resolve_time_layout(["x", "t"], time_field="tt")


def test_point_times_closed_forms():
    stamp = 1_600_000_000_000_000_000
    # Velodyne, stamp at the end, negative offsets: t = stamp + offset, exact for float32 values.
    off = np.float32([-0.1, -0.05, -1e-3, 0.0])
    got = point_times_ns(off, stamp, TimeLayout("time", 10**9, "relative", "end"), 4)
    want = [stamp + round(Fraction(float(v)) * 10**9) for v in off]
    assert got.tolist() == want
    # Stamp at the end but positive offsets from the start: the latest point lands on the stamp.
    off = np.float32([0.0, 0.025, 0.05, 0.1])
    got = point_times_ns(off, stamp, TimeLayout("time", 10**9, "relative", "end"), 4)
    assert got[-1] == stamp and got[0] == stamp - round(Fraction(float(off[-1])) * 10**9)
    # Ouster uint32 ns from the start: exact integers.
    got = point_times_ns(np.uint32([0, 7, 99_999_999]), stamp, TimeLayout("t", 1, "relative", "start"), 3)
    assert got.tolist() == [stamp, stamp + 7, stamp + 99_999_999]
    # Absolute float64 seconds at epoch scale: the nearest ns to the value's exact binary value.
    v = np.array([1_700_000_000.1234567, 1_700_000_000.0000001])
    got = point_times_ns(v, stamp, TimeLayout("timestamp", 10**9, "absolute", "start"), 2)
    assert got.tolist() == [round(Fraction(float(x)) * 10**9) for x in v]


def test_nan_points_dropped_with_their_own_times():
    n = 40
    x = np.arange(n, dtype=np.float32) + 1
    x[[3, 17, 18, 39]] = np.nan
    vals = {"x": x, "y": x * 2, "z": np.ones(n), "t": np.arange(n, dtype=np.uint32) * 1000,
            "ring": np.arange(n) % 4, "intensity": np.arange(n) * 0.5}
    fields = [("x", 7, 0), ("y", 7, 4), ("z", 7, 8), ("t", 6, 12), ("ring", 4, 16), ("intensity", 7, 20)]
    msg = _msg(fields, 24, vals, stamp_ns=5_000)
    c = decode_cloud(msg, resolve_time_layout([f[0] for f in fields]), 5_000)
    keep = np.isfinite(x)
    assert c.n_nonfinite == 4 and len(c.t_ns) == keep.sum()
    # x = index + 1 and t = index * 1000: every kept point carries its own time
    assert np.array_equal(c.t_ns, 5_000 + (c.xyz[:, 0].astype(np.int64) - 1) * 1000)
    assert np.array_equal(c.ring, (np.arange(n) % 4)[keep].astype(np.uint16))
    assert np.array_equal(c.intensity, (np.arange(n) * 0.5)[keep].astype(np.float32))


def test_zero_points_dropped_only_when_asked():
    vals = {"x": np.float32([0, 1, 0]), "y": np.float32([0, 0, 0]), "z": np.float32([0, 0, 0]),
            "t": np.uint32([0, 1, 2])}
    fields = [("x", 7, 0), ("y", 7, 4), ("z", 7, 8), ("t", 6, 12)]
    lay = resolve_time_layout(["x", "y", "z", "t"])
    assert decode_cloud(_msg(fields, 16, vals), lay, 0, drop_zero=True).t_ns.tolist() == [1]
    c = decode_cloud(_msg(fields, 16, vals), lay, 0, drop_zero=False)
    assert c.t_ns.tolist() == [0, 1, 2] and c.n_zero == 0


def test_no_time_field_puts_every_point_at_the_stamp():
    lay = resolve_time_layout(["x", "y", "z"], time_field="none")
    assert point_times_ns(None, 123, lay, 3).tolist() == [123, 123, 123]
