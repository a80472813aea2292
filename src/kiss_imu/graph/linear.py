"""Normal equations of the pose graph: assembly and solution in time linear in nodes.

A chain (factors between consecutive nodes only) gives a block-tridiagonal Hessian of
D x D blocks (D = 9, or 15 with bias states), a symmetric band matrix with half-bandwidth
at most 2D - 1. Each node's columns are first reordered in their groups of three so that the
chain blocks' nonzero entries stay nearest the diagonal (``_band_order``: 23 instead of 29 with
bias states, 32 instead of 41 with scan errors); LAPACK's banded Cholesky
(``scipy.linalg.solveh_banded``) then solves it in O(N U^2). Graphs with other edges fall back
to a sparse LU (``scipy.sparse.linalg.splu``).
"""

from __future__ import annotations

import contextlib
import itertools

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from kiss_imu.errors import InputError

_CONTROLLER = None
_LIMITED = 0  # depth of nested one_blas_thread blocks


@contextlib.contextmanager
def one_blas_thread():
    """OpenBLAS's threaded banded Cholesky (pbsv) is thousands of times slower than its
    single-threaded one on small bands (measured here: 0.78 s vs 0.06 ms for 261 rows),
    so the solve always runs on one BLAS thread. Setting the limit costs ~2 ms, so the solver
    holds it for a whole solve (lm.py) and the nested blocks inside are free."""
    global _CONTROLLER, _LIMITED
    if _LIMITED:
        yield
        return
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController
        _CONTROLLER = ThreadpoolController()
    with _CONTROLLER.limit(limits=1, user_api="blas"):
        _LIMITED += 1
        try:
            yield
        finally:
            _LIMITED -= 1

__all__ = ["NormalEquations", "SingularSystem", "one_blas_thread"]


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


_ORDER_CACHE: dict = {}


def _band_order(chain: np.ndarray, D: int):
    """(order, U): the order of a node's D columns that gives the block-tridiagonal matrix the
    narrowest band, and that half-bandwidth U. A chain block's entry (a, b) lies D + pos(b) - pos(a)
    above the diagonal (a diagonal block reaches D - 1), and only entries nonzero somewhere count.
    The columns move in their groups of three (rotation, position, velocity, the two biases, the
    scan error's two halves). A bias-aware chain needs 23 in any order (a full IMU information ties
    every navigation column of node i to every one of node j), a chain with scan errors 32 in the
    order [v, R, p, n, b_g, b_a] instead of 41 in the tangent's; the banded Cholesky costs U^2.
    Ties keep the earlier order, the tangent's own first."""
    nz = np.any(chain != 0, axis=0) if chain.size else np.zeros((D, D), bool)
    key = (D, nz.tobytes())
    if key not in _ORDER_CACHE:
        a, b = np.nonzero(nz)
        G = D // 3 if D % 3 == 0 else 1
        size = D // G
        perms = np.array(list(itertools.permutations(range(G))), dtype=np.int64)  # (P, G); 40320 for G = 8
        # rank[p, group]: where the group lands under group order p. Entry (a, b) then lies
        # size (rank[gb] - rank[ga]) + (b % size - a % size) from the diagonal band's edge, so per pair of
        # groups only the largest in-group offset counts (a handful of pairs instead of every entry).
        rank = np.argsort(perms, axis=1)
        if a.size:
            ga, gb, off = a // size, b // size, b % size - a % size
            M = np.full((G, G), np.iinfo(np.int64).min)
            np.maximum.at(M, (ga, gb), off)
            pa, pb = np.nonzero(M > np.iinfo(np.int64).min)
            reach = (size * (rank[:, pb] - rank[:, pa]) + M[pa, pb]).max(axis=1)
        else:
            reach = np.full(len(perms), -D)
        best = int(np.argmin(reach))
        order = (perms[best][:, None] * size + np.arange(size)[None, :]).ravel()
        if len(_ORDER_CACHE) > 16:
            _ORDER_CACHE.clear()
        _ORDER_CACHE[key] = (order, max(D - 1, D + int(reach[best])))
    return _ORDER_CACHE[key]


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
        dvals = np.einsum("nkk->nk", self.diag)
        floor = 1e-12 * max(float(dvals.max()), 1e-300)
        damping = lam * np.maximum(dvals, floor)
        if not self.off_i:
            order, U = _band_order(self.chain, D)
            dx = np.empty((self.n, D))
            dx[:, order] = self._solve_banded(damping, order, U, -self.grad[:, order].reshape(-1)).reshape(self.n, D)
            return dx
        diag = self.diag.copy()
        diag[:, np.arange(D), np.arange(D)] += damping
        i, j, H = self._offdiag()
        return self._solve_sparse(diag, i, j, H, -self.grad.reshape(-1)).reshape(self.n, D)

    def _solve_banded(self, damping, order, U, rhs):
        # LAPACK's lower band storage ab[r - c, c] = A[r, c], written as its transpose abT[c, r - c]
        # (C order, so abT.T is the Fortran array LAPACK wants). With the node's columns in `order`,
        # column c = k D + b holds diagonal block k's row order[b] at columns order[b:], then chain block
        # k's row order[b] (H_{k+1,k} = chain_k^T) at columns order[:m]; entries past the band U are zero
        # (_band_order). Lower storage factors ~10 % faster than upper.
        D, n = self.D, self.n
        same = bool(np.array_equal(order, np.arange(D)))  # slices, not gathers
        abT = np.zeros((n, D, U + 1))
        for b in range(D):
            row = order[b]
            m = min(D, U + 1 - (D - b))
            abT[:, b, :D - b] = self.diag[:, row, b:] if same else self.diag[:, row][:, order[b:]]
            if n > 1:
                abT[:-1, b, D - b:D - b + m] = self.chain[:, row, :m] if same else self.chain[:, row][:, order[:m]]
        abT[:, :, 0] += damping[:, order]
        ab = abT.reshape(n * D, U + 1).T
        try:
            with one_blas_thread():
                return scipy.linalg.solveh_banded(ab, rhs, lower=True, check_finite=False, overwrite_ab=True,
                                                  overwrite_b=True)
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
