"""The pgo stage's library half (run_pgo): on a synthetic recording with exact IMU, and on the
simulator's own IMU (noise, bias, vibration) with noisy edges from its trajectory."""

import numpy as np
import pandas as pd
import pytest

from kiss_imu import lie
from kiss_imu.config.pgo import PgoParams
from kiss_imu.errors import InputError
from kiss_imu.graph import relative_poses
from kiss_imu.graph.sequence import run_pgo, states_from_nodes
from kiss_imu.information import ImuNoise

EXACT = ImuNoise(1e-5, 1e-6, 1e-4, 1e-5, 1e-3, 1e-2)  # the synthetic recordings' IMU is exact

G = np.array([0.0, 0.0, -9.81])
H_NS = 5_000_000  # 200 Hz IMU
SCAN_NS = 100_000_000


def _recording(rng, seconds=6.0, static=1.0):
    """Truth sampled at the IMU rate; gyro/acc defined so that the zero-order-hold
    integrator reproduces it exactly (what is tested is the graph, not the integrator)."""
    n = int(seconds * 1e9 / H_NS) + 1
    t = np.arange(n) * H_NS * 1e-9
    s = np.clip((t - static) / 1.0, 0, 1)
    ramp = s * s * (3 - 2 * s)  # smooth start after the static part
    yaw = np.cumsum(0.6 * ramp) * H_NS * 1e-9 + 0.4
    tilt = np.stack([0.05 + 0.02 * ramp * np.sin(2 * t), -0.03 + 0.02 * ramp * np.cos(3 * t), np.zeros(n)], 1)
    R = lie.so3_exp(np.stack([np.zeros(n), np.zeros(n), yaw], 1)) @ lie.so3_exp(tilt)
    v = np.stack([1.5 * ramp * np.cos(yaw), 1.5 * ramp * np.sin(yaw), 0.1 * ramp * np.sin(t)], 1)
    h = H_NS * 1e-9
    gyro = lie.so3_log(np.swapaxes(R[:-1], 1, 2) @ R[1:]) / h
    acc = np.einsum("kji,kj->ki", R[:-1], (v[1:] - v[:-1]) / h - G)
    p = np.zeros((n, 3))
    p[1:] = np.cumsum(0.5 * (v[:-1] + v[1:]) * h, axis=0)
    imu = pd.DataFrame({"t_ns": (np.arange(n - 1) * H_NS).astype(np.int64),
                        "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
                        "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2]})
    return imu, R, p, v


def _edges(rng, R, p, noise, last_ns, static_until_ns=0):
    """ICP edges from the truth with noise; while static a scan matches its twin: 30x less noise."""
    t_scan = np.arange(SCAN_NS, last_ns, SCAN_NS)
    k = t_scan // H_NS
    T = np.tile(np.eye(4), (len(k), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R[k], p[k]
    scale = np.where(t_scan[1:] <= static_until_ns, 1 / 30, 1.0)[:, None]
    Z = np.linalg.inv(T[:-1]) @ T[1:] @ lie.se3_exp(rng.normal(size=(len(k) - 1, 6)) * noise * scale)
    q = lie.matrix_to_quat(Z[:, :3, :3])
    return pd.DataFrame({"edge": np.arange(len(Z), dtype=np.int32), "t_i_ns": t_scan[:-1], "t_j_ns": t_scan[1:],
                         "x": Z[:, 0, 3], "y": Z[:, 1, 3], "z": Z[:, 2, 3], "qx": q[:, 0], "qy": q[:, 1],
                         "qz": q[:, 2], "qw": q[:, 3], "ok": np.ones(len(Z), bool)}), k


def test_run_pgo_recovers_relative_motion_and_gravity():
    rng = np.random.default_rng(40)
    imu, R, p, v = _recording(rng)
    noise = np.array([3e-3] * 3 + [3e-2] * 3)
    edges, k = _edges(rng, R, p, noise, int(imu["t_ns"].iloc[-1]), static_until_ns=1_000_000_000)
    edges.loc[20, "ok"] = False  # a failed registration: bridged by the IMU
    out = run_pgo(imu, edges, PgoParams(variance_estimation=0), EXACT)
    X = states_from_nodes(out.nodes)
    assert out.summary["converged"] and out.summary["icp_failed"] == 1
    np.testing.assert_array_equal(out.nodes["t_ns"].to_numpy(), np.r_[edges["t_i_ns"].iloc[0], edges["t_j_ns"]])
    # Roll and pitch come from gravity (static start): the body's view of world z agrees
    # (0.06 deg; ICP noise while moving limits what the graph adds later).
    z_true, z_est = np.swapaxes(R[k], 1, 2)[:, :, 2], np.swapaxes(X.R, 1, 2)[:, :, 2]
    assert np.arccos(np.clip((z_true * z_est).sum(1), -1, 1)).max() < 2e-3
    # Per-edge relative motion: far better than the ICP measurements (exact IMU).
    T_true = np.tile(np.eye(4), (len(k), 1, 1))
    T_true[:, :3, :3], T_true[:, :3, 3] = R[k], p[k]
    rel_true = np.linalg.inv(T_true[:-1]) @ T_true[1:]
    err = np.linalg.norm(relative_poses(X)[:, :3, 3] - rel_true[:, :3, 3], axis=1)
    icp_err = np.linalg.norm(edges[["x", "y", "z"]].to_numpy() - rel_true[:, :3, 3], axis=1)
    assert err.mean() < 0.1 * icp_err.mean() and err[20] < 0.01
    # Speeds do not depend on the yaw gauge; ICP's 3 cm per edge bounds them to a few cm/s.
    speed_err = np.abs(np.linalg.norm(X.v, axis=1) - np.linalg.norm(v[k], axis=1))
    assert speed_err.mean() < 0.03 and speed_err.max() < 0.1


def test_run_pgo_is_deterministic_and_trims_uncovered_edges():
    rng = np.random.default_rng(41)
    imu, R, p, v = _recording(rng, seconds=3.0)
    edges, _ = _edges(rng, R, p, np.full(6, 1e-3), int(imu["t_ns"].iloc[-1]))
    late = imu[imu["t_ns"] >= 250_000_000].reset_index(drop=True)  # IMU starts after 2 edges
    a = run_pgo(late, edges, PgoParams(), EXACT)
    b = run_pgo(late, edges, PgoParams(), EXACT)
    assert a.summary["edges_trimmed"] == 2
    pd.testing.assert_frame_equal(a.nodes, b.nodes, check_exact=True)
    assert a.nodes["t_ns"].iloc[0] == edges["t_i_ns"].iloc[2]


def test_run_pgo_rejects_edges_that_do_not_chain():
    rng = np.random.default_rng(42)
    imu, R, p, v = _recording(rng, seconds=2.0)
    edges, _ = _edges(rng, R, p, np.full(6, 1e-3), int(imu["t_ns"].iloc[-1]))
    edges = edges.drop(index=5).reset_index(drop=True)
    with pytest.raises(InputError, match="edges 4 and 5 do not chain"):
        run_pgo(imu, edges, PgoParams(), EXACT)


@pytest.mark.parametrize("key, value, match", [
    ("window", 1, "window = 1"), ("w_icp", 0.0, "greater than 0"), ("robust", "tukey", "none"),
    ("w_pos", float("nan"), "w_pos"),
])
def test_pgo_params_are_range_checked(key, value, match):
    from pydantic import ValidationError
    with pytest.raises(ValidationError, match=match):
        PgoParams(**{key: value})
    assert PgoParams().window == 0  # the documented default solves the whole sequence
    with pytest.raises(ValidationError, match="window = 50 with icp_errors = 'scan'"):
        PgoParams(window=50)
    assert PgoParams(window=50, icp_errors="edge").window == 50


@pytest.mark.parametrize("key", ["wheeled_train", "quadruped_train"])
@pytest.mark.parametrize("ideal", [True, False], ids=["ideal_imu", "raw_imu"])
def test_run_pgo_recovers_the_simulators_trajectory_from_noisy_edges(key, ideal):
    from kiss_imu.sim import imu_model
    from kiss_imu.sim.simulate import build, simulate_imu
    from simconf import default_simulation

    m = build(default_simulation(), key)
    imu = simulate_imu(m)
    out_imu = imu_model.ideal(m.unit, imu.state.omega, imu.state.f) if ideal else imu.out
    meas = pd.DataFrame({"t_ns": imu.t_ns, **{f"g{a}": out_imu.gyro[:, i] for i, a in enumerate("xyz")},
                         **{f"a{a}": out_imu.accel[:, i] for i, a in enumerate("xyz")}})
    t_scan = np.arange(SCAN_NS, int(imu.t_ns[-1]), SCAN_NS)
    st = m.traj.state(t_scan * 1e-9)
    T = np.tile(np.eye(4), (len(t_scan), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = st.rot.as_matrix(), st.p
    rel_true = np.linalg.inv(T[:-1]) @ T[1:]
    # ICP-like noise: 1 cm and 1 mrad per axis per edge, 30 times less while static (twin scans).
    rng = np.random.default_rng(42)
    scale = np.where(st.envelope[1:] > 0, 1.0, 1 / 30)[:, None]
    Z = rel_true @ lie.se3_exp(rng.normal(size=(len(rel_true), 6)) * np.r_[[1e-3] * 3, [1e-2] * 3] * scale)
    q = lie.matrix_to_quat(Z[:, :3, :3])
    edges = pd.DataFrame({"edge": np.arange(len(Z), dtype=np.int32), "t_i_ns": t_scan[:-1], "t_j_ns": t_scan[1:],
                          "x": Z[:, 0, 3], "y": Z[:, 1, 3], "z": Z[:, 2, 3], "qx": q[:, 0], "qy": q[:, 1],
                          "qz": q[:, 2], "qw": q[:, 3], "ok": np.ones(len(Z), bool)})
    u = m.unit  # the simulated unit's own noise model, as the presets name it
    noise = ImuNoise(u.gyro_noise_density, u.gyro_bias_walk, u.accel_noise_density, u.accel_bias_walk,
                     np.hypot(u.gyro_bias_fixed_std, u.gyro_bias_seq_std), np.hypot(u.accel_bias_fixed_std,
                                                                                     u.accel_bias_seq_std))
    out = run_pgo(meas, edges, PgoParams(icp_fallback_sigma_rot=1e-3, icp_fallback_sigma_trans=1e-2), noise)
    X = states_from_nodes(out.nodes)
    assert out.summary["converged"]
    err = np.linalg.norm(relative_poses(X)[:, :3, 3] - rel_true[:, :3, 3], axis=1)
    edge_err = np.linalg.norm(Z[:, :3, 3] - rel_true[:, :3, 3], axis=1)
    speed_err = np.abs(np.linalg.norm(X.v, axis=1) - np.linalg.norm(st.v, axis=1))
    # Roll and pitch: the body's view of world z (the gauge leaves yaw free).
    tilt = np.degrees(np.arccos(np.clip((st.rot.as_matrix()[:, 2, :] * X.R[:, 2, :]).sum(1), -1, 1)))
    assert err.mean() < 0.65 * edge_err.mean()  # fusing the IMU beats the edges it was given
    assert speed_err.mean() < 0.03 and speed_err.max() < 0.15
    # With an ideal IMU only the edges' rotation noise tilts the graph; the raw IMU's
    # accelerometer bias (up to 0.16 m/s^2 here, ~0.9 deg) is not a state of the graph.
    assert tilt[0] < (0.05 if ideal else 1.0) and tilt.max() < (0.5 if ideal else 3.0)


def test_fixed_graph_uses_the_larger_of_model_and_in_motion_densities():
    from kiss_imu.imu import in_motion_densities
    rng = np.random.default_rng(43)
    imu, R, p, v = _recording(rng, seconds=4.0)
    t = imu["t_ns"].to_numpy() * 1e-9
    vib = np.sqrt(2) * 0.5 * np.sin(2 * np.pi * 13.0 * t)  # vibration the ICP edges do not see
    for c in ("ax", "ay", "az"):
        imu[c] = imu[c] + vib
    edges, _ = _edges(rng, R, p, np.full(6, 1e-3), int(imu["t_ns"].iloc[-1]))
    m = in_motion_densities(imu["t_ns"].to_numpy(), imu[["gx", "gy", "gz"]].to_numpy(),
                            imu[["ax", "ay", "az"]].to_numpy(), 0.1)
    assert m.accel > 100 * EXACT.accel_noise_density  # the vibration dominates the exact unit's model
    rec = run_pgo(imu, edges, PgoParams(), EXACT)
    assert rec.summary["imu_noise"]["accel_noise_density"] == m.accel
    assert rec.summary["imu_noise"]["gyro_noise_density"] == max(m.gyro, EXACT.gyro_noise_density)
    # Exactly the graph of the model raised by hand, and not the model's own graph.
    by_hand = run_pgo(imu, edges, PgoParams(imu_noise="model"), EXACT.at_least(m.gyro, m.accel))
    pd.testing.assert_frame_equal(rec.nodes, by_hand.nodes, check_exact=True)
    model = run_pgo(imu, edges, PgoParams(imu_noise="model"), EXACT)
    assert model.summary["imu_noise"]["in_motion"] is None
    assert model.summary["imu_noise"]["accel_noise_density"] == EXACT.accel_noise_density
    assert np.abs(model.nodes[["vx", "vy", "vz"]].to_numpy() - rec.nodes[["vx", "vy", "vz"]].to_numpy()).max() > 1e-4


def test_start_attitude_prior_fixes_yaw_and_holds_tilt_only_as_well_as_the_accel_bias_allows():
    from kiss_imu.graph.sequence import start_attitude_information
    R0 = lie.so3_exp(np.array([[0.3, -0.2, 1.1]]))[0]
    info = start_attitude_information(R0, 1e4, 9.81, 0.5)
    u = R0.T @ np.array([0.0, 0.0, 1.0])  # world z seen in the body tangent
    w, V = np.linalg.eigh(info)
    np.testing.assert_allclose(w, [(9.81 / 0.5) ** 2] * 2 + [1e4], rtol=1e-12)
    assert abs(abs(V[:, 2] @ u) - 1) < 1e-12  # the stiff direction is the yaw
    # A small turn-on spread: tilt as firm as the yaw prior, never firmer.
    np.testing.assert_allclose(start_attitude_information(R0, 1e4, 9.81, 1e-3), 1e4 * np.eye(3), atol=1e-8)


def test_solver_and_weights_refuse_unknown_modes_as_params_yaml_does():
    """A direct API caller's mode string is checked against the same choices that params.yaml's
    validation allows (pgo and evaluate sections); one outside them is an InputError naming the
    field and the choices, not silently another branch of the graph."""
    from typing import get_args

    from kiss_imu.config.evaluate import EvaluateParams
    from kiss_imu.graph.sequence import Solver, Weights, _choices

    modes = _choices(Solver)
    assert set(modes) == {"robust", "integration", "imu_noise", "icp_errors", "icp_rotation_groups", "icp_drift",
                          "icp_coupling"}
    for name, values in modes.items():
        assert set(values) == set(get_args(PgoParams.model_fields[name].annotation)), name
        with pytest.raises(InputError, match=rf"pgo\.{name} = 'nope'; expected one of"):
            Solver(**{name: "nope"})
        for v in values:
            assert getattr(Solver(**{name: v}), name) == v
    assert set(_choices(Weights)["imu_information"]) == set(
        get_args(EvaluateParams.model_fields["imu_information"].annotation))
    with pytest.raises(InputError, match=r"weights\.imu_information = 'diag'"):
        Weights("adaptive", imu_information="diag")
    with pytest.raises(InputError, match=r"weights\.icp = 'adapt'"):
        Weights("adaptive", icp="adapt")
    with pytest.raises(InputError, match=r"weights\.mode = 'learned'"):
        Weights("learned")
    assert Weights("adaptive", icp="fixed", imu=None).icp == "fixed"
