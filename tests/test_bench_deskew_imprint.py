"""benchmarks/bench_deskew_imprint.py's estimates on draws with a known imprint: beta is recovered, and
the hidden ratio is what an ICP-minus-gyro residual shows once the gyro's variance is taken out."""

import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import bench_deskew_imprint as bd  # noqa: E402

E = 20_000


def _draw(beta: np.ndarray, seed: int = 0):
    """Per edge k: the gyro's error d_k, and an ICP error that holds its two scans' imprints
    beta (d_k - d_k-1) plus an independent registration error."""
    rng = np.random.default_rng(seed)
    d = rng.normal(0.0, 0.6e-3, (E, 3))
    own = rng.normal(0.0, 0.5e-3, (E, 3))
    return d, beta * bd.scan_differences(d) + own


def test_rotation_errors_are_the_right_perturbation_to_the_truth():
    R_true = Rotation.random(50, random_state=1).as_matrix()
    e = np.random.default_rng(2).normal(0.0, 1e-2, (50, 3))
    R_est = R_true @ Rotation.from_rotvec(-e).as_matrix()  # R_true = R_est Exp(e)
    assert np.allclose(bd.rotation_errors(R_est, R_true), e, atol=1e-12)


def test_scan_differences_start_from_a_zero_scan_error():
    d = np.arange(12, dtype=float).reshape(4, 3)
    assert np.array_equal(bd.scan_differences(d), np.vstack([d[:1], np.full((3, 3), 3.0)]))


def test_imprint_fit_recovers_beta_and_ignores_unused_edges():
    beta = np.array([0.5, 0.3, 0.7])
    d, e_icp = _draw(beta)
    use = np.ones(E, bool)
    use[::7] = False
    e_icp[~use] += 1.0  # edges the graph does not use must not enter the fit
    assert np.allclose(bd.imprint_fit(e_icp, d, use), beta, atol=0.02)


def test_hidden_ratio_is_what_the_residual_hides():
    d, e_icp = _draw(np.array([0.5, 0.5, 0.5]))
    # an edge error that shares the gyro's: e_icp = 0.5 d_k + ...; what a variance estimate sees of ICP
    # is the residual's variance less the gyro's own
    s_icp, s_imu = e_icp.std(0), d.std(0)
    rho = np.array([np.corrcoef(e_icp[:, i], d[:, i])[0, 1] for i in range(3)])
    shown = (e_icp - d).var(0) - s_imu ** 2
    assert np.allclose(bd.hidden_ratio(s_icp, s_imu, rho), s_icp ** 2 / shown, rtol=1e-9)
    assert (bd.hidden_ratio(s_icp, s_imu, rho) > 1.5).all()  # here the imprint hides a third or more
    assert np.allclose(bd.hidden_ratio(s_icp, s_imu, np.zeros(3)), 1.0)  # independent errors hide nothing
    assert np.isnan(bd.hidden_ratio(np.array([1.0]), np.array([1.0]), np.array([0.6]))).all()  # none shown
