"""Variance-component estimation (Helmert; Foerstner 1979) for a solved chain graph.

A factor group g (all ICP factors, all IMU factors) whose information is Omega_g / s_g has,
at the optimum, E[sum_f r_f^T Omega_f r_f] = s_g * (redundancy of g), with the redundancy
sum_f (d_f - tr(J_f H^-1 J_f^T)) from each factor's whitened Jacobian J_f and the inverse
of the Gauss-Newton Hessian H. So s_g = chi2_g / redundancy_g estimates by how much a
model's information is too high (s > 1) or too low (s < 1) on this recording, from its
own residuals: no ground truth, no constant tuned on other data.

The blocks of H^-1 that the factors of a chain need (diagonal and first off-diagonal)
come from a block-tridiagonal selected inversion in O(N D^3):
    forward  S_0 = A_0,  S_k = A_k - B_{k-1}^T S_{k-1}^-1 B_{k-1}
    backward C_{N-1} = S_{N-1}^-1,  G_k = S_k^-1 B_k,  C_{k,k+1} = -G_k C_{k+1},
             C_k = S_k^-1 + G_k C_{k+1} G_k^T
(A_k diagonal blocks, B_k = H_{k,k+1}, C = H^-1).
"""

from __future__ import annotations

import numpy as np

__all__ = ["chain_covariances", "group_statistics", "icp_groups", "scale_vector", "ROTATION_GROUPS"]

ROTATION_GROUPS = ("tilt_yaw", "one")


def icp_groups(rotation_groups: str, R0: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """[(name, residual rows)] of the ICP variance groups, rows of [rot(3), trans(3)] (IMU frame).

    'one': rotation and translation. 'tilt_yaw': rotation about the IMU axis closest to the vertical
    at the first node (R0, IMU to world) is a group of its own ('yaw'), the other two axes another
    ('tilt'). They err for different reasons: a sparse LiDAR's rings lock roll and pitch to the
    ground (errors far above the registration's claim, correlated over many scans), while yaw comes
    from the scene's vertical structure; one shared scale would hand yaw the tilt's error and leave
    the gyro's bias unchecked about the one axis that gravity does not observe (docs/math.md)."""
    trans = ("trans", np.arange(3, 6))
    if rotation_groups == "one":
        return [("rot", np.arange(3)), trans]
    if rotation_groups != "tilt_yaw":
        raise ValueError(f"rotation_groups = {rotation_groups!r}: expected one of {ROTATION_GROUPS}")
    k = int(np.argmax(np.abs(np.asarray(R0)[2, :])))  # the world vertical in IMU coordinates: R0's third row
    return [("tilt", np.setdiff1d(np.arange(3), [k])), ("yaw", np.array([k])), trans]


def scale_vector(scales: dict[str, float], prefix: str, groups) -> np.ndarray:
    """(6,) per-row variance factors from {prefix_group: factor} over the groups' rows."""
    v = np.ones(6)
    for name, rows in groups:
        v[rows] = scales[f"{prefix}_{name}"]
    return v


def chain_covariances(diag: np.ndarray, upper: np.ndarray):
    """Diagonal (N,D,D) and upper off-diagonal (N-1,D,D) blocks of the inverse of a
    block-tridiagonal SPD matrix given by its diagonal and upper blocks."""
    n, D = diag.shape[0], diag.shape[1]
    S_inv = np.empty_like(diag)
    S = diag[0]
    for k in range(n):
        if k:
            S = diag[k] - upper[k - 1].T @ S_inv[k - 1] @ upper[k - 1]
        S_inv[k] = np.linalg.inv(0.5 * (S + S.T))
    C = np.empty_like(diag)
    C_up = np.empty((max(n - 1, 0), D, D))
    C[n - 1] = S_inv[n - 1]
    for k in range(n - 2, -1, -1):
        G = S_inv[k] @ upper[k]
        C_up[k] = -G @ C[k + 1]
        C[k] = S_inv[k] + G @ C[k + 1] @ G.T
    return C, C_up


def group_statistics(terms, weights, diag, upper, blocks: dict | None = None) -> dict[str, tuple[float, float]]:
    """{group: (chi2, redundancy)} of linearised factor terms (name, i, j, r, Ji, Jj, ci, cj, L):
    raw residuals and Jacobians over the tangent columns ci, cj, the information's Cholesky factor
    L, IRLS weights per term; every binary factor must join consecutive nodes.

    blocks {name: [(group, rows)]} splits a factor type by residual rows (ICP rotation and
    translation, say): each group is then scored with the marginal information of its rows,
    M_b = ((Omega^-1)_bb)^-1: r_b^T M_b r_b against d_b - tr(M_b J_b C J_b^T). A group's residuals
    are distributed by their marginal, so that ratio reads 1 where the model is right; the diagonal
    block Omega_bb instead reads tr(Omega_bb (Omega^-1)_bb) / d_b > 1 wherever the information
    couples the blocks (registration informations: 3-7 % on most recordings, 24-50 % on the most
    coupled, docs/math.md)."""
    blocks = blocks or {}
    C, C_up = chain_covariances(diag, upper)
    out: dict[str, tuple[float, float]] = {}
    for (name, i, j, r, Ji, Jj, ci, cj, L), w in zip(terms, weights):
        info = L @ np.swapaxes(L, 1, 2)
        split = blocks.get(name)
        cov = np.linalg.inv(info) if split else None
        Cii = C[i][:, ci, ci]
        if Jj is not None:
            up = C_up[np.minimum(i, j)]
            Cij = np.where((i < j)[:, None, None], up, np.swapaxes(up, 1, 2))[:, ci, cj]
            Cjj = C[j][:, cj, cj]
        for group, rows in split or [(name, slice(None))]:
            # rows may be an index array: two fancy indices would pair up, hence [:, rows][:, :, rows]
            O = info if cov is None else np.linalg.inv(cov[:, rows][:, :, rows])
            rb, Jib = r[:, rows], Ji[:, rows]
            chi2 = float((w * np.einsum("ea,eab,eb->e", rb, O, rb)).sum())
            # tr(O J C J^T) with J C J^T = Ji C_ii Ji^T + Ji C_ij Jj^T + (.)^T + Jj C_jj Jj^T
            M = np.einsum("eab,ebc,edc->ead", Jib, Cii, Jib)
            if Jj is not None:
                Jjb = Jj[:, rows]
                cross = np.einsum("eab,ebc,edc->ead", Jib, Cij, Jjb)
                M = M + cross + np.swapaxes(cross, 1, 2) + np.einsum("eab,ebc,edc->ead", Jjb, Cjj, Jjb)
            lev = w * np.einsum("eab,eba->e", O, M)
            red = float((rb.shape[1] - lev).sum())
            c0, r0 = out.get(group, (0.0, 0.0))
            out[group] = (c0 + chi2, r0 + red)
    return out
