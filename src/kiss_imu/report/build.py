"""Assemble reports/index.html and the long-form CSV rows from loaded inputs.

Every section is built under a guard: a section whose inputs are missing or malformed
says it cannot be drawn and why, and the rest of the report still builds.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from html import escape

import numpy as np

from kiss_imu.config.evaluate import ReportParams
from kiss_imu.eval.metrics import aligned_positions
from kiss_imu.report import svg
from kiss_imu.report.analysis import (BATCHES, PAPER_NAMES, REFERENCE, check_claims, holm_adjust, metric,
                                      outage_metric, paired_ttest, per_pose_ape)
from kiss_imu.report.biases import bias_rows, bias_section
from kiss_imu.report.guard import guard
from kiss_imu.report.html import Raw, missing, page, section, table
from kiss_imu.report.information import information_section, variance_factors
from kiss_imu.report.inputs import LOAD_ERRORS, DatasetInputs, RunInputs, SequenceInputs
from kiss_imu.report.labels import (edge_error_rows, label_error_rows, label_error_table, labels_section,  # noqa: F401
                                    sequence_label_errors)

log = logging.getLogger(__name__)

VARIANT_COLORS = {REFERENCE: "#d62728", "baseline": "#7f7f7f", "plain": "#ff7f0e", "gmm": "#1f77b4",
                  "adaptive": "#9467bd", "full": "#2ca02c", "supervised": "#8c564b"}
GT_COLOR = "#000000"
OUTAGE_COLOR = "#e6b000"  # the band under the trajectory stretches inside the outage spans
TABLE_METRICS = (("rpe_m", "RPE [m]"), ("ape_m", "APE [m]"))
# Table I's third column on sequences with outage spans: the outage run's APE over the poses in the spans.
OUTAGE_COLUMN = ("ape_in_outage_m", "APE in outage [m]")


@dataclass
class Report:
    html: str
    metrics_rows: list[dict] = field(default_factory=list)
    ttest_rows: list[dict] = field(default_factory=list)
    timing_rows: list[dict] = field(default_factory=list)
    run_html: str = ""  # provenance page (reports/run.html): commit, packages, stage timings
    label_rows: list[dict] = field(default_factory=list)  # reports/label_errors.csv


def _color(v: str) -> str:
    # crc32, not hash(): str hashes change from process to process (PYTHONHASHSEED), the page must not
    return VARIANT_COLORS.get(v, svg.PALETTE[zlib.crc32(v.encode()) % len(svg.PALETTE)])


def _ranks(values: list[float]) -> list[str]:
    """rank1/rank2/rank3 classes for the three smallest distinct finite values."""
    finite = sorted({round(v, 12) for v in values if np.isfinite(v)})
    out = []
    for v in values:
        r = finite.index(round(v, 12)) + 1 if np.isfinite(v) else 0
        out.append(f"rank{r}" if 1 <= r <= 3 else "")
    return out


def reference_first(variants: list[str]) -> list[str]:
    """The variants with lidar_only (the reference) first, the others in params order."""
    return [v for v in variants if v == REFERENCE] + [v for v in variants if v != REFERENCE]


def _spans(s: SequenceInputs) -> list:
    return (s.metrics or {}).get("outage_spans_s") or []


def _table_columns(s: SequenceInputs) -> list[tuple[str, Callable[[str], float]]]:
    """(header, variant -> value) of one sequence's Table I columns."""
    cols = [(label, lambda v, m=m: metric(s.metrics, v, m)) for m, label in TABLE_METRICS]
    if _spans(s):
        cols.append((OUTAGE_COLUMN[1], lambda v: outage_metric(s.metrics, v, OUTAGE_COLUMN[0])))
    return cols


def metrics_table(sequences: list[SequenceInputs], variants: list[str]) -> str:
    """Paper Table I's shape: variants as rows, sequences (RPE, APE, and the in-outage APE where the
    sequence has outage spans) as columns, best per column ranked."""
    variants = reference_first(variants)
    columns = [_table_columns(s) for s in sequences]
    top = ['<tr><th class="name" rowspan="2">variant</th><th class="name" rowspan="2">paper</th>']
    for s, cols in zip(sequences, columns):
        label = f"{s.key}" + (f" ({s.paper_name})" if s.paper_name else "")
        top.append(f'<th colspan="{len(cols)}" class="seq" data-sequence="{escape(s.key)}">{escape(label)}<br>'
                   f'<span class="role">{s.role_mark}</span></th>')
    top.append("</tr>")
    header = [label for cols in columns for label, _ in cols]
    values = [[get(v) for cols in columns for _, get in cols] for v in variants]
    cols = list(zip(*values)) if values else []
    col_ranks = [_ranks(list(c)) for c in cols]
    classes = [["", ""] + [col_ranks[c][r] for c in range(len(cols))] for r in range(len(variants))]
    rows = [[Raw(f'<span class="variant">{escape(v)}</span>'), PAPER_NAMES.get(v, "")] + values[r]
            for r, v in enumerate(variants)]
    # table() draws the second header row; the first (sequence names) is passed raw.
    body = table(["", ""] + header, rows, classes, table_id="metrics-table", name_cols=2,
                 header_rows=["".join(top)])
    # The empty first two header cells of the second row are covered by the rowspans above.
    body = body.replace('<tr><th class="name"></th><th class="name"></th>', "<tr>", 1)
    return (body + '<p class="note">Cells: green = best, light green = 2nd, yellow = 3rd in each column. '
            "RPE: mean endpoint error of 0.2 s IMU-only intervals started from ground truth (paper protocol); "
            "APE: mean position error after aligning the first pose. Variants sharing a network share RPE "
            "(gmm/full, plain/adaptive), as in the paper."
            + (" APE in outage: the LiDAR outage run's APE (same first-pose alignment, whole trajectory) over "
               "the poses inside the outage spans only: the error the outage leaves in the full trajectory "
               "(spans: the LiDAR outage section)." if any(_spans(s) for s in sequences) else "")
            + (f" {REFERENCE}: the ICP edges chained from the first node, no IMU (but for the start attitude, "
               "which APE does not see); it has no RPE (n/a), since RPE dead-reckons the IMU."
               if REFERENCE in variants else "") + "</p>")


def _has_gt(s: SequenceInputs) -> bool:
    return s.gt is not None or bool((s.metrics or {}).get("ground_truth"))


REFERENCE_TABLES = (("ape_m", "reference-table", "APE against lidar_only (variant minus lidar_only; negative: the IMU helps)"),
                    ("ape_se3_m", "reference-se3-table", "The same after SE(3) alignment (Umeyama): the trajectory's "
                     "shape, without a rotation about its start; where the first table says worse and this one does "
                     "not, the difference is the start attitude's error times the distance travelled"))


def reference_table(sequences: list[SequenceInputs], variants: list[str], name: str = "ape_m",
                    table_id: str = "reference-table", title: str = REFERENCE_TABLES[0][2]) -> str:
    """The APE `name` of every variant against lidar_only's, per sequence with ground truth (difference and ratio)."""
    seqs = [s for s in sequences if _has_gt(s)]
    others = [v for v in variants if v != REFERENCE]
    rows, classes = [], []
    for v in others:
        row, cls = [Raw(f'<span class="variant">{escape(v)}</span>')], [""]
        for s in seqs:
            a, ref = metric(s.metrics, v, name), metric(s.metrics, REFERENCE, name)
            if np.isfinite(a) and np.isfinite(ref):
                row.append(f"{a - ref:+.3f} m" + (f" ({(a - ref) / ref * 100:+.1f} %)" if ref > 0 else ""))
                cls.append("better" if a <= ref else "worse")
            else:
                row.append("n/a")
                cls.append("")
        rows.append(row)
        classes.append(cls)
    if not seqs or not rows:
        return ""
    head = ["variant"] + [f"{s.key} ({REFERENCE} " + (f"{r:.3f} m)" if np.isfinite(r) else "n/a)")
                          for s in seqs for r in [metric(s.metrics, REFERENCE, name)]]
    return f"<h4>{escape(title)}</h4>" + table(head, rows, classes, table_id=table_id)


def claims_section(sequences: list[SequenceInputs], variants: list[str], rpe_tolerance: float = 0.0) -> str:
    tbl = {s.key: {v: {m: metric(s.metrics, v, m) for m, _ in TABLE_METRICS} for v in variants} for s in sequences}
    claims = check_claims(tbl, {s.key: s.role for s in sequences}, {s.key for s in sequences if _has_gt(s)},
                          rpe_tolerance)
    items = []
    for c in claims:
        cls = {"holds": "claim-holds", "does not hold": "claim-fails"}.get(c.status, "missing")
        items.append(f'<li><span class="{cls}">{escape(c.status)}</span>: {escape(c.text)}. '
                     f"{escape(c.detail)}</li>")
    fails = [c for c in claims if c.status != "holds"]
    note = ("All expected results hold on this data." if not fails else
            "Where an expected result does not hold (or cannot be checked) the numbers above say by how much; "
            "see docs/report.md for what was found about why.")
    ref = "".join(reference_table(sequences, variants, *t) for t in REFERENCE_TABLES) if REFERENCE in variants else ""
    return f'<ul id="claims">{"".join(items)}</ul><p class="note">{escape(note)}</p>{ref}'


def outage_bands(s: SequenceInputs, t_ns: np.ndarray, xyz: np.ndarray) -> list[svg.Series]:
    """One wide translucent band per outage span (metrics.json `outage_spans_ns`) along the
    positions xyz at times t_ns that fall inside it; one legend entry for all."""
    spans = (s.metrics or {}).get("outage_spans_ns") or []
    label = "LiDAR outage"
    bands: list[svg.Series] = []
    for a, b in spans:
        inside = (t_ns >= a) & (t_ns < b)
        if inside.any():
            bands.append(svg.Series(label, xyz[inside, 0], xyz[inside, 1], OUTAGE_COLOR, band=True,
                                    legend=not bands, mark="outage-span"))
    return bands


def _trajectory_figure(s: SequenceInputs, params: ReportParams, max_diff_s: float, outage: bool = False) -> str:
    trajs = s.outage_trajectories if outage else s.trajectories
    if not trajs:
        raise KeyError(f"no trajectories in the evaluation output of {s.key}")
    # With ground truth, estimates are shown as APE sees them (first pose aligned); without,
    # in the PGO's own world frame. The outage spans are marked along the ground truth (else
    # along the first estimate), under the lines.
    ref = s.gt if s.gt is not None else next(iter(trajs.values()))
    series = outage_bands(s, ref.t_ns, ref.xyz)
    if s.gt is not None:
        series.append(svg.Series("ground truth", s.gt.xyz[:, 0], s.gt.xyz[:, 1], GT_COLOR))
    for v, t in trajs.items():
        xyz = aligned_positions(s.gt, t, "origin", max_diff_s) if s.gt is not None else t.xyz
        series.append(svg.Series(v, xyz[:, 0], xyz[:, 1], _color(v), dashed=(v == "baseline")))
    kind = "outage" if outage else "trajectory"
    return svg.line_chart(series, f"{s.key}: top-down {'(LiDAR outage) ' if outage else ''}trajectories",
                          "x [m]", "y [m]", f"{kind}-{s.key}", equal_aspect=True, max_points=params.max_plot_points)


def _pose_errors(s: SequenceInputs, variants: list[str], max_diff_s: float):
    if s.gt is None:
        raise KeyError(f"no ground truth for {s.key}")
    errs = per_pose_ape(s.gt, {v: s.trajectories[v] for v in variants if v in s.trajectories}, max_diff_s)
    if not errs:
        raise KeyError(f"no trajectories for {s.key}")
    return errs


@dataclass(frozen=True)
class SequenceTests:
    errors: dict  # variant -> PoseErrors
    tests: list  # PairedTest per present pair of ttest_pairs
    p_holm: list  # their Holm-adjusted p over every test of the report


def all_tests(sequences: list[SequenceInputs], variants: list[str], params: ReportParams,
              max_diff_s: float) -> dict[str, SequenceTests]:
    """The paired tests of every sequence that has what they need, with p adjusted over all of them
    at once (a sequence without them is left out here; its box plot's guard says why)."""
    found = {}
    for s in sequences:
        try:
            errs = _pose_errors(s, variants, max_diff_s)
            found[s.key] = (errs, [t for a, b in params.ttest_pairs if (t := paired_ttest(errs, a, b)) is not None])
        except LOAD_ERRORS + (ArithmeticError, IndexError) as exc:
            log.warning("report: no paired tests on %s: %s", s.key, exc)
    adjusted = iter(holm_adjust([t.p_value for _, tests in found.values() for t in tests]))
    return {k: SequenceTests(errs, tests, [float(next(adjusted)) for _ in tests]) for k, (errs, tests) in found.items()}


def sequence_section(s: SequenceInputs, variants: list[str], params: ReportParams, max_diff_s: float,
                     ttest_rows: list[dict], tests: dict[str, SequenceTests]) -> str:
    parts = [f"<h3>{escape(s.key)} ({s.role_mark}{', ' + escape(s.paper_name) if s.paper_name else ''})</h3>"]
    figs = [guard(f"trajectory figure of {s.key}", lambda: _trajectory_figure(s, params, max_diff_s))]
    m = sum(1 for st in tests.values() for p in st.p_holm if np.isfinite(p))  # the family Holm adjusts over

    def box() -> str:
        st = tests.get(s.key)
        errs = st.errors if st is not None else _pose_errors(s, variants, max_diff_s)
        fig = svg.box_plot([(v, e.errors) for v, e in errs.items()], f"{s.key}: APE per pose",
                           "position error [m]", f"box-{s.key}", [_color(v) for v in errs])
        rows = []
        for t, p_holm in zip(st.tests, st.p_holm) if st is not None else ():
            sig = "yes" if np.isfinite(p_holm) and p_holm < params.significance else "no"
            rows.append([f"{t.a} vs {t.b}", t.n, f"{t.blocks} x {t.block}", t.mean_diff, t.p_value, p_holm, sig])
            ttest_rows.append({"sequence": s.key, "role": s.role, "a": t.a, "b": t.b, "n": t.n, "blocks": t.blocks,
                               "block_poses": t.block, "mean_diff_m": t.mean_diff, "p_value": t.p_value,
                               "p_holm": p_holm})
        tt = table(["pair", "poses", "blocks x poses", "mean(APE a - APE b) [m]", "p (t-test on block means)",
                    f"p, Holm over the report's {m} tests", f"Holm p < {params.significance}"], rows) if rows else \
            '<p class="note">no variant pair of ttest_pairs is present</p>'
        if rows:
            tt += (f'<p class="note">The poses are cut into {BATCHES} consecutive batches (a count fixed in advance, '
                   'not read from the data), and their mean APE differences are t-tested: neighbouring poses are far '
                   'from independent. The test holds its 5 % level for short correlations and rejects a true null '
                   'about 10 % of the time when the difference drifts as slowly as it does along these '
                   'trajectories (docs/report.md). Significance reads the Holm-adjusted p: with this many tests an '
                   'unadjusted level would find differences by chance alone.</p>')
        return fig + tt
    figs.append(guard(f"APE box plot of {s.key}", box))
    parts.append('<div class="figures">' + "".join(figs) + "</div>")
    return "\n".join(parts)


def outage_section(sequences: list[SequenceInputs], variants: list[str], params: ReportParams,
                   max_diff_s: float) -> str:
    out = []
    for s in sequences:
        spans = _spans(s)
        if not spans:
            continue
        rows = []
        for v in variants:
            o = ((s.metrics or {}).get("variants", {}).get(v, {}) or {}).get("outage") or {}
            # A metric is null where no pose falls inside a span: one cell reads n/a, not the section.
            rows.append([v, metric(s.metrics, v, "ape_m"), *(outage_metric(s.metrics, v, k) for k in
                                                              ("ape_m", "ape_in_outage_m", "drift_in_outage_m",
                                                               "lidar_drift_in_outage_m")),
                         o.get("icp_edges_withheld", "n/a")])
        span_txt = ", ".join(f"{a:.3f}-{a + d:.3f} s" for a, d in spans)
        out.append(f"<h3>{escape(s.key)}: ICP edges withheld during {escape(span_txt)}</h3>")
        out.append(f'<p class="note outage-source" data-sequence="{escape(s.key)}">'
                   f"{escape(span_source(s.metrics))}</p>")
        out.append(table(["variant", "APE nominal [m]", "APE with outage [m]", "mean error inside outage [m]",
                          "drift since the span's entry [m]", "drift against the LiDAR [m]", "ICP edges withheld"],
                         rows))
        out.append('<p class="note">Drift since the span\'s entry: the position error of the motion since '
                   "the last pose before each span (both trajectories in that pose's frame), averaged over the "
                   "poses inside: what the IMU bridged, without the error the trajectory carried in. Drift "
                   "against the LiDAR: the same, with the withheld ICP edges chained as the reference instead of "
                   "the ground truth, so it exists for every recording; it also counts the ICP chain's own error "
                   "over the span.</p>")
        bridge = ((((s.metrics or {}).get("variants", {}).get(REFERENCE, {}) or {}).get("outage") or {})
                  .get("bridge") or {})
        if bridge:
            out.append(f'<p class="note">{REFERENCE} has no LiDAR in the span and no IMU: its '
                       f'{escape(str(bridge.get("edges_bridged", "?")))} withheld edges are bridged at the constant '
                       "velocity of the last edge before each span (KISS-ICP's motion model), not measured.</p>")
        out.append(guard(f"outage trajectories of {s.key}",
                          lambda s=s: _trajectory_figure(s, params, max_diff_s, outage=True)))
    if not out:
        return missing("The outage scenario", "no sequence has outage spans (none in sequences.<key>.outages, and "
                       "evaluate.auto_outages places none: no test sequence, or spans: 0) or no evaluation has run yet")
    return "\n".join(out) + ('<p class="note">Seconds after the sequence\'s first IMU sample. Shaded in the '
                            "trajectory figures. Mean error inside outage: Table I's APE in outage.</p>")


def span_source(m: dict) -> str:
    """Where a sequence's outage spans come from, as metrics.json records it."""
    src, rule = m.get("outage_source"), m.get("outage_rule") or {}
    if src == "auto":
        spans = m.get("outage_spans_s") or [[0.0, float("nan")]]
        shrunk = (f" This sequence is too short for {rule.get('duration_s')} s spans: shrunk to "
                  f"{spans[0][1]:.3f} s, so its in-outage APE is not comparable with the other sequences'."
                  if rule.get("shrunk") else "")
        return (f"Spans placed by rule (evaluate.auto_outages: {rule.get('spans')} spans of "
                f"{rule.get('duration_s')} s on every test sequence without explicit spans): "
                f"{rule.get('placement', '')}; pgo.init_duration = {rule.get('init_duration_s')} s.{shrunk}")
    if src == "explicit":
        return "Spans given explicitly in sequences.<key>.outages."
    return "Spans of unknown origin (metrics.json from an older evaluate: no outage_source)."


def dataset_section(d: DatasetInputs, sequences: list[SequenceInputs], variants: list[str]) -> str:
    parts = [f"<h3>{escape(d.name)}{' (' + escape(d.paper_name) + ')' if d.paper_name else ''}</h3>"]
    figs = []

    def occupancy() -> str:
        if d.occupancy is None:
            raise KeyError(d.problems.get("GMM occupancy", "not loaded"))
        occ = d.occupancy
        return svg.bar_chart([str(c) for c in occ["component"]],
                             [("before balancing", occ["raw_share"].to_numpy()),
                              ("after balancing", occ["balanced_share"].to_numpy())],
                             f"{d.name}: GMM component occupancy", "share of windows", f"gmm-occupancy-{d.name}",
                             xlabel="component")

    def bic() -> str:
        if d.bic is None:
            raise KeyError(d.problems.get("BIC curve", "not loaded"))
        b = d.bic.sort_values("k")
        # The gmm stage marks the K it used: the BIC minimum among the eligible fits (too-small
        # components are not eligible), which need not be the overall minimum of the curve.
        label = ", ".join(str(int(k)) for k in b.loc[b["chosen"].astype(bool), "k"]) or "?"
        return svg.line_chart([svg.Series("BIC", b["k"].to_numpy(), b["bic"].to_numpy())],
                              f"{d.name}: BIC over the number of components (chosen: {label})",
                              "components G", "BIC", f"gmm-bic-{d.name}")

    def motion() -> str:
        if d.motion is None:
            raise KeyError(d.problems.get("motion distances", "not loaded"))
        seqs = d.motion["sequences"]
        names = list(seqs)
        vals = np.array([float(seqs[n].get("wasserstein_overall", np.nan)) for n in names])
        roles = [seqs[n].get("role", "") for n in names]
        return svg.bar_chart([f"{n} ({'seen' if r == 'train' else 'unseen'})" for n, r in zip(names, roles)],
                             [("Wasserstein distance to training motion", vals)],
                             f"{d.name}: motion distribution distance", "distance (standardised)",
                             f"motion-{d.name}")

    figs += [guard(f"GMM occupancy of {d.name}", occupancy), guard(f"BIC curve of {d.name}", bic),
             guard(f"motion distances of {d.name}", motion)]
    for v in variants:
        if v not in d.curves:
            reason = d.problems.get(f"training curves {v}")
            if reason:
                figs.append(missing(f"training curves of {d.name}/{v}", reason))
            continue

        def curves(v=v) -> str:
            c = d.curves[v]
            cols = [k for k in c.columns if k.endswith("loss")]
            if not cols:
                raise KeyError(f"curves.csv of {v} has no *loss column; it has {list(c.columns)}")
            x = c["epoch"].to_numpy(np.float64)
            vals = [c[k].to_numpy(np.float64) for k in cols]
            positive = all((y[np.isfinite(y)] > 0).all() for y in vals)
            return svg.line_chart([svg.Series(k, x, y) for k, y in zip(cols, vals)],
                                  f"{d.name}/{v}: training curves", "epoch",
                                  "loss (log)" if positive else "loss", f"curves-{d.name}-{v}", log_y=positive)
        figs.append(guard(f"training curves of {d.name}/{v}", curves))
    parts.append('<div class="figures">' + "".join(figs) + "</div>")
    return "\n".join(parts)


def metadata_section(run: RunInputs) -> str:
    """The params this page was built from. The run's provenance (commit, package versions, stage
    wall times) goes to run.html instead: it changes from run to run, and this page is a DVC output
    whose hash must depend on params and data only (a fresh clone's run then rewrites the same
    dvc.lock)."""
    parts = ['<p>Commit, package versions and stage timings of the run that wrote this page: '
             '<a href="run.html">run.html</a> (and timings.csv).</p>']
    if run.params_text:
        parts.append(f"<h3>params.yaml</h3><pre>{escape(run.params_text)}</pre>")
    else:
        parts.append(missing("params.yaml", run.problems.get("params", "empty")))
    return "\n".join(parts)


def provenance_page(title: str, run: RunInputs) -> str:
    """run.html: what made this run (not a DVC output; differs between identical runs)."""
    parts = [f"<p>git commit: <code>{escape(run.commit)}</code></p>",
             table(["package", "version"], sorted(run.packages.items()), table_id="packages")]
    if run.timings:
        parts.append(table(["stage", "seconds"], [[t["stage"], t["seconds"]] for t in run.timings],
                           table_id="timings"))
        total = sum(t["seconds"] for t in run.timings)
        parts.append(f'<p class="note">sum of stage times: {total:.1f} s</p>')
    else:
        parts.append(missing("The stage timing table", run.problems.get("timings", "no reports/timings/*.json yet")))
    return page(f"{title}: run", section("Run provenance", "\n".join(parts), "provenance"))


def long_rows(sequences: list[SequenceInputs]) -> list[dict]:
    """Every metric in long form: sequence, role, variant, metric, value (sorted, NaN kept as empty)."""
    rows = []
    for s in sequences:
        for v, entry in sorted(((s.metrics or {}).get("variants") or {}).items()):
            for m, val in sorted((entry.get("metrics") or {}).items()):
                rows.append({"sequence": s.key, "role": s.role, "variant": v, "metric": m, "value": val})
            for m, val in sorted(((entry.get("outage") or {}).get("metrics") or {}).items()):
                rows.append({"sequence": s.key, "role": s.role, "variant": v, "metric": f"outage_{m}", "value": val})
            for g, val in sorted(variance_factors(s, v).items()):  # the graph's ICP information scale per group
                rows.append({"sequence": s.key, "role": s.role, "variant": v, "metric": f"variance_scale_{g}",
                             "value": val})
        rows.extend(edge_error_rows(s))
        rows.extend(bias_rows(s))
    return rows


def build_report(sequences: list[SequenceInputs], datasets: list[DatasetInputs], run: RunInputs,
                 variants: list[str], params: ReportParams, max_diff_s: float = 0.01,
                 labels_source: str = "") -> Report:
    variants = reference_first(variants)
    label_rows: list[dict] = []  # filled under the section's guard: a failure empties the CSV too

    def labels_part() -> str:
        label_rows.extend(label_error_rows(sequences, labels_source))
        return label_error_table(label_rows, labels_source) + labels_section(sequences, labels_source)

    ttest_rows: list[dict] = []
    tests = all_tests(sequences, variants, params, max_diff_s)
    body = []
    problems = {f"{s.key}: {k}": v for s in sequences for k, v in s.problems.items()}
    body.append(section("Results (paper Table I)",
                        guard("The metrics table", lambda: metrics_table(sequences, variants))
                        + "<h3>Expected results, checked on this data</h3>"
                        + guard("The claims check", lambda: claims_section(sequences, variants, params.rpe_tolerance)),
                        "results"))
    body.append(section("Trajectories and APE per sequence (paper Fig. 9)",
                        "\n".join(sequence_section(s, variants, params, max_diff_s, ttest_rows, tests) for s in sequences)
                        or missing("Per-sequence figures", "no sequences in params"), "sequences"))
    body.append(section("LiDAR outage scenario",
                        guard("The outage scenario", lambda: outage_section(sequences, variants, params, max_diff_s)),
                        "outage"))
    body.append(section("Motion analysis and training",
                        "\n".join(guard(f"dataset {d.name}", lambda d=d: dataset_section(d, sequences, variants))
                                  for d in datasets) or missing("Dataset figures", "no datasets"), "datasets"))
    body.append(section("Pseudo-labels", guard("The pseudo-label section", labels_part), "labels"))
    body.append(section("IMU bias estimates (pgo stage)",
                        guard("The IMU bias section", lambda: bias_section(sequences, params)), "biases"))
    body.append(section("ICP information per recording",
                        guard("The information section", lambda: information_section(sequences)), "information"))
    body.append(section("Run metadata", metadata_section(run), "metadata"))
    if problems:
        body.append(section("Missing inputs", table(["piece", "why"], sorted(problems.items())), "missing"))
    return Report(page(params.title, "\n".join(body)), long_rows(sequences), ttest_rows, list(run.timings),
                  provenance_page(params.title, run), label_rows)
