"""TUM files keep nanosecond stamps exactly and agree with evo's reader."""

import numpy as np
import pytest

from kiss_imu.errors import InputError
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
