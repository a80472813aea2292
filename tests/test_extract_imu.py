"""IMU units, gravity check and stamp repairs; extrinsic from tf_static; ground truth sources."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

import bagfactory as bf
from kiss_imu.errors import InputError, ParamsError
from kiss_imu.io.extract import extract_sequence, extrinsic_matrix, lookup_tf
from kiss_imu.io.scans import read_extrinsic, read_imu

T0 = 1_700_000_000_000_000_000


def _static_imu(n, rng, scale_acc=1.0, scale_gyro=1.0):
    vals = np.column_stack([rng.normal(0, 0.005, (n, 3)) * scale_gyro,
                            (rng.normal(0, 0.02, (n, 3)) + [0, 0, 9.80665]) * scale_acc])
    return vals


def test_units_deg_s_and_g_are_converted(tmp_path):
    rng = np.random.default_rng(0)
    t = T0 + np.arange(100) * 5_000_000
    si = _static_imu(100, rng)
    written = np.column_stack([np.rad2deg(si[:, :3]), si[:, 3:] / 9.80665])
    rec = bf.simple_recording(tmp_path, "ros1", imu_t=t, imu_vals=written)
    p = bf.sequence_params(imu={"gyro_unit": "deg/s", "accel_unit": "g"})
    s = extract_sequence(rec.path, p, tmp_path / "out")
    got = read_imu(tmp_path / "out")[["gx", "gy", "gz", "ax", "ay", "az"]].to_numpy()
    np.testing.assert_allclose(got, si, rtol=1e-14, atol=1e-15)
    assert s["warnings"] == []
    assert s["imu"]["static_accel_norm"] == pytest.approx(9.80665, abs=0.01)


def test_wrong_accel_unit_warns_with_the_fix(tmp_path, caplog):
    rng = np.random.default_rng(1)
    t = T0 + np.arange(100) * 5_000_000
    si = _static_imu(100, rng)
    si[:, 3:] /= 9.80665  # the bag holds g but params say m/s^2
    rec = bf.simple_recording(tmp_path, "mcap", imu_t=t, imu_vals=si)
    with caplog.at_level(logging.WARNING):
        s = extract_sequence(rec.path, bf.sequence_params(), tmp_path / "out")
    assert len(s["warnings"]) == 1 and "set imu.accel_unit: g" in s["warnings"][0]
    assert "static acceleration magnitude 1.000" in caplog.text


def test_imu_out_of_order_duplicates_and_gaps_are_repaired_and_counted(tmp_path):
    rng = np.random.default_rng(2)
    good = T0 + np.arange(120, dtype=np.int64) * 5_000_000
    good = np.delete(good, np.arange(60, 80))  # a 0.105 s gap after sample 59
    t = good.copy()
    t[[10, 11]] = t[[11, 10]]                  # one swapped pair -> one late sample
    t = np.insert(t, 30, t[29])                # duplicate stamp
    vals = _static_imu(len(t), rng)
    rec = bf.simple_recording(tmp_path, "sqlite3", imu_t=t, imu_vals=vals)
    s = extract_sequence(rec.path, bf.sequence_params(imu={"gap_warn_s": 0.05}), tmp_path / "out")
    imu = read_imu(tmp_path / "out")
    assert np.array_equal(imu.t_ns.to_numpy(), good)
    assert np.all(np.diff(imu.t_ns.to_numpy()) > 0)
    # the sample written first at a duplicated stamp is the one kept; sorted values follow their stamps
    order = np.argsort(t, kind="stable")
    keep = np.ones(len(t), bool)
    keep[1:] = np.diff(t[order]) != 0
    np.testing.assert_array_equal(imu.gx.to_numpy(), vals[order][keep, 0])
    rep = {r["kind"]: r for r in s["repairs"]}
    assert rep["imu_out_of_order_sorted"]["count"] == 1
    assert rep["imu_out_of_order_sorted"]["times_ns"] == [int(good[10])]
    assert rep["imu_duplicate_dropped"]["count"] == 1
    assert rep["imu_duplicate_dropped"]["times_ns"] == [int(good[29])]
    assert rep["imu_gap"]["count"] == 1
    assert rep["imu_gap"]["times_ns"] == [int(good[59])]
    assert rep["imu_gap"]["gap_s"] == [pytest.approx(0.105)]


def test_an_imu_stamp_off_its_clock_is_dropped_and_counted(tmp_path):
    # An unset stamp (0) received in order: sorted in, it would start the stream 1.7e9 s early.
    t = T0 + np.arange(120, dtype=np.int64) * 5_000_000
    t[40] = 0
    rec = bf.simple_recording(tmp_path, "mcap", imu_t=t, imu_vals=_static_imu(120, np.random.default_rng(5)))
    s = extract_sequence(rec.path, bf.sequence_params(), tmp_path / "out")
    np.testing.assert_array_equal(read_imu(tmp_path / "out").t_ns.to_numpy(), np.delete(t, 40))
    rep = {r["kind"]: r for r in s["repairs"]}
    assert rep["imu_stamp_off_clock_dropped"]["count"] == 1 and rep["imu_stamp_off_clock_dropped"]["times_ns"] == [0]
    assert not any(k.startswith("imu_") and k != "imu_stamp_off_clock_dropped" for k in rep)  # no gap, no sort
    assert s["time_span"]["imu_start_ns"] == T0


def test_imu_stamps_that_jump_back_are_refused_not_sorted_in(tmp_path):
    t = T0 + np.arange(120, dtype=np.int64) * 5_000_000
    t[60:] -= 500_000_000  # a clock reset halfway: sorted, two motions would interleave
    rec = bf.simple_recording(tmp_path, "ros1", imu_t=t, imu_vals=_static_imu(120, np.random.default_rng(6)))
    with pytest.raises(InputError) as exc:
        extract_sequence(rec.path, bf.sequence_params(), tmp_path / "out")
    assert (f"topic /imu: the stamps jump back by 0.495000 s at sample 60 ({t[60]} ns, after {t[59]} ns); "
            "expected increasing stamps, or reordering within imu.gap_warn_s = 0.05 s") in str(exc.value)
    assert str(rec.path) in str(exc.value) and not (tmp_path / "out").exists()


def test_imu_messages_without_rate_estimates_are_refused(tmp_path):
    t = T0 + np.arange(120, dtype=np.int64) * 5_000_000
    bad = int(t[50]) + 2_500_000
    extra = [("/imu", "sensor_msgs/msg/Imu", bad,
              lambda ts: bf.imu_msg(ts, bad, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81], gyro_cov0=-1.0))]
    rec = bf.simple_recording(tmp_path, "sqlite3", imu_t=t, imu_vals=_static_imu(120, np.random.default_rng(7)),
                              extra=extra)
    with pytest.raises(InputError) as exc:
        extract_sequence(rec.path, bf.sequence_params(), tmp_path / "out")
    assert (f"topic /imu: the message stamped {bad} ns has angular_velocity_covariance[0] = -1, which "
            "sensor_msgs/Imu defines as 'no estimate of this field'") in str(exc.value)


def test_extrinsic_params_forms_and_rigidity_check():
    q = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_quat()
    T = extrinsic_matrix([1, 2, 3, *q])
    np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q).as_matrix())
    np.testing.assert_allclose(extrinsic_matrix(T.reshape(-1).tolist()), T)
    with pytest.raises(ParamsError, match="quaternion norm"):
        extrinsic_matrix([0, 0, 0, 0, 0, 0, 2])
    bad = np.eye(4)
    bad[0, 0] = 2
    with pytest.raises(ParamsError, match="T_imu_lidar.*not a rigid transform"):
        extrinsic_matrix(bad.reshape(-1).tolist())


def _pose(xyz, euler):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", euler).as_matrix()
    T[:3, 3] = xyz
    return T


def test_extrinsic_from_tf_static_chains_through_base_link(tmp_path):
    T_base_imu = _pose([0.1, 0.0, 0.2], [0, 0, np.pi / 2])
    T_base_lidar = _pose([0.3, -0.1, 0.5], [0.05, 0.02, -0.4])
    edges = [("base_link", "imu", T_base_imu[:3, 3], Rotation.from_matrix(T_base_imu[:3, :3]).as_quat()),
             ("/base_link", "lidar", T_base_lidar[:3, 3], Rotation.from_matrix(T_base_lidar[:3, :3]).as_quat())]
    extra = [("/tf_static", "tf2_msgs/msg/TFMessage", T0, lambda ts: bf.tf_static_msg(ts, T0, edges))]
    rec = bf.simple_recording(tmp_path, "ros1-lz4", t0_ns=T0 + 1, extra=extra)
    s = extract_sequence(rec.path, bf.sequence_params(extrinsic={"from_tf_static": True}), tmp_path / "out")
    assert s["extrinsic_source"] == "tf_static"
    np.testing.assert_allclose(read_extrinsic(tmp_path / "out"), np.linalg.inv(T_base_imu) @ T_base_lidar,
                               atol=1e-12)
    assert lookup_tf([("a", "b", T_base_imu)], "a", "c") is None


def test_tf_static_without_a_path_names_frames(tmp_path):
    edges = [("base_link", "gps", [0, 0, 1], [0, 0, 0, 1])]
    extra = [("/tf_static", "tf2_msgs/msg/TFMessage", T0, lambda ts: bf.tf_static_msg(ts, T0, edges))]
    rec = bf.simple_recording(tmp_path, "mcap", t0_ns=T0 + 1, extra=extra)
    with pytest.raises(InputError, match=r"no path from IMU frame 'imu' to LiDAR frame 'lidar'; frames found: "
                                         r"\['base_link', 'gps'\]"):
        extract_sequence(rec.path, bf.sequence_params(extrinsic={"from_tf_static": True}), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def _gt_truth(n=20, seed=3):
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    xyz = rng.normal(0, 5, (n, 3))
    R = Rotation.from_rotvec(rng.normal(0, 1, (n, 3)))
    return t, xyz, R


def _T_imu_lidar():
    return _pose([0.2, -0.1, 0.3], [0.1, 0.2, -0.3])


def _check_gt(out, t, xyz_imu, R_imu):
    gt = pd.read_parquet(out / "gt.parquet")
    assert list(gt.columns) == ["t_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]
    assert np.array_equal(gt.t_ns.to_numpy(), t)
    np.testing.assert_allclose(gt[["x", "y", "z"]].to_numpy(), xyz_imu, atol=1e-8)
    R_got = Rotation.from_quat(gt[["qx", "qy", "qz", "qw"]].to_numpy())
    assert (R_got.inv() * R_imu).magnitude().max() < 1e-8


@pytest.mark.parametrize("fmt", ["tum", "kitti", "csv"])
def test_ground_truth_files_of_the_lidar_mapped_to_imu(tmp_path, fmt):
    """Poses of the LiDAR in world become poses of the IMU: T_W_I = T_W_L inv(T_I_L) (4x4 products)."""
    t, xyz_l, R_l = _gt_truth()
    T_il = _T_imu_lidar()
    T_wl = np.tile(np.eye(4), (len(t), 1, 1))
    T_wl[:, :3, :3], T_wl[:, :3, 3] = R_l.as_matrix(), xyz_l
    T_wi = T_wl @ np.linalg.inv(T_il)
    rec = bf.simple_recording(tmp_path, "ros1", t0_ns=T0)
    q = R_l.as_quat()
    sec = [f"{ti // 10**9}.{ti % 10**9:09d}" for ti in t]
    gt = {"frame": "lidar", "format": fmt, "path": "gt.txt"}
    if fmt == "tum":
        (tmp_path / "gt.txt").write_text("# t x y z qx qy qz qw\n" + "\n".join(
            f"{s} {' '.join(repr(float(v)) for v in (*p, *qq))}" for s, p, qq in zip(sec, xyz_l, q)) + "\n")
    elif fmt == "kitti":
        (tmp_path / "gt.txt").write_text("\n".join(" ".join(repr(float(v)) for v in M[:3].reshape(-1)) for M in T_wl))
        rel = [f"{(ti - T0) / 1e9:.6f}" for ti in t]
        (tmp_path / "times.txt").write_text("\n".join(rel))
        gt.update(times_path="times.txt", time_offset_s=T0 / 1e9)
    else:
        pd.DataFrame({"#time": sec, "px": xyz_l[:, 0], "py": xyz_l[:, 1], "pz": xyz_l[:, 2],
                      "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]}).to_csv(tmp_path / "gt.txt",
                                                                                      index=False)
        gt.update(columns={"t": "time", "x": "px", "y": "py", "z": "pz"})
    p = bf.sequence_params(ground_truth=gt, extrinsic={"T_imu_lidar": T_il.reshape(-1).tolist()})
    s = extract_sequence(rec.path, p, tmp_path / "out", root=tmp_path)
    assert s["ground_truth"]["poses"] == len(t)
    if fmt == "kitti":  # T0 / 1e9 as a float offset: exact to within its ulp
        got = pd.read_parquet(tmp_path / "out" / "gt.parquet").t_ns.to_numpy()
        assert np.abs(got - t).max() < 300
        t = got
    _check_gt(tmp_path / "out", t, T_wi[:, :3, 3], Rotation.from_matrix(T_wi[:, :3, :3]))


@pytest.mark.parametrize("fmt,msgtype", [("mcap", "geometry_msgs/msg/PoseStamped"),
                                         ("ros1", "nav_msgs/msg/Odometry")])
def test_ground_truth_pose_topic(tmp_path, fmt, msgtype):
    t, xyz, R = _gt_truth()
    q = R.as_quat()
    make = bf.pose_msg if msgtype.endswith("PoseStamped") else bf.odom_msg
    extra = [("/gt", msgtype, int(ti), (lambda ti, p, qq: (lambda ts: make(ts, int(ti), p, qq)))(ti, p, qq))
             for ti, p, qq in zip(t, xyz, q)]
    rec = bf.simple_recording(tmp_path, fmt, t0_ns=T0, extra=extra)
    p = bf.sequence_params(ground_truth={"format": "topic", "topic": "/gt"})
    extract_sequence(rec.path, p, tmp_path / "out")
    _check_gt(tmp_path / "out", t, xyz, R)


@pytest.mark.parametrize("declared, child, ok", [("imu", "lidar", False), ("lidar", "imu", False),
                                                  ("imu", "imu", True), ("lidar", "lidar", True)])
def test_an_odometry_ground_truth_of_the_other_sensor_is_refused(tmp_path, declared, child, ok):
    t, xyz, R = _gt_truth()
    q = R.as_quat()
    extra = [("/gt", "nav_msgs/msg/Odometry", int(ti),
              (lambda ti, p, qq: (lambda ts: bf.odom_msg(ts, int(ti), p, qq, child=child)))(ti, p, qq))
             for ti, p, qq in zip(t, xyz, q)]
    rec = bf.simple_recording(tmp_path, "mcap", t0_ns=T0, extra=extra)
    p = bf.sequence_params(ground_truth={"format": "topic", "topic": "/gt", "frame": declared})
    if ok:
        assert extract_sequence(rec.path, p, tmp_path / "out")["ground_truth"]["poses"] == len(t)
        return
    with pytest.raises(InputError) as exc:
        extract_sequence(rec.path, p, tmp_path / "out", key="k")
    right = "lidar" if declared == "imu" else "imu"
    assert (f"ground-truth topic /gt gives poses of frame {child!r} (its child_frame_id)" in str(exc.value)
            and f"but sequences.k.ground_truth.frame = {declared!r}; expected frame: {right}" in str(exc.value))
    assert not (tmp_path / "out").exists()


def test_csv_missing_column_names_file_and_columns(tmp_path):
    (tmp_path / "gt.csv").write_text("time,x,y,z,qx,qy,qz,qw\n1.0,0,0,0,0,0,0,1\n")
    rec = bf.simple_recording(tmp_path, "ros1")
    p = bf.sequence_params(ground_truth={"format": "csv", "path": "gt.csv"})
    with pytest.raises(InputError, match=r"gt.csv: column\(s\) \[\"t -> 't'\"\] not found; the file has "
                                         r"\['time', 'x'"):
        extract_sequence(rec.path, p, tmp_path / "out", root=tmp_path)
    assert not (tmp_path / "out").exists()


def test_repairs_are_logged(tmp_path, caplog):
    t = T0 + np.arange(100, dtype=np.int64) * 5_000_000
    t[50] = t[49]
    rec = bf.simple_recording(tmp_path, "ros1", imu_t=t, imu_vals=_static_imu(100, np.random.default_rng(4)))
    with caplog.at_level(logging.WARNING):
        extract_sequence(rec.path, bf.sequence_params(), tmp_path / "out")
    assert f"repair imu_duplicate_dropped x1, first at {t[49]} ns" in caplog.text


def test_gap_in_clean_stream_is_reported():
    """The no-repair fast path still reports gaps (and returns the stream unchanged)."""
    from kiss_imu.io.extract import _Repairs, repair_imu
    t = np.array([0, 10, 20, 200, 210], dtype=np.int64) * 1_000_000
    v = np.arange(30, dtype=float).reshape(5, 6)
    rep = _Repairs()
    t2, v2 = repair_imu(t, v, 0.05, rep)
    assert t2 is t and v2 is v
    assert rep.as_list() == [{"kind": "imu_gap", "count": 1, "times_ns": [20_000_000], "gap_s": [0.18]}]
