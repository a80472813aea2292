"""The IMU bias section: the pgo stage's bias estimate per node against the simulator's truth,
the end-of-sequence gyro bias claim, and its metrics.csv rows."""

from __future__ import annotations

from dataclasses import dataclass
from html import escape

import numpy as np

from kiss_imu.config.evaluate import ReportParams
from kiss_imu.io.bias_truth import ACCEL_BIAS_COLUMNS, GYRO_BIAS_COLUMNS
from kiss_imu.report import svg
from kiss_imu.report.guard import guard
from kiss_imu.report.html import missing
from kiss_imu.report.inputs import LOAD_ERRORS, SequenceInputs

__all__ = ["BiasCheck", "bias_check", "bias_check_line", "bias_rows", "bias_section", "GYRO_BIAS_CLAIM"]

AXIS_COLORS = ("#d62728", "#2ca02c", "#1f77b4")  # x, y, z
# The project's claim: the pgo stage's end-of-sequence gyro bias error is under this share of the true turn-on bias.
GYRO_BIAS_CLAIM = 0.20
MRAD = 1e3  # rad/s -> mrad/s, the unit the gyro bias is shown in
BIAS_FIGURE_SIZE, BIAS_LEGEND_WIDTH = (470, 300), 90


@dataclass
class BiasCheck:
    """A sequence's pgo bias estimate at its last node, against the simulator's truth where there is one.
    Gyro in rad/s, accelerometer in m/s^2; each `*_end` is (bgx, bgy, bgz, bax, bay, baz)."""
    nodes: int
    duration_s: float  # last node minus first node
    est_end: np.ndarray
    true_end: np.ndarray | None = None  # truth interpolated at the last node's time
    true_turn_on: np.ndarray | None = None  # truth's first sample (the turn-on bias)
    note: str = ""  # why there is no comparison, when there is none

    def _err(self, sl: slice) -> tuple[float, float]:
        if self.true_end is None or self.true_turn_on is None:
            return float("nan"), float("nan")
        return (float(np.linalg.norm(self.est_end[sl] - self.true_end[sl])),
                float(np.linalg.norm(self.true_turn_on[sl])))

    @property
    def gyro(self) -> tuple[float, float, float]:
        """|b_est - b_true| at the end, |b_true(t0)|, and their ratio (NaN where undefined)."""
        err, ref = self._err(slice(0, 3))
        return err, ref, err / ref if ref > 0 else float("nan")

    @property
    def accel(self) -> tuple[float, float, float]:
        err, ref = self._err(slice(3, 6))
        return err, ref, err / ref if ref > 0 else float("nan")


def bias_check(s: SequenceInputs) -> BiasCheck:
    nodes = s.pgo_biases
    if nodes is None:
        raise KeyError(s.problems.get("pgo biases", "the pgo node table was not loaded"))
    if nodes.empty:
        raise KeyError(f"the pgo node table of {s.key} has no nodes")
    cols = GYRO_BIAS_COLUMNS + ACCEL_BIAS_COLUMNS
    t = nodes["t_ns"].to_numpy(np.int64)
    c = BiasCheck(len(nodes), (t[-1] - t[0]) * 1e-9, nodes[cols].to_numpy(np.float64)[-1])
    truth = s.bias_truth
    if truth is None:
        c.note = "no ground truth" + (f" ({s.problems['true biases']})" if "true biases" in s.problems else "")
        return c
    tt = truth["t_ns"].to_numpy(np.int64)
    if truth.empty or not tt[0] <= t[-1] <= tt[-1]:
        c.note = "no ground truth at the last node (truth.parquet does not cover its time)"
        return c
    # relative float seconds: absolute int64 ns lose precision as float64
    rel = (tt - tt[0]) * 1e-9
    vals = truth[cols].to_numpy(np.float64)
    c.true_end = np.array([np.interp((t[-1] - tt[0]) * 1e-9, rel, vals[:, i]) for i in range(6)])
    c.true_turn_on = vals[0]
    return c


def _bias_figure(s: SequenceInputs, which: str, params: ReportParams) -> str:
    nodes, truth = s.pgo_biases, s.bias_truth
    cols, scale, unit, name = ((GYRO_BIAS_COLUMNS, MRAD, "mrad/s", "gyro") if which == "gyro" else
                               (ACCEL_BIAS_COLUMNS, 1.0, "m/s^2", "accelerometer"))
    t0, t1 = int(nodes["t_ns"].iloc[0]), int(nodes["t_ns"].iloc[-1])
    x = (nodes["t_ns"].to_numpy(np.int64) - t0) * 1e-9
    series = [svg.Series(a[-1], x, nodes[a].to_numpy(np.float64) * scale, color)
              for a, color in zip(cols, AXIS_COLORS)]
    if truth is not None:
        tt = truth["t_ns"].to_numpy(np.int64)
        keep = (tt >= t0) & (tt <= t1)  # the truth over the nodes' span: the x axis is the graph's
        series += [svg.Series(f"{a[-1]} true", (tt[keep] - t0) * 1e-9, truth[a].to_numpy(np.float64)[keep] * scale,
                              color, dashed=True) for a, color in zip(cols, AXIS_COLORS)]
    return svg.line_chart(series, f"{s.key}: {name} bias", "time from first node [s]", f"{name} bias [{unit}]",
                          f"bias-{which}-{s.key}", max_points=params.max_plot_points, size=BIAS_FIGURE_SIZE,
                          legend_width=BIAS_LEGEND_WIDTH)


def bias_check_line(s: SequenceInputs, c: BiasCheck) -> str:
    head = f'<p class="bias-check" data-sequence="{escape(s.key)}">{escape(s.key)}: '
    if c.true_end is None:
        return head + f"{escape(c.note)}.</p>"
    err, ref, ratio = c.gyro
    if not np.isfinite(ratio):
        verdict = ('<span class="missing">cannot be checked</span> (the true turn-on bias is zero: an ideal IMU)'
                   if ref == 0 else '<span class="missing">cannot be checked</span> (non-finite estimate)')
        pct = "n/a"
    else:
        ok = ratio < GYRO_BIAS_CLAIM
        verdict = (f'<span class="{"claim-holds" if ok else "claim-fails"}">{"holds" if ok else "does not hold"}'
                   f"</span> (claim: under {GYRO_BIAS_CLAIM * 100:.0f} %)")
        pct = f"{ratio * 100:.1f} %"
    aerr, aref, aratio = c.accel
    accel = (f"; accelerometer |b_est - b_true| = {aerr:.4f} m/s^2 against |b_true(t0)| = {aref:.4f} m/s^2"
             + (f" ({aratio * 100:.1f} %, no claim)" if np.isfinite(aratio) else ""))
    return (head + f"end-of-sequence gyro bias error |b_est - b_true| = {err * MRAD:.4f} mrad/s against the true "
            f"turn-on bias |b_true(t0)| = {ref * MRAD:.4f} mrad/s: <b>{pct}</b>, {verdict}{escape(accel)}.</p>")


def bias_section(sequences: list[SequenceInputs], params: ReportParams) -> str:
    out = []
    for s in sequences:
        out.append(f"<h3>{escape(s.key)} ({s.role_mark})</h3>")
        try:
            c = bias_check(s)
        except LOAD_ERRORS as exc:
            out.append(missing(f"IMU bias figures of {s.key}", str(exc)))
            continue
        figs = [guard(f"{which} bias figure of {s.key}", lambda w=which: _bias_figure(s, w, params))
                for which in ("gyro", "accel")]
        out.append('<div class="figures">' + "".join(figs) + "</div>")
        out.append(bias_check_line(s, c))
    if not out:
        return missing("The IMU bias section", "no sequences in params")
    return ("\n".join(out) + '<p class="note">Solid: the pgo stage\'s bias estimate per node (raw IMU, fixed '
            "weights); dashed, same colour: the simulator's true bias as a bias state sees it, the additive bias "
            "(its truth.parquet) plus what the unit reads at rest in the recording's mean attitude: "
            "the gyro's g-sensitivity and the accelerometer's scale and misalignment acting on gravity (its sim.json), "
            "which no estimator can tell from a bias while the attitude holds; extract copies it into "
            "bias_truth.parquet. "
            "Gyro bias in mrad/s (1 mrad/s = 0.0573 deg/s). The end-of-sequence error is the vector norm over the "
            "three axes at the last node, against the norm of the true bias at the first IMU sample.</p>")


def bias_rows(s: SequenceInputs) -> list[dict]:
    """metrics.csv rows (variant `pgo`): the end-of-sequence bias estimate and, where the simulator's
    truth exists, the true values and errors; SI units (rad/s, m/s^2), the ratio in percent."""
    try:
        c = bias_check(s)
    except LOAD_ERRORS:
        return []  # the section says why
    units = ["rad_s"] * 3 + ["m_s2"] * 3
    cols = GYRO_BIAS_COLUMNS + ACCEL_BIAS_COLUMNS
    vals = [(f"{col}_end_{u}", v) for col, u, v in zip(cols, units, c.est_end)]
    if c.true_end is not None:
        g, a = c.gyro, c.accel
        vals += [(f"true_{col}_end_{u}", v) for col, u, v in zip(cols, units, c.true_end)]
        vals += [("true_bg_turn_on_norm_rad_s", g[1]), ("gyro_bias_err_end_rad_s", g[0]),
                 ("gyro_bias_err_pct", g[2] * 100), ("true_ba_turn_on_norm_m_s2", a[1]),
                 ("accel_bias_err_end_m_s2", a[0])]
    return [{"sequence": s.key, "role": s.role, "variant": "pgo", "metric": m, "value": float(v)} for m, v in vals]
