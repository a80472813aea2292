"""Our APE equals evo's on the same TUM files, with the same association and alignment."""

import numpy as np
import pytest
from evo.core import sync
from scipy.spatial.transform import Rotation

from kiss_imu.eval.evo_check import evo_ape
from kiss_imu.eval.metrics import Trajectory, ape, associate
from kiss_imu.io.tum import read_tum, write_tum


@pytest.fixture()
def tum_pair(tmp_path):
    rng = np.random.default_rng(11)
    # Ground truth at 100 Hz; estimate at ~10 Hz with stamp jitter, drift, noise and a frame change.
    t_gt = 1_700_000_000_000_000_000 + np.arange(3000, dtype=np.int64) * 10_000_000
    s = np.arange(3000) * 0.01
    gt_xyz = np.c_[5 * np.cos(0.2 * s), 3 * np.sin(0.3 * s), 0.1 * s]
    gt_q = Rotation.from_euler("zyx", np.c_[0.2 * s, 0.05 * np.sin(s), 0.02 * np.cos(s)]).as_quat()
    idx = np.arange(0, 3000, 10)
    t_est = t_gt[idx] + rng.integers(-3_000_000, 3_000_000, len(idx))
    R = Rotation.from_rotvec([0.1, -0.05, 0.7])
    est_xyz = R.apply(gt_xyz[idx] + 0.002 * s[idx, None] ** 1.5 + rng.normal(scale=0.05, size=(len(idx), 3))) + [2, -1, 0.5]
    est_q = (R * Rotation.from_quat(gt_q[idx]) * Rotation.from_rotvec(rng.normal(scale=0.01, size=(len(idx), 3)))).as_quat()
    write_tum(tmp_path / "gt.tum", t_gt, gt_xyz, gt_q)
    write_tum(tmp_path / "est.tum", t_est, est_xyz, est_q)
    return tmp_path / "gt.tum", tmp_path / "est.tum"


@pytest.mark.parametrize("align", ["origin", "se3"])
def test_ape_equals_evo(tum_pair, align):
    gt_path, est_path = tum_pair
    gt = Trajectory(*read_tum(gt_path), name="gt")
    est = Trajectory(*read_tum(est_path), name="est")
    ours = ape(gt, est, align, max_diff_s=0.01)
    theirs = evo_ape(gt_path, est_path, align, max_diff_s=0.01)
    assert abs(ours - theirs) < 1e-6
    assert ours > 0.03  # a real error, not two zeros agreeing


def test_association_equals_evo(tum_pair):
    from evo.tools import file_interface
    gt_path, est_path = tum_pair
    t_gt, _, _ = read_tum(gt_path)
    t_est, _, _ = read_tum(est_path)
    i_ref, i_est = associate(t_gt, t_est, 0.002)
    ref = file_interface.read_tum_trajectory_file(str(gt_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref_s, est_s = sync.associate_trajectories(ref, est, max_diff=0.002)
    assert len(i_ref) == ref_s.num_poses < len(t_est)  # some poses fall out at 2 ms
    np.testing.assert_allclose(t_gt[i_ref] * 1e-9, ref_s.timestamps, atol=1e-9)
    np.testing.assert_allclose(t_est[i_est] * 1e-9, est_s.timestamps, atol=1e-9)
