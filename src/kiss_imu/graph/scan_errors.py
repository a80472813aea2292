"""Scan errors: the part of an ICP edge's error that belongs to a scan, not to the edge.

KISS-ICP registers each scan against a local map. A scan registered a little off (its gait, its
deskewing, the map's coverage of it) errs once, at P_j = T_j Exp(n_j), and both edges it takes
part in carry that error with opposite signs: Z_ij = P_i^-1 P_j. Chained, these errors cancel
(the odometry drifts only by what each edge adds on its own), while a graph that takes each edge
as independent believes the chain drifts by all of it and lets the IMU carry the long spans
(docs/math.md, 'Scan errors'). With scan errors as states each node has a zero-mean factor on
its n_j, and each ICP factor reads its error as n_j - Ad(Z^-1) n_i plus its own (graph/residuals.py).

How the variance splits between scans and edges is a property of the recording: consecutive
residuals of independent edges do not correlate, those of a scan error correlate at -1/2 (the
error enters one edge with + and the next with -). For an edge variance s = 2 s_n + s_w the
lag-one correlation is rho = -s_n / s, so s_n = -rho s and s_w = (1 + 2 rho) s (a correlation
within two standard errors of zero, or positive, leaves the scans a negligible share; one within
two standard errors of -1/2, or beyond it, leaves the edges the share two standard errors allow);
the pose graph's variance-component estimation then refines both from there.
"""

from __future__ import annotations

import numpy as np

from kiss_imu.graph import residuals

__all__ = ["scan_error_information", "with_fallback", "split_edge_variance", "scan_error_rms", "drift_information", "drift_split",
           "MIN_SHARE", "DRIFT_LAGS"]

# Lags the persistent component is read from: lag one also carries the scan errors' -1/2.
DRIFT_LAGS = (2, 3, 4, 5)

# The smallest share of the edge variance a component keeps: it must stay positive definite, and
# a share this small makes it irrelevant to the solution.
MIN_SHARE = 1e-3


def with_fallback(icp_info: np.ndarray, has_info: np.ndarray, fallback_sigma_rot: float,
                  fallback_sigma_trans: float) -> np.ndarray:
    """(E,6,6) every edge's information, the fallback sigmas' where it has none (has_info False)."""
    fallback = np.diag(np.repeat([fallback_sigma_rot ** -2, fallback_sigma_trans ** -2], 3))
    return np.where(np.asarray(has_info, bool)[:, None, None], np.nan_to_num(icp_info), fallback[None])


def scan_error_information(icp_info: np.ndarray, has_info: np.ndarray, fallback_sigma_rot: float,
                           fallback_sigma_trans: float) -> np.ndarray:
    """(E+1,6,6) starting information of each node's scan error: the registration information of
    the edge that registered that scan (edge j-1 for node j; edge 0 for the first node), the
    fallback sigmas where that edge has none. Its scale is found per recording (module docstring)."""
    info = with_fallback(icp_info, has_info, fallback_sigma_rot, fallback_sigma_trans)
    return np.concatenate([info[:1], info], axis=0)


def _whitened(r: np.ndarray, info: np.ndarray, rows: slice) -> np.ndarray:
    L = np.linalg.cholesky(info[:, rows, rows])
    return np.einsum("eba,eb->ea", L, r[:, rows])  # L^T r: unit covariance under the information


def split_edge_variance(pose_factors, states, info: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """{'rot' | 'trans': (scan share, edge share, lag-one correlation)} of the edge variance, from the
    residuals of the independent-edge graph's solution `states` under `info` (its scaled
    information), over pairs of consecutive edges that both carry an ICP factor."""
    f = pose_factors
    r, _, _ = residuals.pose_between(states.R[f.i], states.p[f.i], states.R[f.j], states.p[f.j], f.T, False)
    pairs = np.flatnonzero(np.diff(np.asarray(f.i)) == 1)
    out = {}
    for name, rows in (("rot", slice(0, 3)), ("trans", slice(3, 6))):
        if pairs.size < 10:  # too few to tell: the edges keep it all
            out[name] = (MIN_SHARE, 1.0, float("nan"))
            continue
        w = _whitened(r, info, rows)
        (rho,), n_pairs = _lag_correlations(w, np.asarray(f.i), (1,))
        rho = float(rho)
        # A correlation within two standard errors (1 / sqrt(samples), a pair's three axes counted
        # apart) of zero is no evidence of scan errors: sampling noise alone would give the scans a
        # share and cost accuracy.
        se = 1.0 / np.sqrt(n_pairs * w.shape[1])
        evident = -rho > 2.0 * se
        # The same at the other end: the residuals of a solved graph can correlate below -1/2, which
        # the model cannot (s_w < 0). Left at a negligible share the edges' own component has no
        # redundancy, the estimation cannot raise it again and the graph takes the chain as exact
        # between scan errors (docs/math.md, 'Scan errors': adaptive graphs at LiDAR-only accuracy).
        share = float(np.clip(-rho, MIN_SHARE, 0.5 - 2.0 * se)) if evident else MIN_SHARE
        out[name] = (share, max(1.0 - 2.0 * share, MIN_SHARE), rho)
    return out


def scan_error_rms(n: np.ndarray) -> dict[str, float]:
    """RMS of the estimated scan errors: rotation [rad] and translation [m] norms."""
    n = np.asarray(n, np.float64)
    return {"rot": float(np.sqrt((n[:, :3] ** 2).sum(1).mean())), "trans": float(np.sqrt((n[:, 3:] ** 2).sum(1).mean()))}


def drift_information(icp_info: np.ndarray, has_info: np.ndarray, fallback_sigma_trans: float) -> np.ndarray:
    """(E+1,3,3) starting information of each node's persistent translation error: the marginal
    translation information of the edge ending at the node (edge 0's for node 0), the fallback
    sigma where that edge has none."""
    ok = np.asarray(has_info, bool)
    info = np.broadcast_to(np.eye(3) * fallback_sigma_trans ** -2, (len(ok), 3, 3)).copy()
    if ok.any():
        info[ok] = np.linalg.inv(np.linalg.inv(icp_info[ok])[:, 3:, 3:])
    return np.concatenate([info[:1], info], axis=0)


def _lag_correlations(w: np.ndarray, edge_index: np.ndarray, lags) -> tuple[np.ndarray, int]:
    """Correlation of whitened residual rows L factors apart (consecutive edges only) per lag, and
    the smallest number of pairs of rows over the lags."""
    out, n_min = [], w.shape[0]
    for L in lags:
        pairs = np.flatnonzero(edge_index[L:] - edge_index[:-L] == L)
        a, b = w[pairs], w[pairs + L]
        out.append(float((a * b).sum() / max(0.5 * ((a * a).sum() + (b * b).sum()), 1e-300)))
        n_min = min(n_min, a.shape[0])
    return np.array(out), n_min


def drift_split(pose_factors, states, info: np.ndarray, found: bool | None = None
                ) -> tuple[float, float, float, np.ndarray]:
    """(drift share, rho, scan share, correlations at lags 1, DRIFT_LAGS) of the translation edge variance.

    Model of an edge's translation error: its own white part, the difference of two scan errors and
    a persistent part d (first-order Gauss-Markov, d_k = rho d_k-1 + w). With shares s_w + 2 s_n + s_d = 1
    the residual correlations are r_1 = rho s_d - s_n and r_L = s_d rho^L beyond, so s_d and rho are the
    least-squares fit of r_L over DRIFT_LAGS (rho on a grid) and s_n = rho s_d - r_1. A fit within two
    standard errors of zero at lag 2 is no evidence: the drift keeps MIN_SHARE.

    found: whether another graph on the same edges found a persistent part; this graph's residuals
    then fit its share and rho but do not decide again (graph/sequence.solve_sequence's drift_found)."""
    f = pose_factors
    r, _, _ = residuals.pose_between(states.R[f.i], states.p[f.i], states.R[f.j], states.p[f.j], f.T, False)
    idx = np.asarray(f.i)
    w = _whitened(r, info, slice(3, 6))
    lags = (1,) + DRIFT_LAGS
    if idx.size < 20:
        return MIN_SHARE, 0.0, MIN_SHARE, np.full(len(lags), np.nan)
    acf, n_pairs = _lag_correlations(w, idx, lags)
    # Counted per pair of edges, not per axis as the scan split does: a persistent error moves an
    # edge's axes together (on wheeled_open along-track and lateral both correlate at +0.8), and
    # counted per axis the bound let AR(1) fits at rho 0.99 through on correlations that alternate
    # with the lag (wheeled_turns +0.03 +0.12 +0.03 +0.12: full 0.315 -> 0.445 m; docs/math.md).
    se = 1.0 / np.sqrt(max(n_pairs, 1))
    L = np.array(DRIFT_LAGS, float)
    best = (np.inf, MIN_SHARE, 0.0)
    for rho in np.linspace(0.0, 0.99, 100) if found is not False else []:
        g = rho ** L
        s_d = float(max(acf[1:] @ g / max(g @ g, 1e-300), 0.0))
        err = float(((acf[1:] - s_d * g) ** 2).sum())
        if err < best[0]:
            best = (err, s_d, rho)
    _, s_d, rho = best
    # the evidence bound, unless another graph of these edges has decided
    if rho <= 0.0 or s_d <= MIN_SHARE or (found is None and s_d * rho ** 2 <= 2.0 * se):
        s_d, rho = MIN_SHARE, 0.0
    s_n = rho * s_d - acf[0]
    s_n = float(np.clip(s_n, MIN_SHARE, 0.5 - 2.0 * se)) if s_n > 2.0 * se else MIN_SHARE
    s_d = float(min(s_d, 1.0 - 2.0 * s_n - MIN_SHARE))
    return s_d, float(rho), s_n, acf
