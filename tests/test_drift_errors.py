"""Persistent ICP edge errors (pgo.icp_drift): the moment estimator against series of known
structure, and the graph against the truth of a chain whose edges carry such an error."""

import numpy as np
import pandas as pd
import pytest

from kiss_imu import lie
from kiss_imu.config.pgo import PgoParams
from kiss_imu.graph import PoseFactors, States
from kiss_imu.graph.scan_errors import MIN_SHARE, drift_split
from kiss_imu.graph.sequence import run_pgo, states_from_nodes
from test_pgo_sequence import SCAN_NS


def _ar1(rng, n, rho, var):
    """A stationary AR(1) series (n, 3) of variance var per axis."""
    x = np.empty((n, 3))
    x[0] = rng.normal(size=3) * np.sqrt(var)
    w = rng.normal(size=(n, 3)) * np.sqrt(var * (1 - rho ** 2))
    for k in range(1, n):
        x[k] = rho * x[k - 1] + w[k]
    return x


def _factors_of(errors):
    """Pose factors whose residuals at identity nodes are the given translation errors (whitened:
    unit information), and those nodes."""
    n = len(errors)
    nodes = States(np.tile(np.eye(3), (n + 1, 1, 1)), np.zeros((n + 1, 3)), np.zeros((n + 1, 3)))
    Z = lie.se3_exp(np.c_[np.zeros((n, 3)), errors])  # pure translations: Log gives them back
    return PoseFactors(np.arange(n), np.arange(1, n + 1), Z, np.tile(np.eye(6), (n, 1, 1))), nodes


def _split_of(errors):
    f, nodes = _factors_of(errors)
    return drift_split(f, nodes, f.info)


def test_drift_split_recovers_the_share_and_correlation_of_a_persistent_part():
    rng = np.random.default_rng(60)
    n, share, rho = 6000, 0.4, 0.9
    e = rng.normal(size=(n, 3)) * np.sqrt(1 - share) + _ar1(rng, n, rho, share)
    s_d, r, s_n, acf = _split_of(e)
    assert abs(s_d - share) < 0.08 and abs(r - rho) < 0.04, (s_d, r)
    np.testing.assert_allclose(acf[1:], share * rho ** np.arange(2, 6), atol=0.05)  # r_L = s_d rho^L
    assert s_n == MIN_SHARE  # no scan errors in this series: r_1 = rho s_d


def test_drift_split_follows_a_decision_made_on_another_graph():
    # A weak persistent part in a short series: this graph alone finds no evidence (lag 2 under two
    # standard errors); told that a graph on the same edges found one, it fits share and rho all
    # the same, and told that none was found it keeps none, however evident its own part is.
    rng = np.random.default_rng(70)
    n, share, rho = 200, 0.12, 0.9
    e = rng.normal(size=(n, 3)) * np.sqrt(1 - share) + _ar1(rng, n, rho, share)
    f, nodes = _factors_of(e)
    assert drift_split(f, nodes, f.info)[:2] == (MIN_SHARE, 0.0)
    s_d, r, _, _ = drift_split(f, nodes, f.info, found=True)
    assert 0.06 < s_d < 0.2 and 0.8 < r < 0.99, (s_d, r)  # measured 0.105, 0.93
    e = rng.normal(size=(6000, 3)) * np.sqrt(0.6) + _ar1(rng, 6000, 0.9, 0.4)
    f, nodes = _factors_of(e)
    assert drift_split(f, nodes, f.info)[0] > 0.3
    s_d, r, _, _ = drift_split(f, nodes, f.info, found=False)
    assert (s_d, r) == (MIN_SHARE, 0.0)


def test_lag_correlations_count_pairs_of_edges_and_skip_gaps():
    # The drift's evidence bound counts pairs of edges (their axes err together); the scan split
    # multiplies by the columns itself.
    from kiss_imu.graph.scan_errors import _lag_correlations
    rng = np.random.default_rng(63)
    w = rng.normal(size=(50, 3))
    idx = np.r_[0:20, 25:55]  # a gap of five edges without ICP factors: no pair spans it
    acf, samples = _lag_correlations(w, idx, (1, 2))
    assert samples == 50 - 2 * 2  # lag 2: 18 + 28 pairs (lag 1: 19 + 29)
    a, b = w[np.r_[0:18, 20:48]], w[np.r_[2:20, 22:50]]
    assert acf[1] == pytest.approx((a * b).sum() / (0.5 * ((a * a).sum() + (b * b).sum())), rel=1e-12)


def test_drift_split_finds_no_drift_in_white_or_scan_error_series():
    rng = np.random.default_rng(61)
    n = 6000
    s_d, rho, s_n, _ = _split_of(rng.normal(size=(n, 3)))
    assert s_d == MIN_SHARE and rho == 0.0 and s_n == MIN_SHARE
    # scan errors: each edge carries n_j - n_i of per-scan errors (share 2 s_n = 0.6) plus its own
    scan = rng.normal(size=(n + 1, 3)) * np.sqrt(0.3)
    s_d, rho, s_n, acf = _split_of(rng.normal(size=(n, 3)) * np.sqrt(0.4) + np.diff(scan, axis=0))
    assert s_d == MIN_SHARE and abs(s_n - 0.3) < 0.05 and abs(acf[0] + 0.3) < 0.05


def _simulated_edges(rng, st, rel, rho, sigma_d):
    """ICP-like edges from the simulator's truth: a persistent translation error (AR(1), sigma_d per
    edge while moving), 3 mm and 1 mrad of white noise (30 times less at rest: twin scans)."""
    moving = (st.envelope[1:] > 0)[:, None]
    d = _ar1(rng, len(rel), rho, sigma_d ** 2) * moving
    Z = rel.copy()
    Z[:, :3, 3] += d + rng.normal(size=(len(rel), 3)) * 0.003 * np.where(moving, 1, 1 / 30)
    Z = Z @ lie.se3_exp(np.c_[rng.normal(size=(len(rel), 3)) * 1e-3 * np.where(moving, 1, 1 / 30), np.zeros((len(rel), 3))])
    return Z


def _wheeled_drive():
    """The simulator's wheeled drive and its consumer IMU, raw: (IMU frame, scan times, true poses at
    them, the truth's state, the true relative poses, the unit's noise model)."""
    from kiss_imu.information import ImuNoise
    from kiss_imu.sim.simulate import build, simulate_imu
    from simconf import default_simulation

    m = build(default_simulation(), "wheeled_train")
    imu = simulate_imu(m)
    meas = pd.DataFrame({"t_ns": imu.t_ns, **{f"g{a}": imu.out.gyro[:, i] for i, a in enumerate("xyz")},
                         **{f"a{a}": imu.out.accel[:, i] for i, a in enumerate("xyz")}})
    t_scan = np.arange(SCAN_NS, int(imu.t_ns[-1]), SCAN_NS)
    st = m.traj.state(t_scan * 1e-9)
    T = np.tile(np.eye(4), (len(t_scan), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = st.rot.as_matrix(), st.p
    u = m.unit
    noise = ImuNoise(u.gyro_noise_density, u.gyro_bias_walk, u.accel_noise_density, u.accel_bias_walk,
                     np.hypot(u.gyro_bias_fixed_std, u.gyro_bias_seq_std),
                     np.hypot(u.accel_bias_fixed_std, u.accel_bias_seq_std))
    return meas, t_scan, T, st, np.linalg.inv(T[:-1]) @ T[1:], noise


def _solve(meas, t_scan, Z, noise, mode, rounds=3):
    q = lie.matrix_to_quat(Z[:, :3, :3])
    edges = pd.DataFrame({"edge": np.arange(len(Z), dtype=np.int32), "t_i_ns": t_scan[:-1], "t_j_ns": t_scan[1:],
                          "x": Z[:, 0, 3], "y": Z[:, 1, 3], "z": Z[:, 2, 3], "qx": q[:, 0], "qy": q[:, 1],
                          "qz": q[:, 2], "qw": q[:, 3], "ok": np.ones(len(Z), bool)})
    return run_pgo(meas, edges, PgoParams(icp_drift=mode, icp_fallback_sigma_rot=1e-3,
                                          icp_fallback_sigma_trans=0.003, variance_estimation=rounds), noise)


def test_drift_states_take_the_speed_from_the_imu_where_icp_drifts():
    # Edges whose translation carries a persistent error (1 cm per edge, correlated over ~1 s:
    # KISS-ICP's speed error on open ground) besides white noise. Without drift states the graph
    # takes the persistent part as information and follows it over seconds; with them that part is
    # left to the IMU. On white edges nothing is found and the solution is the same.
    meas, t_scan, T, st, rel, noise = _wheeled_drive()
    W = 20  # 2 s windows

    def window_error(Z, mode, rounds=3):
        out = _solve(meas, t_scan, Z, noise, mode, rounds)
        Tn = states_from_nodes(out.nodes).poses()
        d = (np.linalg.inv(Tn[:-W]) @ Tn[W:])[:, :3, 3] - (np.linalg.inv(T[:-W]) @ T[W:])[:, :3, 3]
        return np.linalg.norm(d, axis=1).mean(), out.summary["drift"]

    Z = _simulated_edges(np.random.default_rng(5), st, rel, 0.9, 0.01)
    (off, _), (auto, drift) = window_error(Z, "off"), window_error(Z, "auto")
    assert drift["share"] > 0.5 and 0.8 < drift["rho"] < 0.95, drift
    assert auto < 0.85 * off, (auto, off)  # measured: 0.085 against 0.115 m
    # without the variance estimation there is no size for the persistent part: no drift states
    assert window_error(Z, "auto", rounds=0)[1] is None
    Z = _simulated_edges(np.random.default_rng(5), st, rel, 0.0, 0.0)
    (off, _), (auto, drift) = window_error(Z, "off"), window_error(Z, "auto")
    assert drift["share"] == MIN_SHARE and auto == off


def test_the_graphs_error_model_predicts_the_chains_error_over_seconds_where_it_models_the_drift():
    # The same persistent edge errors: the chained edges' 2 s translation error against the truth,
    # under the error model each graph solved with (graph/chain_errors.py), as NEES per degree of
    # freedom. With drift states the model accounts for the chain's error; the white model believes
    # the chain several times better than it is (the wheeled recordings' outages, docs/math.md).
    from kiss_imu.graph.chain_errors import relative_covariances

    meas, t_scan, T, st, rel, noise = _wheeled_drive()
    Z = _simulated_edges(np.random.default_rng(5), st, rel, 0.9, 0.01)
    H = 20

    def chain_nees(mode):
        model = _solve(meas, t_scan, Z, noise, mode).result.icp_model
        out = []
        for a in range(0, len(Z) - H, H):
            C = relative_covariances(Z, model, a, a + H)[-1][3:, 3:]
            true_rel = np.linalg.inv(T[a]) @ T[a + H]
            chain = np.linalg.multi_dot(list(Z[a:a + H]))
            e = lie.se3_log(np.linalg.inv(true_rel) @ chain)[3:]
            out.append(e @ np.linalg.solve(C, e) / 3)
        return float(np.mean(out))

    with_drift, white = chain_nees("auto"), chain_nees("off")
    assert 0.4 < with_drift < 2.5, with_drift  # measured: 1.6
    assert white > 4.0 * with_drift, (white, with_drift)  # measured: 15
