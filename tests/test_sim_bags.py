"""Bags read back with rosbags AnyReader carry exactly the layout, times and rings written."""

import hashlib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from kiss_imu.io.tum import read_tum
from kiss_imu.sim.bag_writer import ouster_points, velodyne_points
from kiss_imu.sim.simulate import build, sweeps, write_sequence
from simconf import sim_params

DTYPES = {2: "u1", 4: "<u2", 6: "<u4", 7: "<f4", 8: "<f8"}


def read_all(bag: Path):
    out = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, r.deserialize(raw, conn.msgtype)))
    return out


@pytest.mark.parametrize("fmt", ["mcap", "sqlite3", "ros1"])
@pytest.mark.parametrize("layout", ["velodyne", "ouster"])
def test_roundtrip(tmp_path, fmt, layout):
    sim = sim_params(fmt, layout)
    meta = write_sequence(sim, "s", tmp_path)
    bag = tmp_path / ("recording.bag" if fmt == "ros1" else "recording")
    msgs = read_all(bag)
    seq, lp = sim.sequences["s"], sim.lidars["l"]
    t0 = seq.start_time_ns
    # The same sweeps again, from a fresh model and the same random stream.
    again = list(sweeps(build(sim, "s")))
    clouds = msgs[lp.topic]
    assert len(clouds) == len(again) == meta["counts"]["sweeps"] == 35
    for (t_bag, msg), sw in zip(clouds, again):
        names = {f.name: (f.offset, f.datatype) for f in msg.fields}
        dtype = np.dtype({"names": list(names), "formats": [DTYPES[d] for _, d in names.values()],
                          "offsets": [o for o, _ in names.values()], "itemsize": msg.point_step})
        pts = np.frombuffer(msg.data.tobytes(), dtype)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert stamp == t_bag
        if layout == "velodyne":
            assert names == {"x": (0, 7), "y": (4, 7), "z": (8, 7), "intensity": (12, 7), "ring": (16, 4),
                             "time": (18, 7)}
            assert msg.point_step == 22 and msg.height == 1 and msg.width == sw.hit.sum()
            assert stamp == t0 + sw.column_ns[-1]  # header = sweep end
            expect_stamp, expect = velodyne_points(sw, 22)
            assert pts["time"].max() == 0.0 and pts["time"].min() < -0.09
            # Every point's absolute time is one of its sweep's column times.
            # Every point's absolute time is its column's time (float32 seconds: within 100 ns).
            t_rel = stamp - t0 + np.round(pts["time"].astype(np.float64) * 1e9).astype(np.int64)
            col = np.repeat(sw.column_ns, sw.hit.sum(0))  # column-major order, hits only
            assert np.abs(t_rel - col).max() < 100
            assert not np.isnan(pts["x"]).any()
        else:
            assert names == {"x": (0, 7), "y": (4, 7), "z": (8, 7), "intensity": (16, 7), "t": (20, 6),
                             "reflectivity": (24, 4), "ring": (26, 4), "ambient": (28, 4), "range": (32, 6)}
            assert msg.point_step == 48 and (msg.height, msg.width) == (8, 64) and msg.row_step == 48 * 64
            assert stamp == t0 + sw.column_ns[0]  # header = sweep start
            expect_stamp, expect = ouster_points(sw)
            img = pts.reshape(8, 64)
            np.testing.assert_array_equal(img["t"][3], sw.column_ns - sw.column_ns[0])
            np.testing.assert_array_equal(img["ring"][:, 0], np.arange(8))
            assert np.isnan(img["x"][~sw.hit]).all() and (img["range"][~sw.hit] == 0).all()
        assert t0 + expect_stamp == stamp
        assert msg.data.tobytes() == expect.tobytes()  # bit-exact payload
        np.testing.assert_array_equal(pts["ring"], expect["ring"].ravel())
    # IMU: every sample, in order, equal to the ideal truth (error model off).
    imu = msgs[sim.units["u"].topic]
    truth = pq.read_table(tmp_path / "truth.parquet").to_pandas()
    assert len(imu) == len(truth) == 701
    t_imu = np.array([t for t, _ in imu])
    np.testing.assert_array_equal(t_imu, truth["t_ns"].to_numpy())
    gyro = np.array([[g.angular_velocity.x, g.angular_velocity.y, g.angular_velocity.z] for _, g in imu])
    np.testing.assert_array_equal(gyro, truth[["wx", "wy", "wz"]].to_numpy())
    tf = msgs["/tf_static"][0][1].transforms[0]
    got = [tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z,
           tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z, tf.transform.rotation.w]
    np.testing.assert_allclose(got, sim.platforms["p"].T_imu_lidar)
    # gt.tum is the truth table's pose.
    t_gt, xyz, q = read_tum(tmp_path / "gt.tum")
    np.testing.assert_array_equal(t_gt, truth["t_ns"].to_numpy())
    np.testing.assert_allclose(xyz, truth[["x", "y", "z"]].to_numpy(), atol=1e-9)


def _digest(d: Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_same_params_give_byte_identical_outputs(tmp_path, fmt):
    sim = sim_params(fmt, "ouster", imu_errors=True)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_sequence(sim, "s", tmp_path / "a")
    write_sequence(sim, "s", tmp_path / "b")
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert len(a) >= 4 and a == b
    other = sim.model_copy(update={"sequences": {"s": sim.sequences["s"].model_copy(update={"seed": 6})}})
    (tmp_path / "c").mkdir()
    write_sequence(other, "s", tmp_path / "c")
    c = _digest(tmp_path / "c")
    assert c["truth.parquet"] != a["truth.parquet"]
