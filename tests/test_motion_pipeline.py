"""The gmm and motion stages end to end on a wheeled robot with known motion labels.

tests/test_motion_sim.py runs the same stages on the project simulator's sequences; this
file keeps a small planar wheeled-robot IMU model whose turns it controls exactly:
straight driving with slow heading wander and sensor vibration, plus sharp turns (yaw
rate bumps of 1 rad/s, slowing down), with white noise and constant biases. The labels
come from the generator's own yaw-rate profile, as the simulator's truth `motion` would.
"""

import numpy as np
import pandas as pd
import pytest

import layout
from kiss_imu.config import validate_params
from kiss_imu.errors import InputError
from kiss_imu.io.artifacts import read_frame_checked, read_json_checked, write_table
from kiss_imu.motion.weights import window_weights_at

G = 9.81
RATE = 200.0


def wheeled_imu(rng, duration_s, n_turns, turn_s=2.5, peak_rate=1.0, speed=1.5):
    """IMU table and per-sample motion label ('straight' or 'turn') of a planar drive."""
    t = np.arange(int(duration_s * RATE)) / RATE
    slots = np.sort(rng.choice(np.arange(1, int(duration_s // 5) - 1), n_turns, replace=False))
    yaw_rate = 0.05 * np.sin(2 * np.pi * t / 17.0 + rng.uniform(0, 2 * np.pi))
    turn = np.zeros_like(t)
    slow, dslow = np.zeros_like(t), np.zeros_like(t)
    for slot in slots:
        x = (t - (slot * 5.0 + rng.uniform(1.5, 3.5))) / (turn_s / 2)
        inside = np.abs(x) < 1
        b = np.where(inside, (1 - x**2) ** 3, 0.0)
        turn += rng.choice([-1.0, 1.0]) * peak_rate * b
        slow += 0.4 * b
        dslow += 0.4 * np.where(inside, -6 * x * (1 - x**2) ** 2, 0.0) / (turn_s / 2)
    yaw_rate = yaw_rate + turn
    v, dv = speed * (1 - slow), -speed * dslow
    vib = lambda amp: amp * np.sin(2 * np.pi * 13.0 * t[:, None] + rng.uniform(0, 2 * np.pi, 3))  # noqa: E731
    gyro = np.stack([0 * t, 0 * t, yaw_rate], 1) + vib(0.01) + rng.normal(0, 0.004, (len(t), 3)) \
        + rng.normal(0, 0.002, 3)
    acc = np.stack([dv, v * yaw_rate, G + 0 * t], 1) + vib(0.3) + rng.normal(0, 0.05, (len(t), 3)) \
        + rng.normal(0, 0.02, 3)
    t_ns = 5_000_000_000 + np.arange(len(t), dtype=np.int64) * int(1e9 / RATE)
    table = pd.DataFrame({"t_ns": t_ns, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
                          "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2]})
    labels = np.where(np.abs(turn) > 0.3, "turn", "straight")
    return table, labels


SEQUENCES = {  # key: (role, number of sharp turns in 120 s, seed)
    "train_a": ("train", 4, 1), "train_b": ("train", 4, 2),
    "test_same": ("test", 4, 3), "test_turny": ("test", 10, 4), "test_slalom": ("test", 20, 5),
}


def make_params(sequences, **gmm):
    seq = {"dataset": "wheels", "root": "data/raw/x", "bag": "recording",
           "lidar": {"topic": "/points"}, "imu": {"topic": "/imu"}}
    return validate_params({"sequences": {k: dict(seq, role=role) for k, role in sequences.items()},
                            "datasets": {"wheels": {"platform": "wheeled"}}, "dataset_names": ["wheels"],
                            "gmm": gmm})


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    mp = pytest.MonkeyPatch()
    mp.setattr(layout, "DATA", root)
    params = make_params({k: v[0] for k, v in SEQUENCES.items()})
    labels = {}
    for key, (_, n_turns, seed) in SEQUENCES.items():
        table, labels[key] = wheeled_imu(np.random.default_rng(seed), 120.0, n_turns)
        write_table(table, layout.extract_dir(params, key) / "imu.parquet")
    import gmm as gmm_stage
    import motion as motion_stage
    gmm_stage.main(params, ["wheels"])
    first = {p.name: p.read_bytes() for p in sorted(layout.gmm_dir("wheels").iterdir())}
    gmm_stage.main(params, ["wheels"])
    motion_stage.main(params, ["wheels"])
    yield params, labels, first, gmm_stage
    mp.undo()


def window_labels(labels, n_windows):
    per = int(0.2 * RATE)
    w = labels[: n_windows * per].reshape(n_windows, per)
    return np.where((w == "turn").all(1), "turn", np.where((w == "straight").all(1), "straight", "mixed"))


def test_gmm_stage_is_byte_deterministic(project):
    _, _, first, _ = project
    second = {p.name: p.read_bytes() for p in sorted(layout.gmm_dir("wheels").iterdir())}
    assert sorted(first) == ["bic.csv", "model.json", "occupancy.csv", "summary.json", "weights.parquet"]
    assert first == second


def test_sharp_turns_weigh_above_one_and_straight_driving_below(project):
    _, labels, _, _ = project
    weights = read_frame_checked(layout.gmm_dir("wheels") / "weights.parquet")
    assert sorted(set(weights["sequence"])) == ["train_a", "train_b"]  # fitted on train only
    for seq in ("train_a", "train_b"):
        w = weights[weights["sequence"] == seq]
        lab = window_labels(labels[seq], len(w))
        turn_w, straight_w = w["weight"].to_numpy()[lab == "turn"], w["weight"].to_numpy()[lab == "straight"]
        assert len(turn_w) >= 15 and len(straight_w) >= 400
        assert np.mean(turn_w > 1.0) >= 0.9, np.sort(turn_w)
        assert np.mean(straight_w < 1.0) >= 0.9
        assert np.median(turn_w) > 2.0 * np.median(straight_w)
    assert np.isfinite(weights["weight"]).all()
    occ = pd.read_csv(layout.gmm_dir("wheels") / "occupancy.csv")
    assert occ["class_weight"].mean() == pytest.approx(1.0, abs=1e-12)
    u = 1.0 / len(occ)
    assert (occ["balanced_share"] - u).abs().sum() < (occ["raw_share"] - u).abs().sum()
    bic = pd.read_csv(layout.gmm_dir("wheels") / "bic.csv")
    eligible = bic[bic["eligible"]]
    assert bic.loc[bic["chosen"], "bic"].item() == eligible["bic"].min() and len(occ) >= 2
    assert (occ["n_g"] >= 0.01 * len(weights)).all()


def test_window_weights_at_reads_the_stage_output(project):
    weights = read_frame_checked(layout.gmm_dir("wheels") / "weights.parquet")
    w = weights[weights["sequence"] == "train_a"]
    s, e = w["t_start_ns"].to_numpy(), w["t_end_ns"].to_numpy()
    # Intervals equal to windows give their own weight; half-shifted ones the mean of two.
    np.testing.assert_allclose(window_weights_at(weights, s, e, sequence="train_a"), w["weight"])
    half = (e - s) // 2
    got = window_weights_at(weights, s[:-1] + half[:-1], e[:-1] + half[:-1], sequence="train_a")
    np.testing.assert_allclose(got, 0.5 * (w["weight"].to_numpy()[:-1] + w["weight"].to_numpy()[1:]))


def test_most_different_test_sequence_has_the_largest_wasserstein_distance(project):
    out = read_json_checked(layout.motion_path("wheels"), ["sequences", "histograms"])
    d = {k: v["wasserstein_overall"] for k, v in out["sequences"].items()}
    assert out["most_different_test"] == "test_slalom"
    assert d["test_slalom"] > d["test_turny"] > d["test_same"]
    assert d["test_same"] < 0.5 * d["test_turny"]
    assert set(out["sequences"]["test_slalom"]["wasserstein"]) == set(out["features"])
    # Angular speed (paper Fig. 7's feature) alone already orders them.
    ws = {k: v["wasserstein"]["gyro_norm_mean"] for k, v in out["sequences"].items()}
    assert ws["test_slalom"] > ws["test_turny"] > ws["test_same"]
    hist = out["histograms"]["gyro_norm_mean"]
    widths = np.diff(hist["edges"])
    for label in ("train", "test_same", "test_slalom"):
        assert np.sum(np.array(hist["density"][label]) * widths) == pytest.approx(1.0)


def test_short_training_sequence_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(layout, "DATA", tmp_path)
    params = make_params({"tiny": "train"})
    table, _ = wheeled_imu(np.random.default_rng(0), 0.1, 0)
    path = layout.extract_dir(params, "tiny") / "imu.parquet"
    write_table(table, path)
    import gmm as gmm_stage
    with pytest.raises(InputError, match=f"{path}: IMU spans 0.1000 s .* shorter than one motion window"):
        gmm_stage.main(params, ["wheels"])
    assert not layout.gmm_dir("wheels").exists()
