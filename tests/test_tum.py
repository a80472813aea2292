"""TUM files keep nanosecond stamps exactly and agree with evo's reader; time text in every
ground-truth file is parsed as an exact decimal."""

import numpy as np
import pytest

from kiss_imu.errors import InputError
from kiss_imu.io.decimal_time import decimal_to_ns
from kiss_imu.io.groundtruth import read_csv_poses
from kiss_imu.io.tum import read_tum, write_tum


def test_roundtrip_exact_stamps(tmp_path):
    rng = np.random.default_rng(0)
    t = np.array([1_700_000_000_123_456_789, 1_700_000_000_223_456_789, 5], dtype=np.int64)
    xyz = rng.normal(size=(3, 3))
    q = rng.normal(size=(3, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    write_tum(tmp_path / "a.tum", t, xyz, q)
    t2, xyz2, q2 = read_tum(tmp_path / "a.tum")
    assert np.array_equal(t2, t)
    np.testing.assert_allclose(xyz2, xyz, atol=1e-9)
    np.testing.assert_allclose(q2, q, atol=1e-12)


def test_evo_reads_our_files(tmp_path):
    from evo.tools import file_interface
    t = np.array([10_000_000_000, 10_100_000_000], dtype=np.int64)
    xyz = np.array([[1.0, 2.0, 3.0], [1.5, 2.5, 3.5]])
    q = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(0.1), np.cos(0.1)]])
    write_tum(tmp_path / "a.tum", t, xyz, q)
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "a.tum"))
    np.testing.assert_allclose(traj.timestamps, t * 1e-9)
    np.testing.assert_allclose(traj.positions_xyz, xyz)
    # evo stores quaternions w-first.
    np.testing.assert_allclose(traj.orientations_quat_wxyz, q[:, [3, 0, 1, 2]])


def test_bad_line_names_file_and_line(tmp_path):
    p = tmp_path / "bad.tum"
    p.write_text("# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(InputError, match=r"bad.tum:3: expected 8 columns"):
        read_tum(p)


def test_csv_times_are_exact_in_every_unit_and_an_empty_cell_names_its_line(tmp_path):
    hdr = "t,x,y,z,qx,qy,qz,qw\n"
    cases = {"ns": ("1700000000123456789", 1700000000123456789),
             "us": ("1700000000123456.7", 1700000000123456700),
             "ms": ("1700000000123.456789", 1700000000123456789),
             "s": ("1700000000.123456789", 1700000000123456789)}
    for unit, (text, want) in cases.items():
        (tmp_path / f"{unit}.csv").write_text(hdr + f"{text},0,0,0,0,0,0,1\n")
        assert read_csv_poses(tmp_path / f"{unit}.csv", {}, unit)[0].tolist() == [want], unit
    (tmp_path / "empty.csv").write_text(hdr + "1.0,0,0,0,0,0,0,1\n,0,0,0,0,0,0,1\n")
    with pytest.raises(InputError, match=r"empty.csv:3: column 't' is empty; expected a number"):
        read_csv_poses(tmp_path / "empty.csv", {}, "s")


def test_time_text_must_be_a_plain_decimal_and_rounds_to_the_nearest_ns(tmp_path):
    for bad in ["1.-5", "2.+3", "3_0.5", "nan", "inf", "0x10", ""]:
        with pytest.raises(ValueError, match="is not a decimal number"):
            decimal_to_ns(bad)
    assert decimal_to_ns("0.1234567894") == 123456789
    assert decimal_to_ns("0.1234567896") == 123456790
    assert decimal_to_ns("-0.0000000016") == -2
    assert decimal_to_ns("1.5e-3") == 1_500_000
    assert decimal_to_ns("12.5", 1_000) == 12_500
    (tmp_path / "bad.tum").write_text("1.0 0 0 0 0 0 0 1\n2.+3 0 0 0 0 0 0 1\n")
    with pytest.raises(InputError, match=r"bad.tum:2: not a number"):
        read_tum(tmp_path / "bad.tum")
    assert decimal_to_ns("1700000000.000000001") == 1700000000000000001
