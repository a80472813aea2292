"""Normal-equation assembly and solves against a dense reference built from the same Jacobians."""

import numpy as np
import pytest

from kiss_imu.graph.linear import NormalEquations

D = 15  # the bias-aware node tangent; the block size is the graph's (NormalEquations(n, D))


def _random_factors(rng, n, pairs, d):
    i, j = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    return i, j, rng.normal(size=(len(pairs), d)), rng.normal(size=(len(pairs), d, D)), rng.normal(size=(len(pairs), d, D))


def _dense(n, groups, unary):
    """H = sum J^T J and g = sum J^T r over factors, with J the factor's full (d, 9n) row block."""
    H, g = np.zeros((n * D, n * D)), np.zeros(n * D)
    for i, j, r, Ji, Jj in groups:
        for e in range(len(i)):
            J = np.zeros((r.shape[1], n * D))
            J[:, D * i[e]:D * i[e] + D] += Ji[e]
            J[:, D * j[e]:D * j[e] + D] += Jj[e]
            H += J.T @ J
            g += J.T @ r[e]
    for k, r, J1 in unary:
        J = np.zeros((r.shape[1], n * D))
        J[:, D * k:D * k + D] = J1[0]
        H += J.T @ J
        g += J.T @ r[0]
    return H, g


@pytest.mark.parametrize("shape", ["chain", "chain_backward", "loop"])
def test_assembly_solve_and_model_decrease_match_dense(shape):
    rng = np.random.default_rng({"chain": 1, "chain_backward": 2, "loop": 3}[shape])
    n = 7
    fwd = [(k, k + 1) for k in range(n - 1)]
    second = {"chain": fwd, "chain_backward": [(k + 1, k) for k in range(n - 1)],
              "loop": fwd[:3] + [(0, 4), (6, 2)] + fwd[3:]}[shape]
    groups = [_random_factors(rng, n, fwd, 6), _random_factors(rng, n, second, 9)]
    unary = [(0, rng.normal(size=(1, 9)), rng.normal(size=(1, 9, D)))]
    ne = NormalEquations(n, D)
    for i, j, r, Ji, Jj in groups:
        ne.add(i, j, r, Ji, Jj)
    ne.add(np.array([0]), None, unary[0][1], unary[0][2])
    # A factor touching some tangent columns only (ICP: the pose; the bias walk: the biases), given
    # as its nonzero columns, must assemble as its zero-padded full Jacobians do.
    i, j, r, Ji, Jj = _random_factors(rng, n, second, 6)
    Ji[:, :, :9], Jj[:, :, :9] = 0.0, 0.0
    Jj[:, :, 12:] = 0.0
    ne.add(i, j, r, Ji[:, :, 9:], Jj[:, :, 9:12], slice(9, 15), slice(9, 12))
    groups.append((i, j, r, Ji, Jj))
    H, g = _dense(n, groups, unary)
    lam = 1e-3
    A = H + lam * np.diag(np.diag(H))
    dx_ref = np.linalg.solve(A, -g)
    dx = ne.solve(lam)
    assert (not ne.off_i) == (shape != "loop")  # the banded path unless an edge leaves the band
    np.testing.assert_allclose(dx.reshape(-1), dx_ref, rtol=1e-9, atol=1e-12)
    step = rng.normal(size=(n, D))
    s = step.reshape(-1)
    np.testing.assert_allclose(ne.model_decrease(step), -(g @ s) - 0.5 * s @ H @ s, rtol=1e-12)


def _entrywise_band_order(chain, D):
    """The band order by its definition: every nonzero entry's distance under every group order."""
    import itertools
    a, b = np.nonzero(np.any(chain != 0, axis=0))
    G = D // 3
    perms = np.array(list(itertools.permutations(range(G))))
    pos = np.argsort(perms, axis=1)[:, np.arange(D) // 3] * 3 + np.arange(D) % 3
    reach = (pos[:, b] - pos[:, a]).max(axis=1)
    best = int(np.argmin(reach))
    order = (perms[best][:, None] * 3 + np.arange(3)[None, :]).ravel()
    return order, max(D - 1, D + int(reach[best]))


def test_band_order_of_a_drift_chain_matches_its_definition_and_the_dense_solve():
    """24 columns (scan errors and drift states): eight groups, 40320 orders, scored per pair of groups;
    the same order and bandwidth as scoring every entry, and the banded solve matches dense."""
    from kiss_imu.graph.linear import _band_order

    D, n = 24, 7
    rng = np.random.default_rng(9)
    i, j = np.arange(n - 1), np.arange(1, n)
    # ICP on poses, scan errors and (at j) the drift; IMU; bias walk; the drift's Gauss-Markov factor
    factors = [(np.r_[0:6, 15:21], np.r_[0:6, 15:24], 6), (np.arange(15), np.arange(9), 9),
               (np.arange(9, 15), np.arange(9, 15), 6), (np.arange(21, 24), np.arange(21, 24), 3)]
    ne = NormalEquations(n, D)
    H, g = np.zeros((n * D, n * D)), np.zeros(n * D)
    for ci, cj, d in factors:
        r = rng.normal(size=(n - 1, d))
        Fi, Fj = np.zeros((n - 1, d, D)), np.zeros((n - 1, d, D))
        Fi[:, :, ci], Fj[:, :, cj] = rng.normal(size=(n - 1, d, ci.size)), rng.normal(size=(n - 1, d, cj.size))
        for e in range(n - 1):
            J = np.zeros((d, n * D))
            J[:, D * i[e]:D * i[e] + D] += Fi[e]
            J[:, D * j[e]:D * j[e] + D] += Fj[e]
            H += J.T @ J
            g += J.T @ r[e]
        ne.add(i, j, r, Fi, Fj)
    J0 = rng.normal(size=(1, D, D))
    ne.add(np.array([0]), None, np.zeros((1, D)), J0)
    H[:D, :D] += J0[0].T @ J0[0]
    order, U = _band_order(ne.chain, D)
    ref_order, ref_U = _entrywise_band_order(ne.chain, D)
    assert U == ref_U and list(order) == list(ref_order) and U < 2 * D - 1
    lam = 1e-4
    np.testing.assert_allclose(ne.solve(lam).reshape(-1), np.linalg.solve(H + lam * np.diag(np.diag(H)), -g),
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("scan", [False, True])
def test_banded_solve_orders_columns_for_the_narrowest_band(scan):
    """Factors with the pose graph's own column patterns: ICP on the poses (and scan errors), IMU from
    node i's navigation state and biases to node j's navigation state, the bias walk on the biases.
    With a full IMU information every navigation column of node i reaches every one of node j, so a
    bias-aware chain keeps the tangent's order and half-bandwidth D + 8 = 23 (not 2 D - 1 = 29); with
    scan errors [v, R, p, n, b_g, b_a] gives 32 instead of 41. Either way the solve matches dense."""
    from kiss_imu.graph.linear import _band_order

    Dg = 21 if scan else 15
    rng = np.random.default_rng(4 + scan)
    n = 9
    i, j = np.arange(n - 1), np.arange(1, n)
    nav, bias = np.arange(9), np.arange(9, 15)
    icp_cols = np.r_[0:6, 15:21] if scan else np.arange(6)
    factors = [(icp_cols, icp_cols, 6), (np.arange(15), nav, 9), (bias, bias, 6)]  # (columns at i, at j, rows)
    ne = NormalEquations(n, Dg)
    H, g = np.zeros((n * Dg, n * Dg)), np.zeros(n * Dg)
    for ci, cj, d in factors:
        r, Ji, Jj = rng.normal(size=(n - 1, d)), rng.normal(size=(n - 1, d, ci.size)), rng.normal(size=(n - 1, d, cj.size))
        for e in range(n - 1):
            J = np.zeros((d, n * Dg))
            J[:, Dg * i[e] + ci] += Ji[e]
            J[:, Dg * j[e] + cj] += Jj[e]
            H += J.T @ J
            g += J.T @ r[e]
        if scan and ci is icp_cols:  # columns that are not one slice: add them as their zero-padded full rows
            Fi, Fj = np.zeros((n - 1, d, Dg)), np.zeros((n - 1, d, Dg))
            Fi[:, :, ci], Fj[:, :, cj] = Ji, Jj
            ne.add(i, j, r, Fi, Fj)
        else:
            ne.add(i, j, r, Ji, Jj, slice(ci[0], ci[-1] + 1), slice(cj[0], cj[-1] + 1))
    J0 = rng.normal(size=(1, Dg, Dg))
    ne.add(np.array([0]), None, np.zeros((1, Dg)), J0)
    H[:Dg, :Dg] += J0[0].T @ J0[0]
    order, U = _band_order(ne.chain, Dg)
    if scan:
        assert U == 32 and list(order) == [6, 7, 8, 0, 1, 2, 3, 4, 5, 15, 16, 17, 18, 19, 20, 9, 10, 11, 12, 13, 14]
    else:
        assert U == 23 and list(order) == list(range(15))
    assert _band_order(np.ones((1, Dg, Dg)), Dg)[1] == 2 * Dg - 1  # every column reaching every one: no gain
    ref_order, ref_U = _entrywise_band_order(ne.chain, Dg)  # scored per group pair = scored per entry
    assert U == ref_U and list(order) == list(ref_order)
    lam = 1e-4
    np.testing.assert_allclose(ne.solve(lam).reshape(-1), np.linalg.solve(H + lam * np.diag(np.diag(H)), -g),
                               rtol=1e-9, atol=1e-12)
