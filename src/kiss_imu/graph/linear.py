"""Normal equations of the pose graph: assembly and solution in time linear in nodes.

A chain (factors between consecutive nodes only) gives a block-tridiagonal Hessian of
D x D blocks (D = 9, or 15 with bias states), a symmetric band matrix with half-bandwidth
2D - 1: LAPACK's banded
Cholesky (``scipy.linalg.solveh_banded``) solves it in O(N). Graphs with other edges
fall back to a sparse LU (``scipy.sparse.linalg.splu``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from kiss_imu.errors import InputError

_CONTROLLER = None


def _one_blas_thread():
    """OpenBLAS's threaded banded Cholesky (pbsv) is thousands of times slower than its
    single-threaded one on small bands (measured here: 0.78 s vs 0.06 ms for 261 rows),
    so the solve always runs on one BLAS thread."""
    global _CONTROLLER
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")

__all__ = ["NormalEquations", "SingularSystem"]


class SingularSystem(InputError):
    """The (damped) normal equations are numerically singular."""


def _scatter_add(target: np.ndarray, idx: np.ndarray, vals: np.ndarray) -> None:
    """target[idx] += vals with repeated indices summed (bincount: ~10x faster than np.add.at)."""
    idx = np.asarray(idx)
    if idx.size and idx[-1] - idx[0] == idx.size - 1 and np.all(np.diff(idx) == 1):
        target[idx[0]:idx[-1] + 1] += vals  # consecutive nodes (a chain): a slice, no gather
        return
    if idx.size < 2 or np.all(idx[1:] > idx[:-1]):  # unique: plain fancy-index add
        target[idx] += vals
        return
    width = int(np.prod(target.shape[1:]))
    flat = (np.asarray(idx)[:, None] * width + np.arange(width)[None, :]).ravel()
    target += np.bincount(flat, weights=vals.reshape(-1), minlength=target.size).reshape(target.shape)


_BAND_CACHE: dict = {}


def _band_indices(n: int, D: int):
    """Flat indices into abT (n D, 2 D) of the diagonal blocks' upper triangles (entries (a, b),
    a <= b, in that order per node) and of the chain blocks (all D x D entries, row-major)."""
    key = (n, D)
    if key not in _BAND_CACHE:
        U = 2 * D - 1
        a, b = np.triu_indices(D)
        k = np.arange(n)[:, None]
        col = k * D + b[None, :]
        d_idx = (col * (U + 1) + (U + a - b)[None, :]).ravel()
        aa, bb = np.meshgrid(np.arange(D), np.arange(D), indexing="ij")
        kc = np.arange(max(n - 1, 0))[:, None]
        colc = (kc + 1) * D + bb.ravel()[None, :]
        c_idx = (colc * (U + 1) + (U + aa.ravel() - bb.ravel() - D)[None, :]).ravel()
        if len(_BAND_CACHE) > 8:
            _BAND_CACHE.clear()
        _BAND_CACHE[key] = (d_idx, c_idx, a, b)
    return _BAND_CACHE[key]


class NormalEquations:
    """H dx = -g accumulated from whitened factor Jacobians.

    Off-diagonal blocks between consecutive nodes (every factor of a chain) accumulate in
    one (N-1,9,9) array, so several factor types on the same edges add up in place; other
    node pairs are kept as lists and make the system general sparse.
    """

    def __init__(self, n_nodes: int, dim: int = 9):
        self.n, self.D = n_nodes, dim
        D = dim
        self.diag = np.zeros((n_nodes, D, D))
        self.grad = np.zeros((n_nodes, D))
        self.chain = np.zeros((max(n_nodes - 1, 0), D, D))  # block (k, k+1)
        self.off_i: list[np.ndarray] = []
        self.off_j: list[np.ndarray] = []
        self.off_H: list[np.ndarray] = []

    def add(self, i, j, r, Ji, Jj=None, ci: slice = slice(None), cj: slice = slice(None)) -> None:
        """Add factors with whitened residuals r (E,d) and Jacobians Ji (E,d,|ci|), Jj (E,d,|cj|) over
        the node tangent columns ci, cj (a factor touches only some: ICP the pose, the bias walk the
        biases; skipping the zero columns saves most of the assembly); Jj None for unary factors."""
        i = np.asarray(i)
        _scatter_add(self.diag[:, ci, ci], i, np.swapaxes(Ji, 1, 2) @ Ji)
        _scatter_add(self.grad[:, ci], i, np.einsum("edk,ed->ek", Ji, r))
        if Jj is None:
            return
        j = np.asarray(j)
        _scatter_add(self.diag[:, cj, cj], j, np.swapaxes(Jj, 1, 2) @ Jj)
        _scatter_add(self.grad[:, cj], j, np.einsum("edk,ed->ek", Jj, r))
        Hij = np.swapaxes(Ji, 1, 2) @ Jj  # block (i, j), rows ci, columns cj
        fwd, bwd = j - i == 1, i - j == 1
        if fwd.all():
            _scatter_add(self.chain[:, ci, cj], i, Hij)
            return
        if fwd.any():
            _scatter_add(self.chain[:, ci, cj], i[fwd], Hij[fwd])
        if bwd.any():  # block (j, j+1) is H_ij^T
            _scatter_add(self.chain[:, cj, ci], j[bwd], np.swapaxes(Hij[bwd], 1, 2))
        rest = ~(fwd | bwd)
        if rest.any():
            full = np.zeros((int(rest.sum()), self.D, self.D))
            full[:, ci, cj] = Hij[rest]
            i, j, Hij = i[rest], j[rest], full
            swap = i > j  # store upper blocks only: H_ji = H_ij^T
            self.off_i.append(np.minimum(i, j))
            self.off_j.append(np.maximum(i, j))
            self.off_H.append(np.where(swap[:, None, None], np.swapaxes(Hij, 1, 2), Hij))

    def _offdiag(self):
        """All upper off-diagonal blocks as (i, j, H_ij), chain blocks first."""
        k = np.arange(self.n - 1)
        return (np.concatenate([k, *self.off_i]), np.concatenate([k + 1, *self.off_j]),
                np.concatenate([self.chain, *self.off_H]))

    def model_decrease(self, dx: np.ndarray) -> float:
        """Decrease of the quadratic model, -(g.dx + dx.H.dx / 2), for a step dx (N,D)."""
        Hdx = np.einsum("nab,nb->na", self.diag, dx)
        Hdx[:-1] += np.einsum("eab,eb->ea", self.chain, dx[1:])
        Hdx[1:] += np.einsum("eba,eb->ea", self.chain, dx[:-1])
        for i, j, H in zip(self.off_i, self.off_j, self.off_H):
            _scatter_add(Hdx, i, np.einsum("eab,eb->ea", H, dx[j]))
            _scatter_add(Hdx, j, np.einsum("eba,eb->ea", H, dx[i]))
        return float(-(self.grad * dx).sum() - 0.5 * (dx * Hdx).sum())

    def solve(self, lam: float) -> np.ndarray:
        """Solve (H + lam diag(H)) dx = -g; returns dx (N,D)."""
        D = self.D
        diag = self.diag.copy()
        dvals = np.einsum("nkk->nk", diag)
        floor = 1e-12 * max(float(dvals.max()), 1e-300)
        diag[:, np.arange(D), np.arange(D)] += lam * np.maximum(dvals, floor)
        rhs = -self.grad.reshape(-1)
        if not self.off_i:
            return self._solve_banded(diag, rhs).reshape(self.n, D)
        i, j, H = self._offdiag()
        return self._solve_sparse(diag, i, j, H, rhs).reshape(self.n, D)

    def _solve_banded(self, diag, rhs):
        # LAPACK's upper band storage ab[U + r - c, c] = A[r, c], written as its transpose
        # abT[c, U + r - c] (C order, so abT.T is the Fortran array LAPACK wants) with two
        # scatters through index arrays cached per (n, D).
        D, n = self.D, self.n
        U = 2 * D - 1  # half-bandwidth of a block-tridiagonal matrix
        d_idx, c_idx, a, b = _band_indices(n, D)
        abT = np.zeros((n * D, U + 1))
        abT.ravel()[d_idx] = diag[:, a, b].ravel()
        abT.ravel()[c_idx] = self.chain.ravel()
        ab = abT.T
        try:
            with _one_blas_thread():
                return scipy.linalg.solveh_banded(ab, rhs, lower=False, check_finite=False)
        except np.linalg.LinAlgError:
            raise SingularSystem("pose graph: the normal equations are singular; the graph leaves some "
                                 "degrees of freedom free (is there a prior on the first node and a "
                                 "factor to every node?)") from None

    def _solve_sparse(self, diag, i, j, H, rhs):
        D = self.D
        n = self.n * D
        ar = np.arange(D)
        rows = [(D * np.arange(self.n)[:, None, None] + ar[None, :, None]).repeat(D, 2)]
        cols = [(D * np.arange(self.n)[:, None, None] + ar[None, None, :]).repeat(D, 1)]
        vals = [diag]
        if i.size:
            ri = (D * i[:, None, None] + ar[None, :, None]).repeat(D, 2)
            cj = (D * j[:, None, None] + ar[None, None, :]).repeat(D, 1)
            rows += [ri, cj]
            cols += [cj, ri]
            vals += [H, H]
        A = scipy.sparse.csc_matrix((np.concatenate([v.ravel() for v in vals]),
                                     (np.concatenate([r.ravel() for r in rows]),
                                      np.concatenate([c.ravel() for c in cols]))), shape=(n, n))
        try:
            return scipy.sparse.linalg.splu(A).solve(rhs)
        except RuntimeError:
            raise SingularSystem("pose graph: the normal equations are singular (free degrees of freedom)") from None
