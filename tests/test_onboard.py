"""kiss-imu inspect's survey and kiss-imu add's entry on small bags whose content is known (bagfactory)."""

import numpy as np
import pytest
import yaml

from bagfactory import SWEEP_NS, simple_recording, tf_static_msg
from kiss_imu.errors import InputError, ParamsError
from kiss_imu.onboard.entry import Choices, build_entry
from kiss_imu.onboard.params_edit import append
from kiss_imu.onboard.survey import survey_bag
from scratch import ROOT

T0 = 1_700_000_000_123_456_789


@pytest.mark.parametrize("layout,stamp_mode,expect", [("velodyne", "start", "start"), ("velodyne", "end", "end"),
                                                       ("ouster", "start", "start"), ("absolute", "start", "start")])
def test_survey_time_range_and_convention(tmp_path, layout, stamp_mode, expect):
    rec = simple_recording(tmp_path, "mcap", layout=layout, stamp_mode=stamp_mode, n_scans=4)
    c = survey_bag(rec.path).clouds["/points"]
    assert c.stamp == expect
    assert c.time_field == {"velodyne": "time", "ouster": "t", "absolute": "timestamp"}[layout]
    step = SWEEP_NS // 64 * 63 * 1e-9  # the last column's time after the sweep start
    shift = SWEEP_NS * 1e-9 if stamp_mode == "end" else 0.0  # "end": stamp 100 ms after the sweep start
    lo, hi = -shift, step - shift
    assert c.offset_min_s == pytest.approx(lo, abs=1e-6) and c.offset_max_s == pytest.approx(hi, abs=1e-6)
    # Zero and non-finite returns: exactly what the sweeps hold (bagfactory writes NaNs, no zeros).
    assert c.n_nonfinite == sum(int((~s.keep).sum()) for s in rec.sweeps) and c.n_zero == 0
    assert c.organised and (c.height, c.width) == (8, 64) and c.points == [512] * 4


def test_survey_imu_unit_rate_and_gaps(tmp_path):
    t = T0 + np.arange(0, 600_000_000, 5_000_000, dtype=np.int64)   # 200 Hz
    t = np.delete(t, np.arange(40, 50))                              # a 55 ms gap
    rng = np.random.default_rng(0)
    vals = np.column_stack([rng.normal(0, 0.001, (len(t), 3)), np.tile([0, 0, 1.0], (len(t), 1))])  # in g
    rec = simple_recording(tmp_path, "ros1", imu_t=t, imu_vals=vals)
    s = survey_bag(rec.path).imus["/imu"]
    assert s.rate_hz == pytest.approx(200.0) and s.gaps == 1 and s.longest_gap_s == pytest.approx(0.055)
    assert s.accel_unit == "g" and s.accel_norm == pytest.approx(1.0)
    e = build_entry(survey_bag(rec.path), Choices(extrinsic=[0, 0, 0, 0, 0, 0, 1]), tmp_path)
    assert e.data["imu"]["accel_unit"] == "g"


def test_entry_refuses_what_it_cannot_infer(tmp_path):
    t = T0 + np.arange(0, 500_000_000, 5_000_000, dtype=np.int64)
    vals = np.column_stack([np.zeros((len(t), 3)), np.tile([0, 0, 4.0], (len(t), 1))])  # neither g nor m/s^2
    rec = simple_recording(tmp_path, "sqlite3", imu_t=t, imu_vals=vals)
    s = survey_bag(rec.path)
    with pytest.raises(InputError, match="--extrinsic x y z qx qy qz qw"):
        build_entry(s, Choices(accel_unit="m/s^2"), tmp_path)
    with pytest.raises(InputError, match="--accel-unit"):
        build_entry(s, Choices(extrinsic=[0, 0, 0, 0, 0, 0, 1]), tmp_path)
    with pytest.raises(InputError, match="quaternion norm"):
        build_entry(s, Choices(extrinsic=[0, 0, 0, 0, 0, 0, 2], accel_unit="m/s^2"), tmp_path)


def test_entry_takes_the_extrinsic_from_tf_static(tmp_path):
    q = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]
    tf = ("/tf_static", "tf2_msgs/msg/TFMessage", T0,
          lambda ts: tf_static_msg(ts, T0, [("imu", "base", [1, 0, 0], [0, 0, 0, 1]),
                                            ("base", "lidar", [0, 2, 0], q)]))
    rec = simple_recording(tmp_path, "mcap", extra=[tf])
    s = survey_bag(rec.path)
    T = s.T_imu_lidar("/points", "/imu")
    np.testing.assert_allclose(T[:3, 3], [1, 2, 0], atol=1e-12)
    e = build_entry(s, Choices(), tmp_path)
    assert e.data["extrinsic"] == {"from_tf_static": True}


def test_append_keeps_comments_and_refuses_clashes(tmp_path):
    params = tmp_path / "params.yaml"
    text = (ROOT / "params.yaml").read_text().replace("icp:\n", "icp:  # my note on icp\n", 1)
    text = text.replace("sequences:\n  wheeled_train:", "sequences:\n  # my own recordings go last\n  wheeled_train:")
    params.write_text(text)
    entry = yaml.safe_load((ROOT / "params.yaml").read_text())["sequences"]["wheeled_turns"]
    new_text, changed = append(params, "mine", dict(entry), {"lidar.stamp": "why: a note"})
    assert changed == 0 and "# my note on icp" in new_text and "# my own recordings go last" in new_text
    assert "stamp: end  # why: a note" in new_text
    assert new_text.startswith(text.split("\ndatasets:")[0])  # everything before the new entry: unchanged
    assert yaml.safe_load(new_text)["sequences"]["mine"] == entry
    with pytest.raises(ParamsError, match="--key"):
        append(params, "mine", dict(entry), {})
    with pytest.raises(ParamsError, match="--imu-noise-like"):
        append(params, "other", {**entry, "dataset": "brand_new"}, {})
    assert params.read_text() == new_text  # a refusal writes nothing
