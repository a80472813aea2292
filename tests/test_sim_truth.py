"""truth.parquet and sim.json describe what was recorded: schema, labels, realised IMU errors."""

import json

import numpy as np
import pyarrow.parquet as pq
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from kiss_imu.config.sim import SimulationParams
from kiss_imu.sim.simulate import write_sequence

COLUMNS = ["t_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz", "fx", "fy", "fz",
           "bgx", "bgy", "bgz", "bax", "bay", "baz", "motion", "degenerate"]


def params() -> SimulationParams:
    return SimulationParams.model_validate({
        "scenes": {"g": {"kind": "garden", "margin_m": 15.0, "trees_per_ha": 300.0, "bushes_per_ha": 300.0,
                         "degenerate_radius_m": 6.0, "open_radius_m": 12.0}},
        "platforms": {"p": {"kind": "quadruped", "speed_mps": 1.5, "turns_per_min": 0.0, "meander_deg": 0.0}},
        "units": {"u": {"rate_hz": 100.0, "seed": 9, "topic": "/ouster/imu"}},
        "lidars": {"l": {"layout": "ouster", "beams": 8, "columns": 64, "topic": "/ouster/points", "point_step": 48}},
        "sequences": {"s": {"scene": "g", "platform": "p", "unit": "u", "lidar": "l", "seed": 3, "duration_s": 30.0,
                            "rest_s": 2.0, "degenerate_s": [20.0, 30.0], "format": "mcap"}}})


def test_truth_schema_labels_and_realised_errors(tmp_path):
    sim = params()
    write_sequence(sim, "s", tmp_path)
    truth = pq.read_table(tmp_path / "truth.parquet").to_pandas()
    assert list(truth.columns) == COLUMNS
    t = truth["t_ns"].to_numpy()
    assert t.dtype == np.int64 and (np.diff(t) == 10_000_000).all()  # 100 Hz, strictly increasing
    q = truth[["qx", "qy", "qz", "qw"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    rel = (t - t[0]) / 1e9
    assert (truth["motion"][rel < 2.0] == "static").all() and set(truth["motion"][rel > 4.0]) == {"trot"}
    deg = truth["degenerate"].to_numpy()
    # Straight path at 1.5 m/s: objects are gone within 12 m of the 20-30 s stretch, so nothing
    # within 6 m from 20 - (12 - 6) / 1.5 = 16 s on; dense objects make the early part well-posed.
    assert deg[rel >= 20.0].all() and deg[rel < 14.0].mean() < 0.2
    meta = json.loads((tmp_path / "sim.json").read_text())
    err = meta["imu_errors"]
    # The bag's gyro during the rest equals G f + bias (scale/misalignment act on a zero rate).
    with AnyReader([tmp_path / "recording"], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        conns = [c for c in r.connections if c.topic == "/ouster/imu"]
        msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]
    gyro = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in msgs])
    rest = rel < 1.9
    f_rest = truth[["fx", "fy", "fz"]].to_numpy()[rest].mean(0)
    expected = np.array(err["g_sensitivity"]) @ f_rest + truth[["bgx", "bgy", "bgz"]].to_numpy()[rest].mean(0)
    noise = sim.units["u"].gyro_noise_density * np.sqrt(100.0) / np.sqrt(rest.sum())
    np.testing.assert_allclose(gyro[rest].mean(0), expected, atol=5 * noise)
    b0 = np.array(err["gyro_bias_fixed"]) + np.array(err["gyro_bias_seq"])
    np.testing.assert_allclose(truth[["bgx", "bgy", "bgz"]].to_numpy()[0], b0, atol=1e-15)
    assert np.abs(b0).max() > 10 * noise  # the bias is visible above the noise
