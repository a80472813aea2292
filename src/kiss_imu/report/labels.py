"""The report's pseudo-label section: which source each label took, and, where ground truth
exists, each source's per-edge error (kiss_imu.labels.label_errors, one implementation)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kiss_imu.labels.metrics import ERROR_SOURCES, label_error_stats
from kiss_imu.report import svg
from kiss_imu.report.html import Raw, missing, table
from kiss_imu.report.inputs import LOAD_ERRORS, SequenceInputs

EDGE_SOURCES = {"icp": "icp_edges", "pgo": "pgo_edges", "label": "pseudo_labels"}
# reports/label_errors.csv: one row per training sequence (m, rad).
LABEL_ERROR_COLUMNS = ("sequence", "dataset", "role", "labels_source", "edges", "pgo_share") + tuple(
    f"err_{k}_{n}_{stat}_{u}" for k, u in (("t", "m"), ("r", "rad")) for n in ERROR_SOURCES
    for stat in ("median", "mean"))
SOURCE_NAMES = {"icp": "ICP", "pgo": "PGO", "label": "label"}


def sequence_label_errors(s: SequenceInputs) -> pd.DataFrame:
    """kiss_imu.labels.label_errors on the sequence's valid labels inside the ground truth's span."""
    from kiss_imu.labels import label_errors

    lab = s.labels[s.labels["valid"].astype(bool)]
    lab = lab[(lab["t_i_ns"] >= s.gt.t_ns[0]) & (lab["t_j_ns"] <= s.gt.t_ns[-1])]
    gt = pd.DataFrame({"t_ns": s.gt.t_ns, **{c: s.gt.xyz[:, i] for i, c in enumerate("xyz")},
                       **{c: s.gt.quat[:, i] for i, c in enumerate(("qx", "qy", "qz", "qw"))}})
    return label_errors(lab, gt)


def label_error_rows(sequences: list[SequenceInputs], labels_source: str = "") -> list[dict]:
    """Per training sequence with labels and ground truth: label_error_stats over its valid labels.
    Test sequences are left out: no model trains on their labels. A sequence whose errors cannot be
    computed is left out too (labels_section's table says why)."""
    rows = []
    for s in sequences:
        if s.role != "train" or s.labels is None or s.gt is None or s.labels.empty:
            continue
        try:
            err = sequence_label_errors(s)
        except LOAD_ERRORS:
            continue
        if err.empty:
            continue
        rows.append({"sequence": s.key, "dataset": s.dataset, "role": s.role, "labels_source": labels_source,
                     **label_error_stats(err)})
    return rows


def label_error_table(rows: list[dict], labels_source: str = "") -> str:
    """The label-error table: translation [cm] and rotation [deg], median then mean, per source."""
    if not rows:
        return missing("The label-error table", "no training sequence has both pseudo-labels and ground truth")
    cols = [(k, stat, n) for k in ("t", "r") for stat in ("median", "mean") for n in ERROR_SOURCES]
    scale = {"t": 100.0, "r": float(np.degrees(1.0))}
    unit = {"t": "m", "r": "rad"}
    top = ('<tr><th colspan="3"></th><th colspan="6">translation error [cm]</th>'
           '<th colspan="6">rotation error [deg]</th></tr>')
    header = ["sequence", "edges", "PGO share"] + [f"{SOURCE_NAMES[n]} {stat}" for _, stat, n in cols]
    body = [[r["sequence"], r["edges"], r["pgo_share"]]
            + [r[f"err_{k}_{n}_{stat}_{unit[k]}"] * scale[k] for k, stat, n in cols] for r in rows]
    how = f" (labels.source: {labels_source})" if labels_source else ""
    note = ('<p class="note">Per-edge error against the ground truth\'s relative pose of the ICP edge, the PGO '
            f"relative pose and the label each edge took{how}, over the valid labels inside the ground truth; "
            "PGO share: of those labels. With train.refresh_every &gt; 0 training replaces these labels "
            "with refreshed ones. reports/label_errors.csv has the same numbers in m and rad.</p>")
    return table(header, body, table_id="label-errors", header_rows=[Raw(top)]) + note


def labels_section(sequences: list[SequenceInputs], labels_source: str = "") -> str:
    rows, shares_icp, shares_pgo, names = [], [], [], []
    for s in sequences:
        role = "seen" if s.seen else "unseen"
        if s.labels is None:
            rows.append([s.key, role, "n/a", "n/a", "n/a", "n/a", "n/a", s.problems.get("labels", "not loaded")])
            continue
        lab = s.labels
        n = len(lab)
        icp = float((lab["source"] == "icp").mean()) if n else float("nan")
        err_icp = err_pgo = rot = float("nan")
        note = ""
        if s.gt is not None:
            try:
                e = sequence_label_errors(s)
                src = e["source"].astype(str)
                err_icp = float(e.loc[src == "icp", "err_t_label"].mean())
                err_pgo = float(e.loc[src == "pgo", "err_t_label"].mean())
                rot = float(np.degrees(e["err_r_label"].mean()))
            except LOAD_ERRORS as exc:
                note = f"label error: {exc}"
        else:
            note = "no ground truth: label error unknown"
        rows.append([s.key, role, n, icp, err_icp, err_pgo, rot, note])
        names.append(s.key)
        shares_icp.append(icp)
        shares_pgo.append(1 - icp)
    tbl = table(["sequence", "role", "labels", "ICP share", "ICP label error [m]", "PGO label error [m]",
                 "rotation error [deg]", "note"], rows, table_id="labels-table")
    rule = {"pgo": "PGO on every edge (labels.source: pgo)", "icp": "ICP on every edge (labels.source: icp)"}.get(
        labels_source, "ICP where its overlap leads PGO's by labels.selection_z standard errors, else PGO")
    fig = (svg.bar_chart(names, [("ICP", np.array(shares_icp)), ("PGO", np.array(shares_pgo))],
                         f"Pseudo-label source ({rule})", "share of edges", "label-shares")
           if names else missing("The label-source figure", "no pseudo-labels were loaded"))
    return tbl + fig + ('<p class="note">Label error: chosen relative pose of each edge against the ground '
                        "truth's relative pose (translation norm; mean rotation angle).</p>")


def edge_error_rows(s: SequenceInputs) -> list[dict]:
    """Per-edge error of the ICP, PGO and selected relative poses against ground truth
    (median and 95th percentile), and the share of labels taken from PGO."""
    if s.labels is None or s.gt is None or s.labels.empty:
        return []
    err = sequence_label_errors(s)
    if err.empty:
        return []
    rows = []
    for name, variant in EDGE_SOURCES.items():
        for kind, unit in (("t", "m"), ("r", "rad")):
            if f"err_{kind}_{name}" not in err:
                continue
            e = err[f"err_{kind}_{name}"].to_numpy(np.float64)
            e = e[np.isfinite(e)]
            if len(e) == 0:
                continue
            what = "trans" if kind == "t" else "rot"
            for stat, val in (("median", np.median(e)), ("p95", np.percentile(e, 95))):
                rows.append({"sequence": s.key, "role": s.role, "variant": variant,
                             "metric": f"edge_{what}_{stat}_{unit}", "value": float(val)})
    rows.append({"sequence": s.key, "role": s.role, "variant": "pseudo_labels", "metric": "pgo_share",
                 "value": float((err["source"].astype(str) == "pgo").mean())})
    return rows
