"""GMM fitting: BIC model selection, responsibilities vs sklearn, storage, determinism, errors."""

import json

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from kiss_imu.config.gmm import GmmParams
from kiss_imu.errors import ArtifactError, InputError
from kiss_imu.motion.gmm import MotionModel, component_parameters, fit_gmm, fit_motion_model, fit_scaler, responsibilities
from kiss_imu.motion.weights import window_weights

NAMES = ("f0", "f1", "f2")
CENTRES = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 2.0], [0.0, 7.0, -3.0]])
SIZES = (700, 250, 50)  # dominant, common, rare


def clusters(rng, sizes=SIZES, centres=CENTRES, scale=(1.0, 0.5, 2.0)):
    x = np.concatenate([c + rng.normal(size=(n, len(c))) * scale for c, n in zip(centres, sizes)])
    labels = np.repeat(np.arange(len(sizes)), sizes)
    return x, labels


def test_bic_recovers_the_number_of_clusters():
    for seed, k_true in ((1, 3), (2, 2), (3, 1)):
        rng = np.random.default_rng(seed)
        x, _ = clusters(rng, SIZES[:k_true], CENTRES[:k_true])
        fit = fit_gmm(fit_scaler(x, NAMES).transform(x), range(1, 6), np.random.default_rng(0), n_init=1)
        assert fit.k == k_true, [r["bic"] for r in fit.bic]
        bics = {r["k"]: r["bic"] for r in fit.bic}
        assert min(bics, key=bics.get) == k_true


def test_min_component_share_rejects_a_k_that_isolates_a_few_outliers():
    rng = np.random.default_rng(12)
    x, _ = clusters(rng, (500, 500), CENTRES[:2])
    x = np.concatenate([x, CENTRES[2] + 0.1 * rng.normal(size=(4, 3))])  # 4 of 1004 windows
    z = fit_scaler(x, NAMES).transform(x)
    guarded = fit_gmm(z, range(1, 5), np.random.default_rng(0), n_init=1, min_component_share=0.01)
    rows = {r["k"]: r for r in guarded.bic}
    free = min(rows, key=lambda k: rows[k]["bic"])  # what BIC alone would choose
    assert free >= 3 and guarded.k == 2
    assert not rows[free]["eligible"] and 3 / 1004 < rows[free]["min_component_share"] < 0.01
    assert rows[1]["eligible"] and rows[2]["eligible"]


def test_a_component_needs_at_least_as_many_windows_as_it_has_parameters():
    # 3 features, full covariance: a component has 3 + 6 = 9 parameters. A tight group of 7 windows
    # passes a floor of 5 windows and a 0.5 % share, but a Gaussian on 7 points in 3-D is
    # near-singular: BIC alone would take it as a motion class.
    assert component_parameters(3) == 9 and component_parameters(5) == 20 and component_parameters(5, "diag") == 10
    rng = np.random.default_rng(3)
    x, _ = clusters(rng, (500, 500), CENTRES[:2])
    x = np.concatenate([x, CENTRES[2] + 0.1 * rng.normal(size=(7, 3))])  # 7 of 1007 windows
    z = fit_scaler(x, NAMES).transform(x)
    guarded = fit_gmm(z, range(1, 5), np.random.default_rng(0), n_init=1, min_component_share=0.005,
                      min_component_windows=5)
    rows = {r["k"]: r for r in guarded.bic}
    free = min(rows, key=lambda k: rows[k]["bic"])  # what BIC alone would choose
    assert free >= 3 and 5 <= rows[free]["min_component_windows"] < 9 and rows[free]["min_component_share"] > 0.005
    assert guarded.k == 2 and not rows[free]["eligible"] and rows[2]["eligible"]
    assert all(r["required_windows"] == 9 for r in guarded.bic)


def test_components_sorted_by_weight_and_match_true_clusters():
    x, _ = clusters(np.random.default_rng(4))
    scaler = fit_scaler(x, NAMES)
    fit = fit_gmm(scaler.transform(x), [3], np.random.default_rng(0))
    assert np.all(np.diff(fit.mix_weights) < 0)
    np.testing.assert_allclose(fit.mix_weights, np.array(SIZES) / sum(SIZES), atol=0.01)
    np.testing.assert_allclose(fit.means * scaler.scale + scaler.mean, CENTRES, atol=0.4)


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_responsibilities_match_sklearn(covariance_type):
    rng = np.random.default_rng(5)
    x, _ = clusters(rng)
    gm = GaussianMixture(3, covariance_type=covariance_type, random_state=0).fit(x)
    cov = gm.covariances_ if covariance_type == "full" else np.stack([np.diag(c) for c in gm.covariances_])
    probe = x[::7] + rng.normal(size=x[::7].shape)
    np.testing.assert_allclose(responsibilities(probe, gm.means_, cov, gm.weights_),
                               gm.predict_proba(probe), atol=1e-9)


def test_scaler_standardises_with_training_statistics():
    x, _ = clusters(np.random.default_rng(6))
    s = fit_scaler(x, NAMES)
    z = s.transform(x)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(s.transform(x[:3] * 0 + s.mean + s.scale), 1.0, atol=1e-12)


def test_zero_variance_feature_is_a_clear_error_not_nan():
    x, _ = clusters(np.random.default_rng(7))
    x[:, 1] = 0.25
    with pytest.raises(InputError, match=r"zero variance over 1000 windows in feature\(s\) f1 \(std 0, mean 0\.25\)"):
        fit_scaler(x, NAMES)
    with pytest.raises(InputError, match="zero variance"):
        fit_motion_model(x, NAMES, GmmParams(features=["gyro_mean_x"]), np.random.default_rng(0))


def test_fit_is_deterministic_and_model_round_trips_through_json():
    x, _ = clusters(np.random.default_rng(8))
    cfg = GmmParams(k_min=1, k_max=4, n_init=1)
    a = fit_motion_model(x, NAMES, cfg, np.random.default_rng(3))
    b = fit_motion_model(x, NAMES, cfg, np.random.default_rng(3))
    text = json.dumps(a.model.to_json(), sort_keys=True)
    assert text == json.dumps(b.model.to_json(), sort_keys=True)
    back = MotionModel.from_json(json.loads(text))
    np.testing.assert_array_equal(window_weights(back.responsibilities(a.z), back.class_weights), a.weights)
    np.testing.assert_array_equal(back.scaler.transform(x), a.z)
    bad = json.loads(text)
    bad["means"] = bad["means"][:-1]
    with pytest.raises(ArtifactError, match=r"means has shape"):
        MotionModel.from_json(bad, "m.json")


def test_fixed_k_skips_selection_and_too_few_windows_is_an_error():
    x, _ = clusters(np.random.default_rng(9))
    fit = fit_motion_model(x, NAMES, GmmParams(fixed_k=5), np.random.default_rng(0))
    assert fit.model.n_components == 5 and [r["k"] for r in fit.bic] == [5]
    with pytest.raises(InputError, match=r"4 training windows cannot fit K = \[5\]"):
        fit_gmm(x[:4], [5], np.random.default_rng(0))


def test_params_ranges_are_checked():
    with pytest.raises(ValueError, match="k_min = 5 > k_max = 2"):
        GmmParams(k_min=5, k_max=2)
    with pytest.raises(ValueError, match="unknown feature"):
        GmmParams(features=["speed"])
    with pytest.raises(ValueError):
        GmmParams(beta=1.0)


def test_conf_default_matches_the_model_defaults_and_bad_params_name_the_key():
    from pathlib import Path

    import yaml

    from kiss_imu.config import validate_params
    from kiss_imu.errors import ParamsError

    conf = Path(__file__).resolve().parent.parent / "conf" / "gmm" / "default.yaml"
    assert GmmParams(**yaml.safe_load(conf.read_text())) == GmmParams()
    seq = {"dataset": "d", "role": "train", "root": "r", "bag": "b", "lidar": {"topic": "/p"}, "imu": {"topic": "/i"}}
    base = {"sequences": {"s": seq}, "datasets": {"d": {}}, "dataset_names": ["d"]}
    with pytest.raises(ParamsError, match=r"gmm\.features = \['gyro_speed'\]: .*unknown feature"):
        validate_params({**base, "gmm": {"features": ["gyro_speed"]}})
    with pytest.raises(ParamsError, match=r"gmm\.beta = 1\.5"):
        validate_params({**base, "gmm": {"beta": 1.5}})
