"""How far a sequence's motion is from the training motion (paper Fig. 7).

Per feature: the 1-D Wasserstein-1 distance between the empirical distributions of the
standardised descriptor (so distances are in training standard deviations and comparable
across features). Overall: their mean over features. 1-D W1 = integral |F_u - F_v|, the
L1 distance between the two CDFs (scipy.stats.wasserstein_distance).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from scipy.stats import wasserstein_distance

from kiss_imu.errors import InputError


def feature_distances(z_seq: np.ndarray, z_train: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    """W1 per feature between a sequence's and the training set's standardised descriptors."""
    z_seq, z_train = np.asarray(z_seq, dtype=np.float64), np.asarray(z_train, dtype=np.float64)
    for what, z in (("sequence", z_seq), ("training", z_train)):
        if z.ndim != 2 or z.shape[1] != len(names) or len(z) == 0:
            raise InputError(f"{what} descriptors of shape {z.shape}; expected (n >= 1, {len(names)})")
    return {name: float(wasserstein_distance(z_seq[:, i], z_train[:, i])) for i, name in enumerate(names)}


def overall_distance(per_feature: dict[str, float]) -> float:
    """Mean of the per-feature distances."""
    return float(np.mean(list(per_feature.values())))


def histograms(groups: dict[str, np.ndarray], names: Sequence[str], bins: int) -> dict[str, Any]:
    """Density histograms per feature on shared edges spanning every group's values.

    groups: label (a sequence key or "train") -> (n, D) standardised descriptors.
    Returns {feature: {"edges": [...], "density": {label: [...]}}}.
    """
    out: dict[str, Any] = {}
    for i, name in enumerate(names):
        lo = min(float(z[:, i].min()) for z in groups.values())
        hi = max(float(z[:, i].max()) for z in groups.values())
        if hi <= lo:  # one distinct value everywhere: a unit bin around it
            lo, hi = lo - 0.5, hi + 0.5
        edges = np.linspace(lo, hi, bins + 1)
        out[name] = {"edges": edges.tolist(),
                     "density": {label: np.histogram(z[:, i], bins=edges, density=True)[0].tolist()
                                 for label, z in groups.items()}}
    return out
