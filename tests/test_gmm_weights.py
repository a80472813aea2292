"""Class-balanced weights (Cui et al. 2019) and the interval look-up against closed forms."""

import numpy as np
import pandas as pd
import pytest

from kiss_imu.config.gmm import GmmParams
from kiss_imu.errors import InputError
from kiss_imu.motion.gmm import fit_motion_model
from kiss_imu.motion.weights import class_balanced_weights, occupancy, window_weights, window_weights_at

from test_gmm_fit import NAMES, SIZES, clusters


def test_class_weights_closed_form_and_mean_one():
    n = np.array([700.0, 250.0, 50.0])
    beta = 0.99
    raw = (1 - beta) / (1 - beta ** n)
    w = class_balanced_weights(n, beta)
    np.testing.assert_allclose(w, raw / raw.mean(), rtol=1e-12)
    assert w.mean() == pytest.approx(1.0, abs=1e-12)
    assert np.argmax(w) == 2 and np.all(np.diff(w) > 0)


def test_beta_limits_uniform_and_inverse_frequency():
    n = np.array([700.0, 250.0, 50.0])
    np.testing.assert_allclose(class_balanced_weights(n, 1e-9), 1.0, atol=1e-8)
    inv = (1 / n) / np.mean(1 / n)
    np.testing.assert_allclose(class_balanced_weights(n, 1 - 1e-9), inv, rtol=1e-5)


def test_empty_component_and_bad_beta_are_errors():
    with pytest.raises(InputError, match=r"N_g = \[10\.0, 0\.0\]; expected finite values > 0"):
        class_balanced_weights([10.0, 0.0], 0.9)
    with pytest.raises(ValueError, match="beta = 1.0"):
        class_balanced_weights([10.0], 1.0)


def test_window_weights_on_known_clusters():
    x, labels = clusters(np.random.default_rng(11))
    fit = fit_motion_model(x, NAMES, GmmParams(k_min=1, k_max=5, n_init=2), np.random.default_rng(0))
    assert fit.model.n_components == 3
    w_tilde = fit.model.class_weights
    assert w_tilde.mean() == pytest.approx(1.0, abs=1e-12)
    # Components are sorted by size, so the rare cluster is the last one, and gets the largest weight.
    assert np.argmax(w_tilde) == 2
    np.testing.assert_allclose(fit.model.counts, SIZES, atol=3)
    np.testing.assert_allclose(fit.weights, fit.resp @ w_tilde, rtol=1e-14)
    mean_by_cluster = [fit.weights[labels == c].mean() for c in range(3)]
    assert mean_by_cluster[2] > 1.0 > mean_by_cluster[0]
    assert mean_by_cluster[2] > mean_by_cluster[1] > mean_by_cluster[0]
    raw, balanced = occupancy(fit.resp, fit.weights)
    np.testing.assert_allclose(raw.sum(), 1.0)
    np.testing.assert_allclose(balanced.sum(), 1.0)
    uniform = np.full(3, 1 / 3)
    assert np.abs(balanced - uniform).sum() < 0.5 * np.abs(raw - uniform).sum()
    assert balanced.min() / balanced.max() > raw.min() / raw.max()


def test_occupancy_closed_form_for_hard_assignments():
    resp = np.repeat(np.eye(2), [3, 1], axis=0)  # 3 windows in component 0, 1 in component 1
    cw = np.array([0.5, 1.5])
    raw, bal = occupancy(resp, window_weights(resp, cw))
    np.testing.assert_allclose(raw, [0.75, 0.25])
    np.testing.assert_allclose(bal, [1.5 / 3.0, 1.5 / 3.0])


def weights_table():
    # Windows [0,10) w=1, [10,20) w=3, gap, [30,40) w=2 (ns)
    return pd.DataFrame({"sequence": ["a"] * 3 + ["b"], "t_start_ns": [0, 10, 30, 0],
                         "t_end_ns": [10, 20, 40, 10], "weight": [1.0, 3.0, 2.0, 9.0]})


def test_window_weights_at_overlap_weighted_mean():
    df = weights_table()
    got = window_weights_at(df, [0, 2, 5, 15, 5, 18, 0], [10, 8, 15, 35, 45, 30, 40], sequence="a")
    expected = [1.0, 1.0, (5 * 1 + 5 * 3) / 10, (5 * 3 + 5 * 2) / 10, (5 + 30 + 20) / 25,
                3.0, (10 + 30 + 20) / 30]
    np.testing.assert_allclose(got, expected, rtol=1e-14)


def test_window_weights_at_outside_windows_uses_the_nearest_and_is_never_nan():
    df = weights_table()
    got = window_weights_at(df, [21, 40, 50, 26, -5, 12], [23, 41, 60, 29, -1, 12], sequence="a")
    np.testing.assert_allclose(got, [3.0, 2.0, 2.0, 2.0, 1.0, 3.0])


def test_window_weights_at_errors():
    df = weights_table()
    with pytest.raises(InputError, match=r"holds sequences \['a', 'b'\]; pass sequence="):
        window_weights_at(df, [0], [1])
    with pytest.raises(InputError, match="no windows of sequence 'c'"):
        window_weights_at(df, [0], [1], sequence="c")
    with pytest.raises(InputError, match="t_end_ns = 3 < t_start_ns = 5"):
        window_weights_at(df, [5], [3], sequence="a")
    with pytest.raises(InputError, match=r"lacks column\(s\) \['weight'\]"):
        window_weights_at(df.drop(columns="weight"), [0], [1], sequence="a")
