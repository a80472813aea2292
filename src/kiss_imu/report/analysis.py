"""Numbers the report derives: per-pose APE, paired t-tests on block means (Holm-adjusted over the
report), the paper's claims.

Pseudo-label errors come from kiss_imu.labels.label_errors (one implementation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from kiss_imu.eval.metrics import PoseErrors, Trajectory, ape_errors

REFERENCE = "lidar_only"  # the ICP edges chained, no IMU: what every fused variant is read against
PAPER_NAMES = {REFERENCE: "LiDAR only (KISS-ICP)", "baseline": "Baseline*", "plain": "Ours\u2021",
               "gmm": "Ours\u2020", "adaptive": "Ours\u2020\u2020", "full": "Ours",
               "supervised": "AirIMU*-style upper bound"}


def metric(seq_metrics: dict | None, variant: str, name: str) -> float:
    """A metric from metrics.json, NaN where the variant or metric is absent."""
    try:
        v = seq_metrics["variants"][variant]["metrics"][name]
        return float(v) if v is not None else float("nan")
    except (KeyError, TypeError, ValueError):
        return float("nan")


def outage_metric(seq_metrics: dict | None, variant: str, name: str) -> float:
    """A metric of the variant's outage run (metrics.json `outage.metrics`), NaN where absent."""
    try:
        v = seq_metrics["variants"][variant]["outage"]["metrics"][name]
        return float(v) if v is not None else float("nan")
    except (KeyError, TypeError, ValueError):
        return float("nan")


def per_pose_ape(gt: Trajectory, trajectories: dict[str, Trajectory], max_diff_s: float) -> dict[str, PoseErrors]:
    return {v: ape_errors(gt, t, "origin", max_diff_s) for v, t in trajectories.items()}


@dataclass(frozen=True)
class PairedTest:
    a: str
    b: str
    n: int  # poses both variants have
    mean_diff: float  # mean(err_a - err_b), over every pose the test covers (all n)
    p_value: float  # t-test on the BATCHES batch means; NaN with fewer than 3 common poses
    block: int = 1  # poses per batch (the shortest; batches differ by at most one)
    blocks: int = 0


BATCHES = 3


def paired_ttest(errors: dict[str, PoseErrors], a: str, b: str) -> PairedTest | None:
    """Paired test of the APE of poses both variants have (paired by time) that respects their
    autocorrelation: the differences are averaged over BATCHES consecutive batches that cover
    every pose, and the batch means get a one-sample t-test (scipy, BATCHES - 1 degrees of freedom).

    The batch count is fixed in advance. Choosing the batch length from the same data's
    autocorrelation (as before 2026-12-24) made the less correlated-looking series get more
    blocks and smaller p: at 400 poses it rejected a true null 12-28 % of the time at 5 %. Three
    fixed batches: 4.9 / 5.3 / 10 % for AR(1) differences with phi 0.9 / 0.95 / 0.99 (the real
    data look like 0.99: APE differences drift), tests/test_report.py. A per-pose ttest_rel treated
    thousands of correlated poses as independent (p ~ 1e-160)."""
    if a not in errors or b not in errors:
        return None
    ea, eb = errors[a], errors[b]
    common, ia, ib = np.intersect1d(ea.t_ns, eb.t_ns, return_indices=True)
    if len(common) < BATCHES:
        return PairedTest(a, b, len(common), float("nan"), float("nan"))
    d = ea.errors[ia] - eb.errors[ib]
    if np.allclose(d, 0.0, atol=1e-15):
        return PairedTest(a, b, len(common), 0.0, 1.0, len(d) // BATCHES, BATCHES)
    means = np.array([part.mean() for part in np.array_split(d, BATCHES)])
    res = stats.ttest_1samp(means, 0.0)
    return PairedTest(a, b, len(common), float(d.mean()), float(res.pvalue), len(d) // BATCHES, BATCHES)


def holm_adjust(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (NaN stays NaN and does not count as a test): reject
    where adjusted p < alpha and the family-wise error over all the report's tests stays below
    alpha. Its tests are many (every pair on every sequence), so an unadjusted 5 % level would
    call some difference significant by chance alone."""
    p = np.asarray(p_values, np.float64)
    out = np.full(p.shape, np.nan)
    idx = np.flatnonzero(np.isfinite(p))
    m = len(idx)
    if m == 0:
        return out
    order = idx[np.argsort(p[idx], kind="stable")]
    scaled = (m - np.arange(m)) * p[order]  # (m - j + 1) p_(j), j from 1
    out[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    return out


@dataclass(frozen=True)
class Claim:
    text: str
    status: str  # "holds", "does not hold", "cannot be checked"
    detail: str


def check_claims(table: dict[str, dict[str, dict[str, float]]], roles: dict[str, str],
                 with_gt: set[str] | None = None, rpe_tolerance: float = 0.0) -> list[Claim]:
    """The issue's expected results, checked on this data.

    table[seq][variant] = {"ape_m": .., "rpe_m": ..}; roles[seq] = train/test; with_gt: the
    sequences with ground truth (default: those where any variant has an APE). The
    LiDAR-only claim is added where lidar_only is among the variants. rpe_tolerance: the relative
    mean-RPE difference of gmm against plain that training seeds alone produce; within it claim 2
    says neither.
    """
    if with_gt is None:
        with_gt = {s for s, row in table.items()
                   if any(np.isfinite(m.get("ape_m", np.nan)) for m in row.values())}
    # Every claim reads ground-truth metrics: a recording without any is left out and named, not
    # "missing" (real recordings have none; they would otherwise make every claim uncheckable).
    no_gt = [s for s in table if s not in with_gt]
    note = f" (no ground truth, not checked: {no_gt})" if no_gt else ""
    unseen = [s for s in table if roles.get(s) == "test" and s in with_gt]
    claims = []

    def val(seq, v, m):
        return table.get(seq, {}).get(v, {}).get(m, float("nan"))

    # 1. full < baseline APE on every unseen sequence
    pairs = [(s, val(s, "full", "ape_m"), val(s, "baseline", "ape_m")) for s in unseen]
    known = [(s, f, b) for s, f, b in pairs if np.isfinite(f) and np.isfinite(b)]
    text = "full has lower APE than baseline on every unseen sequence"
    missing = [s for s, f, b in pairs if not (np.isfinite(f) and np.isfinite(b))]
    fails = [f"{s}: full {f:.3f} m vs baseline {b:.3f} m" for s, f, b in known if not f < b]
    if fails:  # one failing sequence settles it, whatever else is missing
        detail = "; ".join(fails) + (f" (APE missing on {missing})" if missing else "")
        claims.append(Claim(text, "does not hold", detail))
    elif not unseen or missing:
        claims.append(Claim(text, "cannot be checked",
                            "no unseen sequence" if not unseen else f"APE missing on {missing}"))
    else:
        claims.append(Claim(text, "holds", "; ".join(f"{s}: {f:.3f} m < {b:.3f} m" for s, f, b in known)))
    # 2. mean RPE over unseen: gmm < plain
    text = "gmm has lower RPE than plain on average over unseen sequences"
    g = [val(s, "gmm", "rpe_m") for s in unseen]
    p = [val(s, "plain", "rpe_m") for s in unseen]
    if not unseen or not all(np.isfinite(g + p)):
        claims.append(Claim(text, "cannot be checked", "RPE of gmm or plain missing on an unseen sequence"
                            if unseen else "no unseen sequence"))
    else:
        mg, mp = float(np.mean(g)), float(np.mean(p))
        rel = (mg - mp) / mp
        detail = f"mean RPE gmm {mg:.4f} m vs plain {mp:.4f} m ({rel * 100:+.1f} %"
        if abs(rel) <= rpe_tolerance:  # one training seed's luck, not the balancing
            claims.append(Claim(text, "cannot be checked", detail + f", within the seed spread of "
                                f"+-{rpe_tolerance * 100:.1f} %: no difference shown)"))
        else:
            claims.append(Claim(text, "holds" if rel < 0 else "does not hold",
                                detail + f"; seed spread +-{rpe_tolerance * 100:.1f} %)"))
    # 3. full < gmm APE on every sequence
    text = "full has lower APE than gmm (every sequence)"
    pairs = [(s, val(s, "full", "ape_m"), val(s, "gmm", "ape_m")) for s in table if s in with_gt]
    known = [(s, f, b) for s, f, b in pairs if np.isfinite(f) and np.isfinite(b)]
    if not known:
        claims.append(Claim(text, "cannot be checked", "APE of full or gmm missing everywhere"))
    else:
        fails = [f"{s}: full {f:.3f} m vs gmm {b:.3f} m" for s, f, b in known if not f < b]
        partial = len(known) < len(pairs)
        detail = "; ".join(fails) if fails else "; ".join(f"{s}: {f:.3f} m < {b:.3f} m" for s, f, b in known)
        if partial:
            detail += f" (missing on {[s for s, f, b in pairs if (s, f, b) not in known]})"
        claims.append(Claim(text, "holds" if not fails and not partial else
                            ("does not hold" if fails else "cannot be checked"), detail))
    claims = [Claim(c.text, c.status, c.detail + note) for c in claims]
    if any(REFERENCE in row for row in table.values()):
        claims.append(lidar_only_claim(table, [s for s in table if s in with_gt]))
    return claims


def lidar_only_claim(table: dict[str, dict[str, dict[str, float]]], sequences: list[str]) -> Claim:
    """Every fused variant's APE <= lidar_only's on every sequence with ground truth.

    Fused variants: every other variant with an APE on some sequence (a variant never
    evaluated, e.g. skipped for an untrained network, is named but not checked).
    """
    text = f"every fused variant's APE <= {REFERENCE}'s on every sequence with ground truth"

    def ape(s, v):
        return table.get(s, {}).get(v, {}).get("ape_m", float("nan"))

    variants = list(dict.fromkeys(v for s in table for v in table[s] if v != REFERENCE))
    fused = [v for v in variants if any(np.isfinite(ape(s, v)) for s in sequences)]
    absent = [v for v in variants if v not in fused]
    if not sequences:
        return Claim(text, "cannot be checked", "no sequence with ground truth")
    if not fused:
        return Claim(text, "cannot be checked", "no fused variant has an APE")
    fails, ok, missing = [], [], []
    for s in sequences:
        ref = ape(s, REFERENCE)
        if not np.isfinite(ref):
            missing.append(f"{s}: {REFERENCE} APE missing")
            continue
        bad = [(v, ape(s, v)) for v in fused if np.isfinite(ape(s, v)) and not ape(s, v) <= ref]
        gone = [v for v in fused if not np.isfinite(ape(s, v))]
        if gone:
            missing.append(f"{s}: APE of {', '.join(gone)} missing")
        if bad:
            fails.append(f"{s}: " + ", ".join(f"{v} {a:.3f} m > {ref:.3f} m (+{a - ref:.3f} m{_pct(a, ref)})"
                                              for v, a in bad))
        elif not gone:
            worst = max(fused, key=lambda v: ape(s, v))
            ok.append(f"{s}: all {len(fused)} <= {ref:.3f} m (closest: {worst} {ape(s, worst):.3f} m)")
    status = "does not hold" if fails else ("cannot be checked" if missing else "holds")
    parts = fails + ([("holds on " if fails else "") + "; ".join(ok)] if ok else []) + missing
    if absent:
        parts.append(f"not evaluated: {', '.join(absent)}")
    return Claim(text, status, "; ".join(parts))


def _pct(a: float, ref: float) -> str:
    return f", {(a - ref) / ref * 100:+.1f} %" if ref > 0 else ""
