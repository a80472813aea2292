"""Normal equations of the pose graph: assembly and solution in time linear in nodes.

A chain (factors between consecutive nodes only) gives a block-tridiagonal Hessian of
9x9 blocks, i.e. a symmetric band matrix with half-bandwidth 17: LAPACK's banded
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

D = 9          # node tangent dimension
U = 2 * D - 1  # half-bandwidth of a block-tridiagonal matrix

_A, _B = np.triu_indices(D)              # upper triangle of a diagonal block
_OA, _OB = np.divmod(np.arange(D * D), D)  # every entry of an off-diagonal block


def _scatter_add(target: np.ndarray, idx: np.ndarray, vals: np.ndarray) -> None:
    """target[idx] += vals with repeated indices summed (bincount: ~10x faster than np.add.at)."""
    idx = np.asarray(idx)
    if idx.size < 2 or np.all(idx[1:] > idx[:-1]):  # unique (a chain): plain fancy-index add
        target[idx] += vals
        return
    width = int(np.prod(target.shape[1:]))
    flat = (np.asarray(idx)[:, None] * width + np.arange(width)[None, :]).ravel()
    target += np.bincount(flat, weights=vals.reshape(-1), minlength=target.size).reshape(target.shape)


class NormalEquations:
    """H dx = -g accumulated from whitened factor Jacobians."""

    def __init__(self, n_nodes: int):
        self.n = n_nodes
        self.diag = np.zeros((n_nodes, D, D))
        self.grad = np.zeros((n_nodes, D))
        self.off_i: list[np.ndarray] = []
        self.off_j: list[np.ndarray] = []
        self.off_H: list[np.ndarray] = []

    def add(self, i, j, r, Ji, Jj=None) -> None:
        """Add factors with whitened residuals r (E,d) and Jacobians (E,d,9); Jj None for unary."""
        _scatter_add(self.diag, i, np.swapaxes(Ji, 1, 2) @ Ji)
        _scatter_add(self.grad, i, np.einsum("edk,ed->ek", Ji, r))
        if Jj is None:
            return
        _scatter_add(self.diag, j, np.swapaxes(Jj, 1, 2) @ Jj)
        _scatter_add(self.grad, j, np.einsum("edk,ed->ek", Jj, r))
        self.off_i.append(np.asarray(i))
        self.off_j.append(np.asarray(j))
        self.off_H.append(np.swapaxes(Ji, 1, 2) @ Jj)  # block (i, j)
        self._off_cache = None

    def _offdiag(self):
        if getattr(self, "_off_cache", None) is not None:
            return self._off_cache
        self._off_cache = self._build_offdiag()
        return self._off_cache

    def _build_offdiag(self):
        if not self.off_i:
            return np.zeros(0, int), np.zeros(0, int), np.zeros((0, D, D))
        i, j, H = np.concatenate(self.off_i), np.concatenate(self.off_j), np.concatenate(self.off_H)
        swap = i > j  # store upper blocks only: H_ji = H_ij^T
        H = np.where(swap[:, None, None], np.swapaxes(H, 1, 2), H)
        return np.minimum(i, j), np.maximum(i, j), H

    def model_decrease(self, dx: np.ndarray) -> float:
        """Decrease of the quadratic model, -(g.dx + dx.H.dx / 2), for a step dx (N,9)."""
        Hdx = np.einsum("nab,nb->na", self.diag, dx)
        i, j, H = self._offdiag()
        if i.size:
            _scatter_add(Hdx, i, np.einsum("eab,eb->ea", H, dx[j]))
            _scatter_add(Hdx, j, np.einsum("eba,eb->ea", H, dx[i]))
        return float(-(self.grad * dx).sum() - 0.5 * (dx * Hdx).sum())

    def solve(self, lam: float) -> np.ndarray:
        """Solve (H + lam diag(H)) dx = -g; returns dx (N,9)."""
        i, j, H = self._offdiag()
        diag = self.diag.copy()
        dvals = np.einsum("nkk->nk", diag)
        floor = 1e-12 * max(float(dvals.max()), 1e-300)
        diag[:, np.arange(D), np.arange(D)] += lam * np.maximum(dvals, floor)
        rhs = -self.grad.reshape(-1)
        if np.all(j - i == 1):
            return self._solve_banded(diag, i, H, rhs).reshape(self.n, D)
        return self._solve_sparse(diag, i, j, H, rhs).reshape(self.n, D)

    def _solve_banded(self, diag, i, H, rhs):
        n = self.n * D
        ab = np.zeros((U + 1, n))
        k = np.arange(self.n)
        ab[U + _A - _B, (D * k[:, None] + _B[None, :])] = diag[:, _A, _B]
        if i.size:
            off = np.zeros((self.n, D, D))
            _scatter_add(off, i, H)
            kk = np.arange(self.n - 1)
            ab[(U + _OA - D - _OB)[None, :].repeat(kk.size, 0),
               D * (kk[:, None] + 1) + _OB[None, :]] = off[kk][:, _OA, _OB]
        try:
            with _one_blas_thread():
                return scipy.linalg.solveh_banded(ab, rhs, lower=False, check_finite=False)
        except np.linalg.LinAlgError:
            raise SingularSystem("pose graph: the normal equations are singular; the graph leaves some "
                                 "degrees of freedom free (is there a prior on the first node and a "
                                 "factor to every node?)") from None

    def _solve_sparse(self, diag, i, j, H, rhs):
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
