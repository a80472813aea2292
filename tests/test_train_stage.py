"""stages/train.py end to end on simulated artifacts in a temporary data/ tree: outputs,
byte-identical reruns, variants' inputs, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch

import layout
import train as train_stage
from kiss_imu.config import validate_params
from kiss_imu.errors import InputError, ParamsError
from kiss_imu.io.artifacts import write_table
from kiss_imu.lie import matrix_to_quat
from kiss_imu.model.network import load_model
from test_train_sim import imu_frame, position, rotation, simulate

torch.set_num_threads(1)


def _params(**train):
    seq = {"dataset": "d", "role": "train", "root": "data/raw/s", "bag": "recording",
           "lidar": {"topic": "/points"}, "imu": {"topic": "/imu"}}
    t = {"epochs": 2, "batch_size": 32, "device": "cpu", "network": {"context": 10, "conv_channels": 8, "gru_hidden": 8}}
    t.update(train)
    return validate_params({"sequences": {"s1": seq, "s2": dict(seq, role="test")},
                            "datasets": {"d": {"platform": "wheeled"}}, "dataset_names": ["d"], "train": t})


@pytest.fixture
def tree(tmp_path, monkeypatch):
    monkeypatch.setattr(layout, "DATA", tmp_path / "data")
    monkeypatch.setattr(layout, "MODELS", tmp_path / "models")
    params = _params()
    seq, _ = simulate(duration_s=6.0, acc_bias=(0.05, 0, 0), name="s1")
    st = seq.states
    ext = layout.extract_dir(params, "s1")
    write_table(imu_frame(seq), ext / "imu.parquet")
    q_j = matrix_to_quat(st.R_j)
    dR = np.swapaxes(st.R_i, 1, 2) @ st.R_j  # exact relative poses and states: ideal labels
    dp = np.einsum("nji,nj->ni", st.R_i, st.p_j - st.p_i)
    dq = matrix_to_quat(dR)
    labels = pd.DataFrame({"edge": np.arange(len(st), dtype=np.int32), "t_i_ns": st.t_i_ns, "t_j_ns": st.t_j_ns,
                           "source": "icp", "x": dp[:, 0], "y": dp[:, 1], "z": dp[:, 2], "qx": dq[:, 0],
                           "qy": dq[:, 1], "qz": dq[:, 2], "qw": dq[:, 3],
                           "px": st.p_j[:, 0], "py": st.p_j[:, 1], "pz": st.p_j[:, 2],
                           "rqx": q_j[:, 0], "rqy": q_j[:, 1], "rqz": q_j[:, 2], "rqw": q_j[:, 3],
                           "vx": st.v_j[:, 0], "vy": st.v_j[:, 1], "vz": st.v_j[:, 2], "valid": True})
    write_table(labels, layout.labels_path(params, "s1"))
    t = np.r_[st.t_i_ns, st.t_j_ns[-1]]
    R, p = np.concatenate([st.R_i, st.R_j[-1:]]), np.concatenate([st.p_i, st.p_j[-1:]])
    v, qn = np.concatenate([st.v_i, st.v_j[-1:]]), matrix_to_quat(np.concatenate([st.R_i, st.R_j[-1:]]))
    node = pd.DataFrame({"node": np.arange(len(t), dtype=np.int32), "t_ns": t, "x": p[:, 0], "y": p[:, 1],
                         "z": p[:, 2], "qx": qn[:, 0], "qy": qn[:, 1], "qz": qn[:, 2], "qw": qn[:, 3],
                         "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2]})
    write_table(node, layout.refined_pgo_path(params, "s1"))
    # GMM windows of 0.2 s; the second half of the sequence weighs 3x the first.
    w0 = np.arange(seq.t_ns[0], seq.t_ns[-1] - 200_000_000, 200_000_000)
    weights = pd.DataFrame({"sequence": "s1", "t_start_ns": w0, "t_end_ns": w0 + 200_000_000,
                            "weight": np.where(np.arange(len(w0)) < len(w0) // 2, 0.5, 1.5)})
    write_table(weights, layout.gmm_dir("d") / "weights.parquet")
    return params, labels, ext


def _outputs(variant):
    d = layout.model_dir("d", variant)
    return {n: (d / n).read_bytes() for n in ("model.pt", "metrics.json", "curves.csv")}


def test_correction_units_are_at_least_the_units_turn_on_spread():
    """train_params_for: each head's unit is the larger of train.network's and the dataset unit's
    turn-on bias spread, so a good unit keeps the AirIMU units and a consumer one gets its own."""
    base = _params()
    net = base.train.network
    for gyro_sigma, acc_sigma in ((0.002, 0.02), (0.05, 0.5), (0.002, 0.5)):
        noise = {"gyro_noise_density": 1e-3, "gyro_random_walk": 1e-4, "accel_noise_density": 1e-2,
                 "accel_random_walk": 1e-3, "gyro_bias_sigma": gyro_sigma, "accel_bias_sigma": acc_sigma}
        params = validate_params({**base.model_dump(), "datasets": {"d": {"platform": "wheeled", "imu_noise": noise}}})
        got = train_stage.train_params_for(params, "d").network
        assert got.gyro_scale == max(net.gyro_scale, gyro_sigma)
        assert got.acc_scale == max(net.acc_scale, acc_sigma)
        assert (got.gyro_eta_init, got.acc_eta_init) == (1e-3 ** 2, 1e-2 ** 2)


def test_densities_start_at_the_training_recordings_in_motion_densities():
    """train_params_for: eta starts at the unit's model raised to the largest in-motion density of
    the training recordings (pgo.imu_noise: recording, as the fixed-weight graphs), and at the
    model's where the recordings are quieter than it or pgo.imu_noise is model."""
    from kiss_imu.imu import in_motion_densities

    base = _params()
    noise = {"gyro_noise_density": 1e-3, "gyro_random_walk": 1e-4, "accel_noise_density": 1e-2,
             "accel_random_walk": 1e-3, "gyro_bias_sigma": 0.002, "accel_bias_sigma": 0.02}
    params = validate_params({**base.model_dump(), "datasets": {"d": {"platform": "wheeled", "imu_noise": noise}}})
    dt, n = 0.0025, 8000
    t = (np.arange(n) * dt * 1e9).astype(np.int64)
    rng = np.random.default_rng(3)
    quiet = np.c_[rng.normal(0, 1e-4 / np.sqrt(dt), (n, 3)), rng.normal(0, 1e-3 / np.sqrt(dt), (n, 3))]
    # 40 Hz vibration, 4 cycles per 0.1 s interval: a quadratic over the interval leaves all of it,
    # rms amplitude / sqrt(2), i.e. density amplitude * sqrt(dt / 2).
    shake = quiet.copy()
    shake[:, 0] += 0.2 * np.sin(2 * np.pi * 40 * t * 1e-9)
    shake[:, 4] += 3.0 * np.sin(2 * np.pi * 40 * t * 1e-9)
    got = train_stage.train_params_for(params, "d", {"a": (t, quiet), "b": (t, shake)}, [0.1]).network
    m = in_motion_densities(t, shake[:, :3], shake[:, 3:], 0.1)
    assert (got.gyro_eta_init, got.acc_eta_init) == (m.gyro ** 2, m.accel ** 2)
    np.testing.assert_allclose([m.gyro, m.accel], np.array([0.2, 3.0]) * np.sqrt(dt / 2), rtol=0.1)
    quiet_only = train_stage.train_params_for(params, "d", {"a": (t, quiet)}, [0.1]).network
    assert (quiet_only.gyro_eta_init, quiet_only.acc_eta_init) == (1e-3 ** 2, 1e-2 ** 2)
    model = validate_params({**params.model_dump(), "pgo": {**params.pgo.model_dump(), "imu_noise": "model"}})
    as_model = train_stage.train_params_for(model, "d", {"b": (t, shake)}, [0.1]).network
    assert (as_model.gyro_eta_init, as_model.acc_eta_init) == (1e-3 ** 2, 1e-2 ** 2)


def test_both_label_anchors_read_the_same_ideal_labels_alike(tree):
    """With exact labels and PGO nodes, chained and PGO-anchored states coincide, so the
    two anchors train the same network (up to float rounding in the states)."""
    params, _, _ = tree
    from kiss_imu.train.dataset import pseudo_label_states
    labels = pd.read_parquet(layout.labels_path(params, "s1"))
    nodes = pd.read_parquet(layout.refined_pgo_path(params, "s1"))
    a = pseudo_label_states(labels, nodes, anchor="chain")
    b = pseudo_label_states(labels, nodes, anchor="pgo")
    assert a.usable.all() and b.usable.all()
    for k in ("R_i", "p_i", "v_i", "R_j", "p_j", "v_j"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), atol=1e-9)


def test_stage_writes_model_metrics_and_curves_byte_identically(tree):
    params, _, ext = tree
    (ext / "gt.parquet").write_text("not parquet: self-supervised variants must not read it")
    train_stage.main(params, ["d", "gmm"])
    first = _outputs("gmm")
    assert not (layout.model_dir("d", "gmm") / "checkpoint.pt").exists()
    train_stage.main(params, ["d-gmm"])
    assert _outputs("gmm") == first
    metrics = json.loads(first["metrics.json"])
    assert metrics["variant"] == "gmm" and metrics["epochs"] == 2
    assert metrics["n_train"] + metrics["n_val"] == metrics["sequences"]["s1"]["usable"]
    curves = pd.read_csv(layout.model_dir("d", "gmm") / "curves.csv")
    assert curves["epoch"].tolist() == [1, 2] and np.isfinite(curves["val_loss"]).all()
    net, extra = load_model(layout.model_dir("d", "gmm") / "model.pt")
    assert extra["variant"] == "gmm" and net.config.context == 10
    train_stage.main(params, ["d", "plain"])  # reads no GMM weights file either
    assert _outputs("plain")["model.pt"] != first["model.pt"]  # weighting changed the training


def test_supervised_variant_trains_on_ground_truth_and_needs_it(tree):
    params, _, ext = tree
    with pytest.raises(InputError, match=r"no training sequence has ground truth"):
        train_stage.main(params, ["d", "supervised"])
    seq, _ = simulate(duration_s=6.0, name="s1")
    t = np.arange(seq.t_ns[0], seq.t_ns[-1], 2_500_000)
    s = (t - seq.t_ns[0]) * 1e-9
    q = matrix_to_quat(rotation(s))

    def held_out_position_loss(p):
        write_table(pd.DataFrame({"t_ns": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "qx": q[:, 0],
                                  "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]}), ext / "gt.parquet")
        train_stage.main(params, ["d", "supervised"])
        return json.loads(_outputs("supervised")["metrics.json"])["best_val_L_p"]

    exact = held_out_position_loss(position(s))
    # The same trajectory plus a 2 m/s^2 acceleration the IMU does not see (a constant velocity
    # offset would not do: the labels' own velocity anchors each interval): if the stage trains
    # and scores on gt.parquet, its held-out position loss must grow by far.
    drifted = held_out_position_loss(position(s) + np.outer(s * s, [1.0, 0.0, 0.0]))
    assert exact < 0.01 and drifted > 10 * exact


def test_no_usable_labels_fail_with_the_files_named(tree):
    params, labels, _ = tree
    write_table(labels.assign(valid=False), layout.labels_path(params, "s1"))
    with pytest.raises(InputError, match=r"0 usable training samples in \[.*s1\.parquet'\].*label_invalid"):
        train_stage.main(params, ["d", "plain"])


def test_bad_arguments_are_named(tree):
    params, _, _ = tree
    with pytest.raises(ParamsError, match="variant 'fancy'"):
        train_stage.main(params, ["d", "fancy"])
    with pytest.raises(ParamsError, match="dataset 'x'"):
        train_stage.main(params, ["x-gmm"])
