"""Scan errors: the part of an ICP edge's error that belongs to a scan, not to the edge.

KISS-ICP registers each scan against a local map. A scan registered a little off (its gait, its
deskewing, the map's coverage of it) errs once, at P_j = T_j Exp(n_j), and both edges it takes
part in carry that error with opposite signs: Z_ij = P_i^-1 P_j. Chained, these errors cancel
(the odometry drifts only by what each edge adds on its own), while a graph that takes each edge
as independent believes the chain drifts by all of it and lets the IMU carry the long spans
(docs/math.md, 'Scan errors'). With scan errors as states each node has a zero-mean factor on
its n_j, and each ICP factor reads its error as n_j - Ad(Z^-1) n_i plus its own (graph/residuals.py).

How the variance splits between scans and edges is a property of the recording, read from the
correlations of consecutive residuals. Independent edges do not correlate. A scan error enters one
edge with + and the next with -, so the edges' errors telescope along the chain: their correlations
over all lags add up to -1/2 of the scans' share s' of the edge variance, and the chain drifts only by
the edges' own part, s_w = 1 - s'. KISS-ICP's scan errors are not white: the scans of a gait cycle
err alike for a few scans, which spreads the -1/2 over lags one to three (ground truth of the
quadrupeds: lag one -0.1 .. -0.5, lag two -0.1 .. -0.3), and a share read from lag one alone took
half of a telescoping error for a random walk. So the share is fitted over SCAN_LAGS to scan errors
that correlate from one scan to the next (first order, phi): r_L = -s' (1 - phi) phi^(L-1) / 2
(phi = 0: the lag-one rule, r_1 = -s'/2). The graph keeps white scan errors of share s_n = s'/2 and
edges of share s_w = 1 - 2 s_n: the same edge variance and the same drift over long spans, which is
what the graph asks of the chain. Without a lag-one correlation beyond two standard errors (a solved
graph's residuals correlate negatively over several lags by themselves, but not at lag one alone) or
with a fit within two of zero, the scans keep a negligible share. The pose graph's
variance-component estimation then refines both from there.

The rotation residuals of a graph also carry the gyro's own white noise (the graph's relative
rotation over one edge leans on the gyro), which pulls their correlations towards zero; the
translation residuals are ICP's alone (velocity is a state fitted to the edges). A scan registered off
errs in all six coordinates, so where both families correlate negatively the rotation's share is at
least the translation's (docs/math.md, 'Scan errors').
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kiss_imu.graph import residuals

__all__ = ["scan_error_information", "with_fallback", "split_edge_variance", "coloured_scan_fit", "Split",
           "scan_error_rms", "drift_information", "drift_split", "MIN_SHARE", "DRIFT_LAGS", "SCAN_LAGS"]

# Lags the persistent component is read from: lag one also carries the scan errors' -1/2.
DRIFT_LAGS = (2, 3, 4, 5)

# Lags the scans' share is fitted over: a gait cycle's scans err alike for a few scans (module docstring).
SCAN_LAGS = (1, 2, 3, 4, 5)
# Scan-to-scan correlations tried by the fit; 0 is the lag-one rule.
SCAN_PHI = np.linspace(0.0, 0.9, 91)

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


class Split(NamedTuple):
    """How one family's (rotation's, translation's) edge variance splits: scan share s_n, edge share
    s_w (s_w + 2 s_n = 1), the residuals' lag-one correlation and the fitted scan-to-scan correlation."""

    scan: float
    edge: float
    lag1: float
    phi: float


def coloured_scan_fit(acf: np.ndarray) -> tuple[float, float, float]:
    """(s', phi, |g|): least-squares fit of correlations acf at lags 1, 2, .. to scan errors of share s'
    of the edge variance correlating at phi from one scan to the next, r_L = -s' g_L with
    g_L = (1 - phi) phi^(L-1) / 2 (s' >= 0; module docstring). |g| scales the fit's standard error:
    se(s') = se(r) / |g|."""
    acf = np.asarray(acf, np.float64)
    L = np.arange(1, acf.size + 1, dtype=np.float64)
    best = (np.inf, 0.0, 0.0, 0.5)
    for phi in SCAN_PHI:
        g = (1.0 - phi) * phi ** (L - 1.0) / 2.0
        s = max(-float(acf @ g) / float(g @ g), 0.0)
        err = float(((acf + s * g) ** 2).sum())
        if err < best[0]:
            best = (err, s, float(phi), float(np.sqrt(g @ g)))
    return best[1], best[2], best[3]


def split_edge_variance(pose_factors, states, info: np.ndarray) -> dict[str, Split]:
    """{'rot' | 'trans': Split} of the edge variance, from the residuals of the independent-edge
    graph's solution `states` under `info` (its scaled information), over runs of consecutive edges
    that carry an ICP factor (module docstring)."""
    f = pose_factors
    r, _, _ = residuals.pose_between(states.R[f.i], states.p[f.i], states.R[f.j], states.p[f.j], f.T, False)
    idx = np.asarray(f.i)
    out = {}
    for name, rows in (("rot", slice(0, 3)), ("trans", slice(3, 6))):
        if np.flatnonzero(np.diff(idx) == 1).size < 10:  # too few to tell: the edges keep it all
            out[name] = Split(MIN_SHARE, 1.0, float("nan"), 0.0)
            continue
        w = _whitened(r, info, rows)
        acf, n_pairs = _lag_correlations(w, idx, SCAN_LAGS)
        s, phi, g_norm = coloured_scan_fit(acf)
        # Evidence of scan errors is a lag-one correlation beyond two standard errors (1 / sqrt(samples),
        # a pair's three axes counted apart) and a fit beyond two of its own (that over |g|): sampling
        # noise alone would give the scans a share and cost accuracy. Lag one decides because a solved
        # graph's residuals correlate negatively over several lags even where the edges err
        # independently (the solution follows the chain's slow part); a scan error shows at lag one.
        se_r = 1.0 / np.sqrt(max(n_pairs, 1) * w.shape[1])
        evident = -acf[0] > 2.0 * se_r and s > 2.0 * se_r / g_norm
        # At the other end the share is only kept below 1/2: the edges' own part of a telescoping
        # error is what the chain drifts by, and a bound of two standard errors there (4 / sqrt(samples)
        # of the edge variance) kept the graph taking the quadrupeds' chains for random walks far
        # larger than their errors over seconds (docs/math.md, 'Scan errors').
        share = float(np.clip(s / 2.0, MIN_SHARE, 0.5 - MIN_SHARE)) if evident else MIN_SHARE
        out[name] = Split(share, 1.0 - 2.0 * share, float(acf[0]), phi if share > MIN_SHARE else 0.0)
    rot, trans = out["rot"], out["trans"]
    if rot.lag1 < 0.0 and trans.lag1 < 0.0 and trans.scan > rot.scan:
        # one registration error in six coordinates; the gyro's noise dilutes the rotation's reading
        out["rot"] = rot._replace(scan=trans.scan, edge=trans.edge)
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
