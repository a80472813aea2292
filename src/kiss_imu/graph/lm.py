"""Levenberg-Marquardt on the manifold for the LiDAR-inertial pose graph (paper eq. 6).

Cost = 1/2 sum_f rho(|r_f|^2_Omega_f) over ICP between-pose factors, IMU factors, bias
random-walk factors, scan-error and drift factors and a prior; rho is a robust kernel on the ICP factors (Huber, Cauchy;
iteratively reweighted least squares; "none" for least squares) and the identity on the
others. Each iteration linearises every factor, builds the block-tridiagonal normal
equations (linear.py) and retracts the step (R Exp(d_phi), p + R d_p, v + d_v, b + d_b).
Bias-aware IMU factors whose bias estimate moved past a tolerance are integrated again
(``Repreintegration``), after which LM goes on with the new deltas.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph import residuals
from kiss_imu.graph.factors import (BIAS_DIM, DRIFT_DIM, NAV_DIM, SCAN_DIM, BiasFactors, DriftFactors, ImuFactors,
                                    PoseFactors, Prior, ScanFactors, States, check_finite, check_information)
from kiss_imu.graph.linear import NormalEquations, SingularSystem, one_blas_thread
from kiss_imu.graph.variance import group_statistics

log = logging.getLogger(__name__)

__all__ = ["SolveResult", "solve_chain", "graph_cost", "ROBUST_KERNELS", "Repreintegration"]

ROBUST_KERNELS = ("none", "huber", "cauchy")


@dataclass
class SolveResult:
    states: States
    cost_initial: float
    cost: float
    iterations: int
    converged: bool
    windows: int = 1
    costs: dict = field(default_factory=dict)  # final cost per factor type
    repreintegrated: int = 0  # IMU factors integrated again at a moved bias estimate
    variance: dict = field(default_factory=dict)  # {group: (chi2, redundancy)} when asked (graph/variance.py)


def _rho(s, kernel, k):
    """Robust kernel rho(s) and weight rho'(s) of squared whitened norms s."""
    if kernel == "none":
        return s, np.ones_like(s)
    if kernel == "huber":
        root = np.sqrt(s)
        big = root > k
        return np.where(big, 2 * k * root - k * k, s), np.where(big, k / np.maximum(root, 1e-300), 1.0)
    if kernel == "cauchy":
        return k * k * np.log1p(s / (k * k)), 1.0 / (1.0 + s / (k * k))
    raise InputError(f"pose graph: robust kernel {kernel!r}; expected one of {list(ROBUST_KERNELS)}")


class _Problem:
    """One graph: its factors, the block size D of its nodes (9, 15 with bias states, + 6 with scan
    errors, + 3 with drift states) and the robust kernel (on ICP factors only: they are the ones with
    outliers; the IMU's are not)."""

    def __init__(self, n, pose, imu_f, prior, gravity, kernel, kscale, bias=None, repre=None, imu_index=None,
                 scan=None, drift=None):
        self.n, self.pose, self.prior, self.bias = n, pose, prior, bias
        self.scan = scan if scan is not None and len(scan) else None
        self.drift = drift if drift is not None and len(drift) else None
        if self.drift is not None and self.scan is None:
            raise InputError("pose graph: drift factors need scan factors (the drift columns follow the scan's)")
        # A private copy: re-preintegration replaces deltas in place.
        self.imu = None if imu_f is None or not len(imu_f) else ImuFactors(**{k: (None if v is None else np.array(v))
                                                                               for k, v in imu_f.__dict__.items()})
        self.g = np.asarray(gravity, dtype=np.float64)
        self.kernel, self.kscale = kernel, kscale
        self.repre = repre
        self.imu_index = (np.arange(len(self.imu)) if imu_index is None else np.asarray(imu_index)) \
            if self.imu is not None else None
        self.repreintegrated = 0
        has_bias = (self.imu is not None and self.imu.bias_aware) or (bias is not None and len(bias)) \
            or (prior is not None and prior.bias_info is not None)
        base = NAV_DIM + BIAS_DIM if has_bias else NAV_DIM
        self.scan_cols = slice(base, base + SCAN_DIM) if self.scan is not None else None
        self.drift_cols = slice(base + SCAN_DIM, base + SCAN_DIM + DRIFT_DIM) if self.drift is not None else None
        # the columns of the state n that the retraction updates: the scan's, and the drift's after them
        self.n_cols = None if self.scan is None else slice(base, base + SCAN_DIM + (DRIFT_DIM if self.drift else 0))
        self.D = base + (SCAN_DIM if self.scan is not None else 0) + (DRIFT_DIM if self.drift is not None else 0)
        self.L_pose = check_information(pose.info, 6, "ICP factors") if pose is not None and len(pose) else None
        self.L_imu = check_information(self.imu.info, 9, "IMU factors") if self.imu is not None else None
        self.L_bias = check_information(bias.info, 6, "bias random-walk factors") if bias is not None and len(bias) else None
        self.L_scan = check_information(self.scan.info, 6, "scan-error factors") if self.scan is not None else None
        self.L_drift = L_walk = None
        if self.drift is not None:
            if len(self.drift) != n or not 0.0 <= self.drift.rho < 1.0:
                raise InputError(f"pose graph: {len(self.drift)} drift informations with rho {self.drift.rho}; expected "
                                 f"one per node ({n}) and rho in [0, 1)")
            self.L_drift = check_information(self.drift.info, DRIFT_DIM, "drift factors")
            L_walk = self.L_drift / np.sqrt(1.0 - self.drift.rho ** 2)  # the innovation's information
        self.L_walk = L_walk
        self.L_prior = check_information(prior.info, 9, "prior") if prior is not None else None
        self.L_bprior = check_information(prior.bias_info, 6, "bias prior") \
            if prior is not None and prior.bias_info is not None else None

    def _terms(self, X: States, jac: bool, raw: bool = False):
        """(name, i, j, whitened r, whitened Ji, Jj, ci, cj) per factor type; Ji, Jj cover the
        tangent columns ci, cj only (the others are zero for that factor). raw: r, Ji, Jj as they
        are, with the information's Cholesky factor L appended (for graph/variance.py)."""
        out, D = [], self.D
        nav, pose6, bias = slice(0, NAV_DIM), slice(0, 6), slice(NAV_DIM, NAV_DIM + BIAS_DIM)

        def add(name, L, i, j, r, Ji, Jj, ci, cj):
            if raw:
                out.append((name, i, j, r, Ji, Jj, ci, cj, L))
                return
            Lt = np.swapaxes(L, 1, 2)
            out.append((name, i, j, np.einsum("eab,eb->ea", Lt, r), Lt @ Ji if jac else None,
                        Lt @ Jj if jac and Jj is not None else None, ci, cj))

        if self.L_pose is not None and self.scan_cols is not None:
            f, full = self.pose, slice(0, D)
            sc = self.scan_cols
            dj = X.n[f.j, SCAN_DIM:] if self.drift is not None else None
            add("icp", self.L_pose, f.i, f.j,
                *residuals.pose_between_scan(X.R[f.i], X.p[f.i], X.R[f.j], X.p[f.j], X.n[f.i, :SCAN_DIM],
                                             X.n[f.j, :SCAN_DIM], f.T, jac, D, sc, dj, self.drift_cols), full, full)
        elif self.L_pose is not None:
            f = self.pose
            add("icp", self.L_pose, f.i, f.j,
                *residuals.pose_between(X.R[f.i], X.p[f.i], X.R[f.j], X.p[f.j], f.T, jac, 6), pose6, pose6)
        if self.L_scan is not None:
            f = self.scan
            add("scan", self.L_scan, f.node, None, *residuals.scan_error(X.n[f.node, :SCAN_DIM], jac), None,
                self.scan_cols, None)
        if self.L_drift is not None:
            d, rho = X.n[:, SCAN_DIM:], self.drift.rho
            k0 = np.arange(min(2, self.n))  # stationary at the first two nodes (node 0 ends no edge)
            eye = np.broadcast_to(np.eye(DRIFT_DIM), (k0.size, DRIFT_DIM, DRIFT_DIM)).copy()
            add("drift_start", self.L_drift[k0], k0, None, d[k0], eye if jac else None, None, self.drift_cols, None)
            if self.n > 2:
                j = np.arange(2, self.n)
                add("drift", self.L_walk[j], j - 1, j, *residuals.drift_walk(d[j - 1], d[j], rho, jac),
                    self.drift_cols, self.drift_cols)
        if self.L_imu is not None:
            f = self.imu
            r, Ji, Jj = residuals.imu(X.R[f.i], X.p[f.i], X.v[f.i], X.R[f.j], X.p[f.j], X.v[f.j], f.dR, f.dv, f.dp,
                                      f.dt, self.g, jac, X.bias[f.i] if f.bias_aware else None, f.J_bias, f.b_lin, D)
            add("imu", self.L_imu, f.i, f.j, r, Ji, None if Jj is None else Jj[:, :, nav], slice(0, D), nav)
        if self.L_bias is not None:
            f = self.bias
            r, Ji, Jj = residuals.bias_walk(X.bias[f.i], X.bias[f.j], jac, D)
            add("bias", self.L_bias, f.i, f.j, r, None if Ji is None else Ji[:, :, bias],
                None if Jj is None else Jj[:, :, bias], bias, bias)
        if self.L_prior is not None:
            q, k = self.prior, np.array([self.prior.node])
            r, J = residuals.prior(X.R[k], X.p[k], X.v[k], q.R[None], q.p[None], q.v[None], jac, NAV_DIM)
            add("prior", self.L_prior, k, None, r, J, None, nav, None)
            if self.L_bprior is not None:
                r, J = residuals.bias_prior(X.bias[k], np.asarray(q.bias, np.float64)[None], jac, D)
                add("bias_prior", self.L_bprior, k, None, r, None if J is None else J[:, :, bias], None, bias, None)
        return out

    def _kernel(self, name) -> str:
        """The robust kernel of a factor type: only ICP factors have one."""
        return self.kernel if name == "icp" else "none"

    def _weights(self, name, r):
        """rho and rho' of each factor's squared whitened norm (identity but for ICP factors)."""
        return _rho((r * r).sum(1), self._kernel(name), self.kscale)

    def cost(self, X: States) -> tuple[float, dict]:
        return self._cost(self._terms(X, False))

    def _cost(self, terms) -> tuple[float, dict]:
        costs = {}
        for name, _, _, r, *_ in terms:
            rho, _ = self._weights(name, r)
            costs[name] = 0.5 * float(rho.sum())
        return sum(costs.values()), costs

    def linearise(self, X: States):
        """Terms with Jacobians at X and their cost: a trial point that is accepted is then
        linearised without evaluating its residuals a second time."""
        terms = self._terms(X, True)
        return terms, self._cost(terms)[0]

    def normal_equations(self, terms) -> NormalEquations:
        ne = NormalEquations(self.n, self.D)
        for name, i, j, r, Ji, Jj, ci, cj in terms:
            # IRLS: the kernel's weight rho'(s) scales the whitened residual and Jacobians by
            # sqrt(rho'), so the gradient J^T rho' r is the kernel's exact gradient.
            cj = cj if cj is not None else slice(None)
            if self._kernel(name) == "none":  # weight 1: no rescaled copies
                ne.add(i, j, r, Ji, Jj, ci, cj)
                continue
            _, w = self._weights(name, r)
            sw = np.sqrt(w)
            ne.add(i, j, r * sw[:, None], Ji * sw[:, None, None], None if Jj is None else Jj * sw[:, None, None], ci, cj)
        return ne

    def variance_statistics(self, X: States, blocks: dict | None = None) -> dict:
        """{group: (chi2, redundancy)} at X (graph/variance.py); empty if the graph is not a chain.
        blocks: {factor name: [(group, residual rows)]} splits a factor type into groups."""
        terms, _ = self.linearise(X)
        ne = self.normal_equations(terms)
        if ne.off_i or self.n < 2:
            return {}
        weights = [self._weights(name, r)[1] for name, _, _, r, *_ in terms]
        return group_statistics(self._terms(X, True, raw=True), weights, ne.diag, ne.chain, blocks or {})

    def repreintegrate(self, X: States) -> bool:
        """Integrate again the IMU factors whose node-i bias moved past the tolerance from the bias
        their deltas were integrated with (first-order correction no longer good enough)."""
        f = self.imu
        if self.repre is None or f is None or not f.bias_aware:
            return False
        d = np.abs(X.bias[f.i] - f.b_lin)
        moved = (d[:, :3] > self.repre.gyro_tol).any(1) | (d[:, 3:] > self.repre.acc_tol).any(1)
        if not moved.any():
            return False
        k = np.flatnonzero(moved)
        pre = self.repre.fn(self.imu_index[k], X.bias[f.i[k]])
        f.dR[k], f.dv[k], f.dp[k], f.J_bias[k], f.b_lin[k] = pre.dR, pre.dv, pre.dp, pre.J_bias, pre.b_lin
        self.repreintegrated += int(k.size)
        return True


@dataclass(frozen=True)
class Repreintegration:
    """fn(edge indices (k,), biases (k, 6)) -> Preintegrated of those edges integrated with those
    biases (with J_bias, b_lin); used once node i's bias is gyro_tol / acc_tol from b_lin."""

    fn: Callable
    gyro_tol: float = 1e-3
    acc_tol: float = 1e-2


def _retract(X: States, dx: np.ndarray, scan_cols: slice | None = None) -> States:
    R = X.R @ lie.so3_exp(dx[:, 0:3])
    p = X.p + np.einsum("nij,nj->ni", X.R, dx[:, 3:6])
    n = X.n + dx[:, scan_cols] if scan_cols is not None else X.n.copy()
    if (scan_cols is None and dx.shape[1] > NAV_DIM) or (scan_cols is not None and scan_cols.start > NAV_DIM):
        return States(R, p, X.v + dx[:, 6:9], X.bg + dx[:, 9:12], X.ba + dx[:, 12:15], n)
    return States(R, p, X.v + dx[:, 6:9], X.bg.copy(), X.ba.copy(), n)


def _lm(problem: _Problem, X: States, max_iterations: int, rel_tol: float, lam0: float):
    """LM from X; converged is True only when it stopped at an optimum (the model or the cost
    decrease fell below rel_tol, or the step vanished), False when it gave up (damping past
    1e12, no finite trial cost) or ran out of iterations."""
    with one_blas_thread():
        return _lm_loop(problem, X, max_iterations, rel_tol, lam0)


def _lm_loop(problem: _Problem, X: States, max_iterations: int, rel_tol: float, lam0: float):
    terms, cost = problem.linearise(X)
    cost0, lam, it, converged = cost, lam0, 0, False
    for it in range(1, max_iterations + 1):
        ne = problem.normal_equations(terms)
        improved = at_optimum = False
        while lam < 1e12:
            try:
                dx = ne.solve(lam)
            except SingularSystem:
                # Drift modes of very long chains fall below double precision undamped:
                # damp more. Truly free variables stay singular and raise at the cap.
                if lam * 10 >= 1e12:
                    raise
                lam = max(lam * 10.0, 1e-12)
                continue
            if ne.model_decrease(dx) <= rel_tol * max(cost, 1e-300):
                # The model promises nothing measurable: the optimum, unless the damping alone
                # shrank the step (lam > 1: less than half a Gauss-Newton step), which means giving up.
                at_optimum = lam <= 1.0
                break
            Xn = _retract(X, dx, problem.n_cols)
            terms_n, cn = problem.linearise(Xn)
            if np.isfinite(cn) and cn <= cost:
                improved = True
                break
            lam = max(lam * 10.0, 1e-9)
        if not improved:
            if at_optimum and problem.repreintegrate(X):
                terms, cost = problem.linearise(X)  # the deltas changed: the optimum moved
                continue
            converged = at_optimum
            if not at_optimum:
                log.warning("pose graph: LM gave up at iteration %d (damping %.3g, cost %.6g)", it, lam, cost)
            break
        dcost = cost - cn
        X, cost, terms = Xn, cn, terms_n
        if problem.repreintegrate(X):
            terms, cost = problem.linearise(X)
            dcost = np.inf  # a new cost function: not a convergence test
        # No floor worth the name: long chains have drift modes whose curvature is ~1e-12 of
        # the largest diagonal, and any damping there turns Gauss-Newton into slow descent.
        lam = max(lam / 10.0, 1e-30)
        if dcost <= rel_tol * max(cost, 1e-300) or np.abs(dx).max() < 1e-12:
            converged = True
            break
    return X, cost0, cost, it, converged


def graph_cost(states, pose_factors=None, imu_factors=None, prior=None,
               robust="none", robust_scale=1.0, gravity=(0.0, 0.0, -9.81), bias_factors=None,
               scan_factors=None, drift_factors=None) -> tuple[float, dict]:
    """The cost of given states under the factors (same definition the solver minimises)."""
    return _Problem(len(states), pose_factors, imu_factors, prior, gravity, robust, robust_scale,
                    bias_factors, scan=scan_factors, drift=drift_factors).cost(_with_drift(states, drift_factors))


def _with_drift(X: States, drift) -> States:
    """X with drift columns in n (zeros where it has none yet)."""
    if drift is None or not len(drift) or X.n.shape[1] >= SCAN_DIM + DRIFT_DIM:
        return X
    return States(X.R, X.p, X.v, X.bg, X.ba, np.concatenate([X.n, np.zeros((len(X), DRIFT_DIM))], axis=1))


def _validate(t_ns, init, pose, imu_f, prior, bias_f=None, scan_f=None):
    n = len(init)
    t = np.asarray(t_ns)
    if t.shape != (n,):
        raise InputError(f"pose graph: t_ns has shape {t.shape}; expected ({n},) like the initial states")
    if n > 1 and np.any(np.diff(t) <= 0):
        raise InputError("pose graph: node times t_ns are not strictly increasing")
    check_finite("initial states", unit="node", R=init.R, p=init.p, v=init.v)
    for name, f in (("ICP factors", pose), ("IMU factors", imu_f), ("bias factors", bias_f)):
        if f is None or not len(f):
            continue
        i, j = np.asarray(f.i), np.asarray(f.j)
        bad = (i < 0) | (j < 0) | (i >= n) | (j >= n) | (i == j)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"pose graph: {name} {k} connects nodes {i[k]} -> {j[k]}; expected two "
                             f"different nodes in [0, {n})")
    if scan_f is not None and len(scan_f):
        node = np.asarray(scan_f.node)
        bad = (node < 0) | (node >= n)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"pose graph: scan factor {k} is on node {node[k]}; expected a node in [0, {n})")
        values, counts = np.unique(node, return_counts=True)
        if (counts > 1).any():
            raise InputError(f"pose graph: node {values[counts > 1][0]} has {counts.max()} scan factors; "
                             "expected at most one per node (a scan errs once)")
    if pose is not None and len(pose):
        check_finite("ICP factors", T=pose.T)
    if imu_f is not None and len(imu_f):
        check_finite("IMU factors", dR=imu_f.dR, dv=imu_f.dv, dp=imu_f.dp, dt=imu_f.dt)
        span = (t[imu_f.j] - t[imu_f.i]) * 1e-9
        bad = np.abs(span - imu_f.dt) > 1e-6
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"pose graph: IMU factor {k} integrates {imu_f.dt[k]:.9f} s but its nodes are "
                             f"{span[k]:.9f} s apart; expected the preintegration to span the node times")
    if prior is None:
        raise InputError("pose graph: no prior; expected a prior on the first node (it fixes the gauge)")


def solve_chain(t_ns, init: States, pose_factors: PoseFactors | None = None,
                imu_factors: ImuFactors | None = None, prior: Prior | None = None, *,
                bias_factors: BiasFactors | None = None, repreintegration: Repreintegration | None = None,
                scan_factors: ScanFactors | None = None, drift_factors: DriftFactors | None = None,
                robust: str = "none", robust_scale: float = 1.0, gravity=(0.0, 0.0, -9.81),
                max_iterations: int = 20, rel_tol: float = 1e-10, lambda_initial: float = 0.0,
                window: int | None = None, window_prior_info: np.ndarray | None = None,
                variance: bool | dict = False) -> SolveResult:
    """Minimise the pose-graph cost from ``init``; see the module docstring.

    lambda_initial: the first iteration's damping (relative to diag(H)). 0 tries the Gauss-Newton
    step first; a rejected step is damped from 1e-9 up. Long chains have drift modes whose
    curvature is ~1e-12 of the largest diagonal, so any initial damping turns the first iterations
    into slow descent along them (benchmarks/bench_pgo.py's tumbling chain, 10k nodes, four problem
    seeds: 6-11 iterations at 0 against 13-22 at 1e-5, which also stopped at higher costs; its robot
    chain takes 4 at 0).
    variance: also the variance-component statistics {group: (chi2, redundancy)} at the solution;
    a dict {factor name: [(group, residual rows)]} splits factor types into groups.
    scan_factors: the nodes' scan registration errors become states, and every ICP factor reads
    its edge's error as theirs plus its own (residuals.pose_between_scan).
    drift_factors (with scan_factors only): each edge's persistent translation error becomes a state
    too (factors.DriftFactors), columns 6:9 of the states' n.
    window: None solves the whole graph at once; an int N_node >= 2 solves consecutive
    windows of N_node nodes sharing their boundary node, each anchored by a prior at the
    previous window's estimate (information ``window_prior_info``: 9x9 on the navigation
    state, or 15x15 with the biases; default the prior's). Factors spanning two windows are
    dropped (counted in the log).
    """
    _validate(t_ns, init, pose_factors, imu_factors, prior, bias_factors, scan_factors)
    if robust not in ROBUST_KERNELS:
        raise InputError(f"pose graph: robust kernel {robust!r}; expected one of {list(ROBUST_KERNELS)}")
    n = len(init)
    if window is None or window >= n:
        prob = _Problem(n, pose_factors, imu_factors, prior, gravity, robust, robust_scale, bias_factors,
                        repreintegration, scan=scan_factors, drift=drift_factors)
        X, c0, c, it, conv = _lm(prob, _with_drift(init, drift_factors).copy(), max_iterations, rel_tol, lambda_initial)
        return SolveResult(X, c0, c, it, conv, 1, prob.cost(X)[1], prob.repreintegrated,
                           prob.variance_statistics(X, variance if isinstance(variance, dict) else None)
                           if variance is not False else {})
    if window < 2:
        raise InputError(f"pose graph: window = {window}; expected >= 2 nodes (or None for the whole graph)")
    if scan_factors is not None or drift_factors is not None:
        # A window's boundary node would carry its scan factor twice, its scan error re-estimated
        # with no window prior (solve_sequence refuses the combination for the same reason).
        raise InputError(f"pose graph: window = {window} with scan factors; windowed solves do not support scan "
                         "errors (solve the whole graph: window None)")
    wp = prior.info if window_prior_info is None else np.asarray(window_prior_info, np.float64)
    wp_nav = wp[:NAV_DIM, :NAV_DIM]
    wp_bias = wp[NAV_DIM:, NAV_DIM:] if wp.shape[0] > NAV_DIM else prior.bias_info
    X = init.copy()
    starts = list(range(0, n - 1, window - 1))
    c0_total = c_total = 0.0
    it_total, conv_all, repre = 0, True, 0
    factors = (pose_factors, imu_factors, bias_factors, scan_factors)
    used = [np.zeros(len(f), bool) if f is not None else None for f in factors]
    costs_total: dict = {}
    var_total: dict = {}
    for w, s in enumerate(starts):
        e = min(s + window, n)
        sub_prior = prior if w == 0 else Prior(X.R[s].copy(), X.p[s].copy(), X.v[s].copy(), wp_nav, 0,
                                               None if wp_bias is None else X.bias[s].copy(), wp_bias)
        subs, imu_index = [], None
        for f, u in zip(factors, used):
            if f is None or not len(f):
                subs.append(None)
                continue
            i, j = (np.asarray(f.node),) * 2 if isinstance(f, ScanFactors) else (np.asarray(f.i), np.asarray(f.j))
            keep = (np.minimum(i, j) >= s) & (np.maximum(i, j) < e)  # a boundary node's scan error: in both windows
            u |= keep
            subs.append(_subset(f, keep, s))
            if f is imu_factors:
                imu_index = np.flatnonzero(keep)
        prob = _Problem(e - s, subs[0], subs[1], sub_prior, gravity, robust, robust_scale, subs[2],
                        repreintegration, imu_index, subs[3])
        Xw, c0, c, it, conv = _lm(prob, X.select(slice(s, e)), max_iterations, rel_tol, lambda_initial)
        X.R[s:e], X.p[s:e], X.v[s:e], X.bg[s:e], X.ba[s:e], X.n[s:e] = Xw.R, Xw.p, Xw.v, Xw.bg, Xw.ba, Xw.n
        c0_total, c_total, it_total, conv_all = c0_total + c0, c_total + c, it_total + it, conv_all and conv
        repre += prob.repreintegrated
        for k, v in prob.cost(Xw)[1].items():
            costs_total[k] = costs_total.get(k, 0.0) + v
        if variance:
            for k, (c2, red) in prob.variance_statistics(Xw, variance if isinstance(variance, dict) else None).items():
                a, b = var_total.get(k, (0.0, 0.0))
                var_total[k] = (a + c2, b + red)
    dropped = sum(int((~u).sum()) for u in used if u is not None)
    if dropped:
        log.warning("pose graph: %d factors span two windows and were not used", dropped)
    return SolveResult(X, c0_total, c_total, it_total, conv_all, len(starts), costs_total, repre, var_total)


def _subset(f, keep, offset):
    if isinstance(f, PoseFactors):
        return PoseFactors(f.i[keep] - offset, f.j[keep] - offset, f.T[keep], f.info[keep])
    if isinstance(f, BiasFactors):
        return BiasFactors(f.i[keep] - offset, f.j[keep] - offset, f.info[keep])
    if isinstance(f, ScanFactors):
        return ScanFactors(f.node[keep] - offset, f.info[keep])
    return replace(f.select(keep), i=f.i[keep] - offset, j=f.j[keep] - offset)
