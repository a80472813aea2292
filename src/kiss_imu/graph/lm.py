"""Levenberg-Marquardt on the manifold for the LiDAR-inertial pose graph (paper eq. 6).

Cost = 1/2 sum_f rho(|r_f|^2_Omega_f) over ICP between-pose factors, IMU factors and a
prior; rho is the identity or a robust kernel (Huber, Cauchy; applied by iteratively
reweighted least squares). Each iteration linearises every factor, builds the
block-tridiagonal normal equations (linear.py) and retracts the step
(R Exp(d_phi), p + R d_p, v + d_v).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph import residuals
from kiss_imu.graph.factors import ImuFactors, PoseFactors, Prior, States, check_finite, check_information
from kiss_imu.graph.linear import NormalEquations, SingularSystem

log = logging.getLogger(__name__)

__all__ = ["SolveResult", "solve_chain", "graph_cost", "ROBUST_KERNELS"]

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
    def __init__(self, n, pose, imu_f, prior, gravity, kernel, kscale):
        self.n, self.pose, self.imu, self.prior = n, pose, imu_f, prior
        self.g = np.asarray(gravity, dtype=np.float64)
        self.kernel, self.kscale = kernel, kscale
        self.L_pose = check_information(pose.info, 6, "ICP factors") if pose is not None and len(pose) else None
        self.L_imu = check_information(imu_f.info, 9, "IMU factors") if imu_f is not None and len(imu_f) else None
        self.L_prior = check_information(prior.info, 9, "prior") if prior is not None else None

    def _terms(self, X: States, jac: bool):
        """(name, i, j, whitened r, whitened Ji, Jj) per factor type."""
        out = []
        if self.L_pose is not None:
            f = self.pose
            r, Ji, Jj = residuals.pose_between(X.R[f.i], X.p[f.i], X.R[f.j], X.p[f.j], f.T, jac)
            Lt = np.swapaxes(self.L_pose, 1, 2)
            out.append(("icp", f.i, f.j, np.einsum("eab,eb->ea", Lt, r),
                        Lt @ Ji if jac else None, Lt @ Jj if jac else None))
        if self.L_imu is not None:
            f = self.imu
            r, Ji, Jj = residuals.imu(X.R[f.i], X.p[f.i], X.v[f.i], X.R[f.j], X.p[f.j], X.v[f.j],
                                      f.dR, f.dv, f.dp, f.dt, self.g, jac)
            Lt = np.swapaxes(self.L_imu, 1, 2)
            out.append(("imu", f.i, f.j, np.einsum("eab,eb->ea", Lt, r),
                        Lt @ Ji if jac else None, Lt @ Jj if jac else None))
        if self.L_prior is not None:
            q, k = self.prior, np.array([self.prior.node])
            r, J = residuals.prior(X.R[k], X.p[k], X.v[k], q.R[None], q.p[None], q.v[None], jac)
            Lt = np.swapaxes(self.L_prior, 1, 2)
            out.append(("prior", k, None, np.einsum("eab,eb->ea", Lt, r), Lt @ J if jac else None, None))
        return out

    def cost(self, X: States) -> tuple[float, dict]:
        return self._cost(self._terms(X, False))

    def _cost(self, terms) -> tuple[float, dict]:
        costs = {}
        for name, _, _, r, _, _ in terms:
            # The prior is never robustified: it fixes the gauge.
            rho, _ = _rho((r * r).sum(1), "none" if name == "prior" else self.kernel, self.kscale)
            costs[name] = 0.5 * float(rho.sum())
        return sum(costs.values()), costs

    def linearise(self, X: States):
        """Terms with Jacobians at X and their cost: a trial point that is accepted is then
        linearised without evaluating its residuals a second time."""
        terms = self._terms(X, True)
        return terms, self._cost(terms)[0]

    def normal_equations(self, terms) -> NormalEquations:
        ne = NormalEquations(self.n)
        for name, i, j, r, Ji, Jj in terms:
            _, w = _rho((r * r).sum(1), "none" if name == "prior" else self.kernel, self.kscale)
            sw = np.sqrt(w)
            ne.add(i, j, r * sw[:, None], Ji * sw[:, None, None], None if Jj is None else Jj * sw[:, None, None])
        return ne


def _retract(X: States, dx: np.ndarray) -> States:
    R = X.R @ lie.so3_exp(dx[:, 0:3])
    p = X.p + np.einsum("nij,nj->ni", X.R, dx[:, 3:6])
    return States(R, p, X.v + dx[:, 6:9])


def _lm(problem: _Problem, X: States, max_iterations: int, rel_tol: float, lam0: float):
    terms, cost = problem.linearise(X)
    cost0, lam, it, converged = cost, lam0, 0, False
    for it in range(1, max_iterations + 1):
        ne = problem.normal_equations(terms)
        improved = False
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
                break  # the model promises nothing measurable: at the optimum
            Xn = _retract(X, dx)
            terms_n, cn = problem.linearise(Xn)
            if np.isfinite(cn) and cn <= cost:
                improved = True
                break
            lam = max(lam * 10.0, 1e-9)
        if not improved:
            converged = True
            break
        dcost = cost - cn
        X, cost, terms = Xn, cn, terms_n
        # No floor worth the name: long chains have drift modes whose curvature is ~1e-12 of
        # the largest diagonal, and any damping there turns Gauss-Newton into slow descent.
        lam = max(lam / 10.0, 1e-30)
        if dcost <= rel_tol * max(cost, 1e-300) or np.abs(dx).max() < 1e-12:
            converged = True
            break
    return X, cost0, cost, it, converged


def graph_cost(states, pose_factors=None, imu_factors=None, prior=None,
               robust="none", robust_scale=1.0, gravity=(0.0, 0.0, -9.81)) -> tuple[float, dict]:
    """The cost of given states under the factors (same definition the solver minimises)."""
    return _Problem(len(states), pose_factors, imu_factors, prior, gravity, robust, robust_scale).cost(states)


def _validate(t_ns, init, pose, imu_f, prior):
    n = len(init)
    t = np.asarray(t_ns)
    if t.shape != (n,):
        raise InputError(f"pose graph: t_ns has shape {t.shape}; expected ({n},) like the initial states")
    if n > 1 and np.any(np.diff(t) <= 0):
        raise InputError("pose graph: node times t_ns are not strictly increasing")
    check_finite("initial states", unit="node", R=init.R, p=init.p, v=init.v)
    for name, f in (("ICP factors", pose), ("IMU factors", imu_f)):
        if f is None or not len(f):
            continue
        i, j = np.asarray(f.i), np.asarray(f.j)
        bad = (i < 0) | (j < 0) | (i >= n) | (j >= n) | (i == j)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"pose graph: {name} {k} connects nodes {i[k]} -> {j[k]}; expected two "
                             f"different nodes in [0, {n})")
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
                robust: str = "none", robust_scale: float = 1.0, gravity=(0.0, 0.0, -9.81),
                max_iterations: int = 20, rel_tol: float = 1e-10, lambda_initial: float = 1e-5,
                window: int | None = None, window_prior_info: np.ndarray | None = None) -> SolveResult:
    """Minimise the pose-graph cost from ``init``; see the module docstring.

    window: None solves the whole graph at once; an int N_node >= 2 solves consecutive
    windows of N_node nodes sharing their boundary node, each anchored by a prior at the
    previous window's estimate (information ``window_prior_info``, 9x9, default the
    prior's). Factors spanning two windows are dropped (counted in the log).
    """
    _validate(t_ns, init, pose_factors, imu_factors, prior)
    if robust not in ROBUST_KERNELS:
        raise InputError(f"pose graph: robust kernel {robust!r}; expected one of {list(ROBUST_KERNELS)}")
    n = len(init)
    if window is None or window >= n:
        prob = _Problem(n, pose_factors, imu_factors, prior, gravity, robust, robust_scale)
        X, c0, c, it, conv = _lm(prob, init.copy(), max_iterations, rel_tol, lambda_initial)
        return SolveResult(X, c0, c, it, conv, 1, prob.cost(X)[1])
    if window < 2:
        raise InputError(f"pose graph: window = {window}; expected >= 2 nodes (or None for the whole graph)")
    wp_info = prior.info if window_prior_info is None else np.asarray(window_prior_info)
    X = init.copy()
    starts = list(range(0, n - 1, window - 1))
    c0_total = c_total = 0.0
    it_total, conv_all = 0, True
    used = [np.zeros(len(f), bool) if f is not None else None for f in (pose_factors, imu_factors)]
    costs_total: dict = {}
    for w, s in enumerate(starts):
        e = min(s + window, n)
        sub_prior = prior if w == 0 else Prior(X.R[s].copy(), X.p[s].copy(), X.v[s].copy(), wp_info, 0)
        subs = []
        for f, u in zip((pose_factors, imu_factors), used):
            if f is None or not len(f):
                subs.append(None)
                continue
            i, j = np.asarray(f.i), np.asarray(f.j)
            keep = (np.minimum(i, j) >= s) & (np.maximum(i, j) < e)
            u |= keep
            subs.append(_subset(f, keep, s))
        prob = _Problem(e - s, subs[0], subs[1], sub_prior, gravity, robust, robust_scale)
        Xw, c0, c, it, conv = _lm(prob, X.select(slice(s, e)), max_iterations, rel_tol, lambda_initial)
        X.R[s:e], X.p[s:e], X.v[s:e] = Xw.R, Xw.p, Xw.v
        c0_total, c_total, it_total, conv_all = c0_total + c0, c_total + c, it_total + it, conv_all and conv
        for k, v in prob.cost(Xw)[1].items():
            costs_total[k] = costs_total.get(k, 0.0) + v
    dropped = sum(int((~u).sum()) for u in used if u is not None)
    if dropped:
        log.warning("pose graph: %d factors span two windows and were not used", dropped)
    return SolveResult(X, c0_total, c_total, it_total, conv_all, len(starts), costs_total)


def _subset(f, keep, offset):
    if isinstance(f, PoseFactors):
        return PoseFactors(f.i[keep] - offset, f.j[keep] - offset, f.T[keep], f.info[keep])
    return ImuFactors(f.i[keep] - offset, f.j[keep] - offset, f.dR[keep], f.dv[keep], f.dp[keep],
                      f.dt[keep], f.info[keep])
