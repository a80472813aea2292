"""Must-shows on the default data: the simulator's sequences (conf/dataset/sim.yaml).

IMU and truth `motion` labels come from the simulator's public functions (no bags are
written); windows are labelled by the label all their samples share.
"""

import numpy as np
import pytest

from kiss_imu.config.gmm import GmmParams
from kiss_imu.motion.descriptors import window_descriptors
from kiss_imu.motion.distances import feature_distances, overall_distance
from kiss_imu.motion.gmm import fit_motion_model
from kiss_imu.sim.simulate import build, motion_labels, simulate_imu
from simconf import default_simulation


@pytest.fixture(scope="module")
def simulated():
    sim, cfg = default_simulation(), GmmParams()
    out = {}
    for key in sim.sequences:
        m = build(sim, key)
        imu = simulate_imu(m)
        d = window_descriptors(imu.t_ns, imu.out.gyro, imu.out.accel, cfg.window_s, cfg.features,
                               cfg.gravity_lowpass_s, cfg.min_samples_per_window, source=key)
        labels = motion_labels(m, imu.state)
        idx = np.searchsorted(imu.t_ns, np.stack([d.t_start_ns, d.t_end_ns], 1))
        window_label = np.array([labels[a] if (labels[a:b] == labels[a]).all() else "mixed" for a, b in idx])
        out[key] = (d, window_label, m.platform.kind, imu.t_ns + m.seq.start_time_ns, imu.out)
    return out


@pytest.fixture(scope="module")
def fits(simulated):
    """The default gmm params fitted on each platform's training sequence (once per module)."""
    out = {}
    for platform in ("wheeled", "quadruped"):
        train, _ = train_and_tests(simulated, platform)
        d = simulated[train][0]
        out[platform] = fit_motion_model(d.values, d.names, GmmParams(), np.random.default_rng(0))
    return out


def train_and_tests(simulated, platform):
    keys = [k for k, v in simulated.items() if v[2] == platform]
    train = [k for k in keys if k.endswith("_train")]
    assert len(train) == 1, keys  # the preset's naming: <platform>_train is the seen sequence
    return train[0], [k for k in keys if k != train[0]]


def test_wheeled_sharp_turns_weigh_above_one_and_straight_below(simulated, fits):
    train, _ = train_and_tests(simulated, "wheeled")
    label = simulated[train][1]
    fit = fits["wheeled"]
    turn, straight = fit.weights[label == "turn"], fit.weights[label == "straight"]
    assert len(turn) >= 20 and len(straight) >= 150
    assert np.mean(turn > 1.0) >= 0.9, np.sort(turn)
    # K = 3 (a component needs at least its 20 parameters' worth of windows): the straight windows
    # of the start-up acceleration and of the rougher stretch at 20-26 s (acc_lin_norm_std 0.10
    # against 0.06) form a rarer class of their own, 16 % of the straight ones, weighted 1.1.
    assert np.mean(straight < 1.0) >= 0.8, np.sort(straight)
    assert np.median(turn) > 2.0 * np.median(straight)
    assert fit.model.class_weights.mean() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("platform", ["wheeled", "quadruped"])
def test_most_different_test_sequence_has_the_largest_wasserstein_distance(simulated, fits, platform):
    train, tests = train_and_tests(simulated, platform)
    d_train, fit = simulated[train][0], fits[platform]
    dist = {k: overall_distance(feature_distances(fit.model.scaler.transform(simulated[k][0].values),
                                                  fit.z, d_train.names)) for k in tests}
    # The preset's more-turning / more-aggressive sequence is the one whose motion differs most:
    # it has the largest share of turning windows of all test sequences.
    turn_label = "turn" if platform == "wheeled" else "trot_turn"
    share = {k: np.mean(simulated[k][1] == turn_label) for k in tests}
    most = max(share, key=share.get)
    assert most == {"wheeled": "wheeled_turns", "quadruped": "quadruped_aggressive"}[platform]
    assert max(dist, key=dist.get) == most, dist
    assert dist[most] > 2.0 * min(dist.values())


def test_gmm_and_motion_stages_on_the_default_wheeled_data(simulated, tmp_path, monkeypatch):
    """The stages themselves, on the simulator's IMU written as extract would (imu.parquet)."""
    import pandas as pd

    import gmm as gmm_stage
    import layout
    import motion as motion_stage
    from kiss_imu.config import validate_params
    from kiss_imu.io.artifacts import read_frame_checked, read_json_checked, write_table

    monkeypatch.setattr(layout, "DATA", tmp_path)
    train, tests = train_and_tests(simulated, "wheeled")
    seq = {"dataset": "wheeled", "root": "r", "bag": "b", "lidar": {"topic": "/p"}, "imu": {"topic": "/i"}}
    params = validate_params({"sequences": {k: dict(seq, role="train" if k == train else "test")
                                            for k in [train] + tests},
                              "datasets": {"wheeled": {}}, "dataset_names": ["wheeled"]})
    for key in [train] + tests:
        t_ns, out = simulated[key][3], simulated[key][4]
        write_table(pd.DataFrame({"t_ns": t_ns, **{c: out.gyro[:, i] for i, c in enumerate(["gx", "gy", "gz"])},
                                  **{c: out.accel[:, i] for i, c in enumerate(["ax", "ay", "az"])}}),
                    layout.extract_dir(params, key) / "imu.parquet")
    gmm_stage.main(params, ["wheeled"])
    motion_stage.main(params, ["wheeled"])
    weights = read_frame_checked(layout.gmm_dir("wheeled") / "weights.parquet")
    label = simulated[train][1]
    assert set(weights["sequence"]) == {train} and len(weights) == len(label)
    w = weights["weight"].to_numpy()
    assert np.mean(w[label == "turn"] > 1) >= 0.9 and np.mean(w[label == "straight"] < 1) >= 0.8  # as above
    assert read_json_checked(layout.motion_path("wheeled"))["most_different_test"] == "wheeled_turns"
