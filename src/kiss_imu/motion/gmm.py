"""Standardisation, GMM fitting with BIC model selection, and the stored motion model.

The model is stored as JSON (not pickle): byte-deterministic, safe to load, and readable
by the report. Responsibilities are computed here from the stored parameters, so loading
a model never needs scikit-learn's pickled objects; tests check them against sklearn.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import logsumexp

from kiss_imu.errors import ArtifactError, InputError

log = logging.getLogger(__name__)

MODEL_FORMAT = "kiss_imu.motion_model/1"


@dataclass(frozen=True)
class Scaler:
    """Feature-wise standardisation z = (x - mean) / scale with training statistics."""

    names: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray

    def transform(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(self.names):
            raise InputError(f"descriptors of shape {x.shape}; expected (n, {len(self.names)}) "
                             f"for features {list(self.names)}")
        return (x - self.mean) / self.scale


def fit_scaler(x: np.ndarray, names: Sequence[str], source: str = "training descriptors") -> Scaler:
    """Training mean and std per feature; a (near-)constant feature is an InputError, not a NaN."""
    x = np.asarray(x, dtype=np.float64)
    names = tuple(names)
    if x.ndim != 2 or x.shape[1] != len(names) or len(x) < 2:
        raise InputError(f"{source}: shape {x.shape}; expected (n >= 2, {len(names)}) for {list(names)}")
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    # Relative floor: a feature that only varies by round-off is constant.
    flat = scale <= 1e-9 * np.maximum(1.0, np.abs(mean))
    if flat.any():
        bad = ", ".join(f"{names[i]} (std {scale[i]:.3g}, mean {mean[i]:.6g})" for i in np.flatnonzero(flat))
        raise InputError(f"{source}: zero variance over {len(x)} windows in feature(s) {bad}; "
                         "standardising would divide by zero. Expected varying motion, or drop the "
                         "feature from gmm.features")
    return Scaler(names, mean, scale)


@dataclass(frozen=True)
class MotionModel:
    """A fitted motion GMM over standardised descriptors plus its class-balanced weights."""

    scaler: Scaler
    means: np.ndarray          # (K, D)
    covariances: np.ndarray    # (K, D, D), full even when fitted diagonal
    mix_weights: np.ndarray    # (K,) pi_g
    class_weights: np.ndarray  # (K,) normalised w~_g (mean 1 over components)
    counts: np.ndarray         # (K,) N_g = sum of training responsibilities
    beta: float
    descriptor: dict[str, Any]  # window_s, gravity_lowpass_s, min_samples_per_window

    @property
    def n_components(self) -> int:
        return len(self.mix_weights)

    def responsibilities(self, z: np.ndarray) -> np.ndarray:
        """gamma_g(z_n) for standardised descriptors z (n, D) -> (n, K), rows sum to 1."""
        return responsibilities(z, self.means, self.covariances, self.mix_weights)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": MODEL_FORMAT,
            "features": list(self.scaler.names),
            "scaler_mean": self.scaler.mean.tolist(),
            "scaler_scale": self.scaler.scale.tolist(),
            "means": self.means.tolist(),
            "covariances": self.covariances.tolist(),
            "mix_weights": self.mix_weights.tolist(),
            "class_weights": self.class_weights.tolist(),
            "counts": self.counts.tolist(),
            "beta": self.beta,
            "descriptor": dict(self.descriptor),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], source: str = "motion model") -> "MotionModel":
        if data.get("format") != MODEL_FORMAT:
            raise ArtifactError(f"{source}: format {data.get('format')!r}; expected {MODEL_FORMAT!r} "
                                "(rerun the gmm stage)")
        try:
            names = tuple(data["features"])
            d = len(names)
            arrays = {k: np.asarray(data[k], dtype=np.float64) for k in
                      ("scaler_mean", "scaler_scale", "means", "covariances", "mix_weights",
                       "class_weights", "counts")}
            k = len(arrays["mix_weights"])
            expected = {"scaler_mean": (d,), "scaler_scale": (d,), "means": (k, d),
                        "covariances": (k, d, d), "class_weights": (k,), "counts": (k,)}
            for key, shape in expected.items():
                if arrays[key].shape != shape:
                    raise ArtifactError(f"{source}: {key} has shape {arrays[key].shape}; expected {shape}")
            return cls(Scaler(names, arrays["scaler_mean"], arrays["scaler_scale"]), arrays["means"],
                       arrays["covariances"], arrays["mix_weights"], arrays["class_weights"],
                       arrays["counts"], float(data["beta"]), dict(data["descriptor"]))
        except KeyError as exc:
            raise ArtifactError(f"{source}: missing key {exc}; rerun the gmm stage") from None


def responsibilities(z: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                     mix_weights: np.ndarray) -> np.ndarray:
    """Posterior component probabilities of a full-covariance GMM (log-sum-exp, Cholesky)."""
    z = np.asarray(z, dtype=np.float64)
    log_p = np.empty((len(z), len(mix_weights)))
    for g, (mu, cov) in enumerate(zip(means, covariances)):
        chol = np.linalg.cholesky(cov)
        y = solve_triangular(chol, (z - mu).T, lower=True)
        log_det = 2.0 * np.sum(np.log(np.diag(chol)))
        log_p[:, g] = (np.log(mix_weights[g]) - 0.5 * (np.sum(y * y, axis=0) + log_det
                                                        + z.shape[1] * np.log(2.0 * np.pi)))
    return np.exp(log_p - logsumexp(log_p, axis=1, keepdims=True))


@dataclass(frozen=True)
class GmmFit:
    means: np.ndarray
    covariances: np.ndarray
    mix_weights: np.ndarray
    bic: list[dict[str, Any]]  # one row per K tried: k, bic, log_likelihood, converged, n_iter
    k: int


def component_parameters(n_features: int, covariance_type: str = "full") -> int:
    """Free parameters of one Gaussian component: its mean and its covariance (full: D(D+1)/2
    entries, diag: D)."""
    d = int(n_features)
    if covariance_type == "full":
        return d + d * (d + 1) // 2
    if covariance_type == "diag":
        return 2 * d
    raise ValueError(f"covariance_type {covariance_type!r}; expected 'full' or 'diag'")


def fit_gmm(z: np.ndarray, k_values: Sequence[int], rng: np.random.Generator, *,
            covariance_type: str = "full", reg_covar: float = 1e-6, n_init: int = 3,
            max_iter: int = 200, tol: float = 1e-4, min_component_share: float = 0.0,
            min_component_windows: float = 0.0) -> GmmFit:
    """Fit one sklearn GaussianMixture per K; keep the lowest BIC (ties -> smaller K).

    A K whose smallest component holds fewer windows than one component has parameters
    (`component_parameters`: 20 for 5 features with full covariance), or than
    `min_component_windows`, or less than `min_component_share` of them (soft counts), is not
    eligible when several K are tried: a Gaussian fitted to fewer windows than it has
    parameters is near-singular (its likelihood, hence BIC, is spuriously high), such a
    component is a handful of outlier windows rather than a motion class, and inverse-frequency
    weights would let it dominate both the loss and the mean-1 normalisation. K = k_min is
    always eligible as a fallback, so selection never fails.

    Components are sorted by decreasing mixture weight so artifacts list the dominant
    motion first and do not depend on EM's arbitrary labelling.
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    z = np.asarray(z, dtype=np.float64)
    k_values = sorted(set(int(k) for k in k_values))
    too_big = [k for k in k_values if k > len(z)]
    if too_big:
        raise InputError(f"{len(z)} training windows cannot fit K = {too_big} components; "
                         "expected at least K windows (more data, or lower gmm.k_max / gmm.fixed_k)")
    # One seed drawn from the caller's generator; K is added so each K gets its own stream.
    base_seed = int(rng.integers(0, 2**31 - 1 - max(k_values)))
    min_windows = max(float(min_component_windows), float(component_parameters(z.shape[1], covariance_type)))
    rows, best = [], None
    for k in k_values:
        gm = GaussianMixture(n_components=k, covariance_type=covariance_type, reg_covar=reg_covar,
                             n_init=n_init, max_iter=max_iter, tol=tol, random_state=base_seed + k)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            gm.fit(z)
        bic = float(gm.bic(z))
        min_count = float(gm.predict_proba(z).sum(axis=0).min())
        min_share = min_count / len(z)
        eligible = len(k_values) == 1 or k == k_values[0] or (
            min_share >= min_component_share and min_count >= min_windows)
        rows.append({"k": k, "bic": bic, "log_likelihood": float(gm.score(z) * len(z)),
                     "min_component_windows": min_count, "min_component_share": min_share,
                     "required_windows": min_windows,
                     "eligible": bool(eligible),
                     "converged": bool(gm.converged_), "n_iter": int(gm.n_iter_)})
        if not gm.converged_:
            log.warning("GMM with K=%d did not converge in %d iterations", k, max_iter)
        if eligible and (best is None or bic < best[0]):
            best = (bic, gm)
    gm = best[1]
    means, covs, pis = gm.means_, _full_covariances(gm, covariance_type), gm.weights_
    order = np.lexsort((means[:, 0], -pis))
    log.info("GMM: K=%d chosen by BIC over %s (%d windows, %d features)",
             gm.n_components, k_values, len(z), z.shape[1])
    return GmmFit(np.ascontiguousarray(means[order]), np.ascontiguousarray(covs[order]),
                  np.ascontiguousarray(pis[order]), rows, gm.n_components)


def _full_covariances(gm, covariance_type: str) -> np.ndarray:
    cov = np.asarray(gm.covariances_, dtype=np.float64)
    if covariance_type == "full":
        return cov
    if covariance_type == "diag":
        return np.stack([np.diag(c) for c in cov])
    raise ValueError(f"covariance_type {covariance_type!r}; expected 'full' or 'diag'")


@dataclass(frozen=True)
class MotionFit:
    """Everything the gmm stage writes: the model, the BIC table and per-window results."""

    model: MotionModel
    bic: list[dict[str, Any]]
    z: np.ndarray           # standardised training descriptors (n, D)
    resp: np.ndarray        # gamma (n, K)
    weights: np.ndarray     # w_n (n,)


def fit_motion_model(values: np.ndarray, names: Sequence[str], cfg, rng: np.random.Generator,
                     source: str = "training descriptors") -> MotionFit:
    """Standardise, select K by BIC, fit, and balance (cfg: kiss_imu.config.gmm.GmmParams)."""
    from kiss_imu.motion.weights import class_balanced_weights, window_weights

    scaler = fit_scaler(values, names, source)
    z = scaler.transform(values)
    fit = fit_gmm(z, cfg.k_values(), rng, covariance_type=cfg.covariance_type,
                  reg_covar=cfg.reg_covar, n_init=cfg.n_init, max_iter=cfg.max_iter, tol=cfg.tol,
                  min_component_share=cfg.min_component_share,
                  min_component_windows=cfg.min_component_windows)
    resp = responsibilities(z, fit.means, fit.covariances, fit.mix_weights)
    counts = resp.sum(axis=0)
    class_w = class_balanced_weights(counts, cfg.beta)
    model = MotionModel(scaler, fit.means, fit.covariances, fit.mix_weights, class_w, counts,
                        float(cfg.beta), {"window_s": cfg.window_s,
                                          "gravity_lowpass_s": cfg.gravity_lowpass_s,
                                          "min_samples_per_window": cfg.min_samples_per_window})
    weights = window_weights(resp, class_w)
    if not np.all(np.isfinite(weights)):  # cannot happen for N_g > 0; guard the contract
        raise InputError(f"{source}: non-finite window weights; class weights {class_w.tolist()}")
    return MotionFit(model, fit.bic, z, resp, weights)
