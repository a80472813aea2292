"""Inline SVG charts drawn by hand: line charts (trajectories, curves), box plots, bar charts.

No plotting library and no external resources: every figure is an <svg class="figure">
string that the HTML page embeds. Numbers are printed with fixed precision so the same
data give byte-identical output.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

import numpy as np

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")
WIDTH, HEIGHT = 640, 400
MARGIN = dict(left=70, right=160, top=36, bottom=50)
BAND_WIDTH, BAND_OPACITY = 10, 0.45  # Series.band: stroke width in pixels and opacity


@dataclass(frozen=True)
class Series:
    label: str
    x: np.ndarray
    y: np.ndarray
    color: str | None = None
    dashed: bool = False
    band: bool = False  # drawn wide and translucent under the lines (a highlighted stretch, e.g. an outage span)
    legend: bool = True  # False: shares the legend entry of an earlier series of the same label
    mark: str = ""  # data-mark attribute of its polylines, so a reader (or test) can find them


def _f(v: float) -> str:
    return f"{v:.2f}"


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """Round tick values covering [lo, hi] (1, 2, 5 x 10^k steps)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return [0.0]
    if hi <= lo:
        hi = lo + (abs(lo) if lo else 1.0)
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = []
    v = first
    while v <= hi + 1e-9 * step:
        ticks.append(0.0 if abs(v) < 1e-12 * step else v)
        v += step
    return ticks


def _tick_label(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-3:
        return f"{v:.1e}"
    return f"{v:.4g}"


class _Axes:
    def __init__(self, xlim, ylim, title: str, xlabel: str, ylabel: str, fig_id: str, log_y: bool = False,
                 size: tuple[int, int] = (WIDTH, HEIGHT), legend_width: int = MARGIN["right"]):
        self.x0, self.x1 = xlim
        self.y0, self.y1 = ylim
        self.log_y = log_y
        self.width, self.height = size
        self.left, self.top = MARGIN["left"], MARGIN["top"]
        self.w = self.width - MARGIN["left"] - legend_width
        self.h = self.height - MARGIN["top"] - MARGIN["bottom"]
        W, H = self.width, self.height
        self.parts: list[str] = [
            f'<svg class="figure" data-figure="{escape(fig_id)}" xmlns="http://www.w3.org/2000/svg" '
            f'width="{W}" height="{H}" viewBox="0 0 {W} {H}" role="img">',
            f"<title>{escape(title)}</title>",
            f'<rect x="0" y="0" width="{W}" height="{H}" fill="#ffffff"/>',
            f'<text x="{W / 2:.1f}" y="20" text-anchor="middle" font-size="{14 if W >= WIDTH else 12}" '
            f'font-weight="bold">{escape(title)}</text>',
        ]
        self.xlabel, self.ylabel = xlabel, ylabel
        self.legend: list[tuple[str, str, bool, str]] = []

    def px(self, x):
        span = (self.x1 - self.x0) or 1.0
        return self.left + (np.asarray(x, dtype=np.float64) - self.x0) / span * self.w

    def py(self, y):
        y = np.asarray(y, dtype=np.float64)
        lo, hi = self.y0, self.y1
        if self.log_y:
            y, lo, hi = np.log10(y), math.log10(lo), math.log10(hi)
        span = (hi - lo) or 1.0
        return self.top + self.h - (y - lo) / span * self.h

    def frame(self, xticks: Sequence[float] | None = None, xticklabels: Sequence[str] | None = None) -> None:
        p = self.parts
        p.append(f'<rect x="{self.left}" y="{self.top}" width="{self.w}" height="{self.h}" '
                 f'fill="none" stroke="#444" stroke-width="1"/>')
        yt = ([10.0 ** e for e in range(math.floor(math.log10(self.y0)), math.ceil(math.log10(self.y1)) + 1)]
              if self.log_y else nice_ticks(self.y0, self.y1))
        for v in yt:
            if not (self.y0 - 1e-12 <= v <= self.y1 + 1e-12):
                continue
            y = float(self.py(v))
            p.append(f'<line x1="{self.left}" y1="{_f(y)}" x2="{self.left + self.w}" y2="{_f(y)}" stroke="#e5e5e5"/>')
            p.append(f'<text x="{self.left - 6}" y="{_f(y + 4)}" text-anchor="end" font-size="11">{_tick_label(v)}</text>')
        if xticks is None:
            xticks = [v for v in nice_ticks(self.x0, self.x1) if self.x0 - 1e-12 <= v <= self.x1 + 1e-12]
            xticklabels = [_tick_label(v) for v in xticks]
        for v, lab in zip(xticks, xticklabels or []):
            x = float(self.px(v))
            p.append(f'<line x1="{_f(x)}" y1="{self.top + self.h}" x2="{_f(x)}" y2="{self.top + self.h + 4}" stroke="#444"/>')
            p.append(f'<text x="{_f(x)}" y="{self.top + self.h + 17}" text-anchor="middle" font-size="11">'
                     f"{escape(lab)}</text>")
        p.append(f'<text x="{self.left + self.w / 2:.1f}" y="{self.height - 10}" text-anchor="middle" '
                 f'font-size="12">{escape(self.xlabel)}</text>')
        p.append(f'<text x="16" y="{self.top + self.h / 2:.1f}" text-anchor="middle" font-size="12" '
                 f'transform="rotate(-90 16 {self.top + self.h / 2:.1f})">{escape(self.ylabel)}</text>')

    def add_legend(self, label: str, color: str, dashed: bool = False, kind: str = "line") -> None:
        self.legend.append((label, color, dashed, kind))

    def finish(self) -> str:
        x = self.left + self.w + 12
        for i, (label, color, dashed, kind) in enumerate(self.legend):
            y = self.top + 10 + 18 * i
            if kind == "line":
                dash = ' stroke-dasharray="5,3"' if dashed else ""
                self.parts.append(f'<line x1="{x}" y1="{y}" x2="{x + 22}" y2="{y}" stroke="{color}" stroke-width="2.5"{dash}/>')
            elif kind == "band":
                self.parts.append(f'<rect x="{x}" y="{y - 5}" width="22" height="10" fill="{color}" '
                                  f'fill-opacity="{BAND_OPACITY}"/>')
            else:
                self.parts.append(f'<rect x="{x}" y="{y - 6}" width="22" height="12" fill="{color}"/>')
            self.parts.append(f'<text x="{x + 28}" y="{y + 4}" font-size="11">{escape(label)}</text>')
        self.parts.append("</svg>")
        return "\n".join(self.parts)


def _limits(values: list[np.ndarray], pad: float = 0.05) -> tuple[float, float]:
    finite = [v[np.isfinite(v)] for v in values if len(v)]
    finite = [v for v in finite if len(v)]
    if not finite:
        return 0.0, 1.0
    lo = min(float(v.min()) for v in finite)
    hi = max(float(v.max()) for v in finite)
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    d = (hi - lo) * pad
    return lo - d, hi + d


def decimate(n: int, max_points: int) -> np.ndarray:
    """Evenly spaced indices keeping the first and last point."""
    if n <= max_points:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max_points).round().astype(np.int64))


def line_chart(series: Sequence[Series], title: str, xlabel: str, ylabel: str, fig_id: str,
               equal_aspect: bool = False, log_y: bool = False, max_points: int = 2000,
               size: tuple[int, int] = (WIDTH, HEIGHT), legend_width: int = MARGIN["right"]) -> str:
    """Polylines, one per series (NaN values break a line); equal_aspect for top-down trajectories.
    size (width, height) and legend_width (the right margin) in pixels: smaller figures side by side."""
    xs = [np.asarray(s.x, dtype=np.float64) for s in series]
    ys = [np.asarray(s.y, dtype=np.float64) for s in series]
    if log_y:
        ys = [np.where(y > 0, y, np.nan) for y in ys]
    xlim, ylim = _limits(xs), _limits(ys)
    if log_y:
        pos = np.concatenate([y[np.isfinite(y)] for y in ys] or [np.array([1.0])])
        pos = pos if len(pos) else np.array([1.0])
        ylim = (float(pos.min()) / 1.5, float(pos.max()) * 1.5)
    if equal_aspect:
        w = size[0] - MARGIN["left"] - legend_width
        h = size[1] - MARGIN["top"] - MARGIN["bottom"]
        scale = max((xlim[1] - xlim[0]) / w, (ylim[1] - ylim[0]) / h)
        cx, cy = sum(xlim) / 2, sum(ylim) / 2
        xlim = (cx - scale * w / 2, cx + scale * w / 2)
        ylim = (cy - scale * h / 2, cy + scale * h / 2)
    ax = _Axes(xlim, ylim, title, xlabel, ylabel, fig_id, log_y, size, legend_width)
    ax.frame()
    for i, (s, x, y) in enumerate(zip(series, xs, ys)):
        color = s.color or PALETTE[i % len(PALETTE)]
        idx = decimate(len(x), max_points)
        x, y = x[idx], y[idx]
        px, py = ax.px(x), ax.py(y) if len(y) else np.zeros(0)
        ok = np.isfinite(px) & np.isfinite(py)
        dash = ' stroke-dasharray="5,3"' if s.dashed else ""
        stroke = (f'stroke-width="{BAND_WIDTH}" stroke-opacity="{BAND_OPACITY}" stroke-linecap="round"' if s.band
                  else 'stroke-width="1.6"') + (f' data-mark="{escape(s.mark)}"' if s.mark else "")
        # Split at NaN so gaps stay gaps.
        breaks = np.flatnonzero(~ok)
        for seg in np.split(np.arange(len(x)), breaks):
            seg = seg[ok[seg]]
            if len(seg) == 1:
                dot = (f'r="{BAND_WIDTH / 2:g}" fill-opacity="{BAND_OPACITY}"' if s.band else 'r="2.5"') + \
                    (f' data-mark="{escape(s.mark)}"' if s.mark else "")
                ax.parts.append(f'<circle cx="{_f(px[seg[0]])}" cy="{_f(py[seg[0]])}" {dot} fill="{color}"/>')
            elif len(seg) > 1:
                pts = " ".join(f"{_f(a)},{_f(b)}" for a, b in zip(px[seg], py[seg]))
                ax.parts.append(f'<polyline fill="none" stroke="{color}" {stroke}{dash} points="{pts}"/>')
        if s.legend:
            ax.add_legend(s.label, color, s.dashed, "band" if s.band else "line")
    return ax.finish()


def _quantiles(v: np.ndarray) -> tuple[float, float, float, float, float]:
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    iqr = q3 - q1
    lo = float(v[v >= q1 - 1.5 * iqr].min())
    hi = float(v[v <= q3 + 1.5 * iqr].max())
    return lo, float(q1), float(med), float(q3), hi


def box_plot(groups: Sequence[tuple[str, np.ndarray]], title: str, ylabel: str, fig_id: str,
             colors: Sequence[str] | None = None) -> str:
    """Tukey box plots (whiskers at 1.5 IQR, outliers as dots, mean as a diamond)."""
    vals = [np.asarray(v, dtype=np.float64)[np.isfinite(v)] for _, v in groups]
    ylim = _limits(vals)
    ylim = (min(ylim[0], 0.0), ylim[1])
    n = len(groups)
    ax = _Axes((0.0, float(n)), ylim, title, "", ylabel, fig_id)
    ax.frame([i + 0.5 for i in range(n)], [g[0] for g in groups])
    bw = 0.5 * ax.w / max(n, 1)
    for i, v in enumerate(vals):
        color = (colors[i] if colors else PALETTE[i % len(PALETTE)])
        cx = float(ax.px(i + 0.5))
        if not len(v):
            continue
        lo, q1, med, q3, hi = _quantiles(v)
        y = lambda u: float(ax.py(u))  # noqa: E731
        ax.parts.append(f'<line x1="{_f(cx)}" y1="{_f(y(lo))}" x2="{_f(cx)}" y2="{_f(y(hi))}" stroke="#333"/>')
        ax.parts.append(f'<rect x="{_f(cx - bw / 2)}" y="{_f(y(q3))}" width="{_f(bw)}" '
                        f'height="{_f(max(y(q1) - y(q3), 0.5))}" fill="{color}" fill-opacity="0.55" stroke="#333"/>')
        ax.parts.append(f'<line x1="{_f(cx - bw / 2)}" y1="{_f(y(med))}" x2="{_f(cx + bw / 2)}" y2="{_f(y(med))}" '
                        f'stroke="#000" stroke-width="2"/>')
        m = float(v.mean())
        ax.parts.append(f'<path d="M{_f(cx)},{_f(y(m) - 4)} l4,4 l-4,4 l-4,-4 z" fill="#fff" stroke="#000"/>')
        out = v[(v < lo) | (v > hi)]
        for o in out[decimate(len(out), 200)]:
            ax.parts.append(f'<circle cx="{_f(cx)}" cy="{_f(y(o))}" r="1.5" fill="#333"/>')
    return ax.finish()


def bar_chart(categories: Sequence[str], series: Sequence[tuple[str, np.ndarray]], title: str, ylabel: str,
              fig_id: str, xlabel: str = "") -> str:
    """Grouped bars: one group per category, one bar per series."""
    vals = [np.nan_to_num(np.asarray(v, dtype=np.float64)) for _, v in series]
    top = max([float(v.max()) for v in vals if len(v)] + [0.0])
    bottom = min([float(v.min()) for v in vals if len(v)] + [0.0])
    ax = _Axes((0.0, float(len(categories))), (bottom, (top - bottom) * 1.08 + bottom if top > bottom else 1.0),
               title, xlabel, ylabel, fig_id)
    ax.frame([i + 0.5 for i in range(len(categories))], list(categories))
    k = max(len(series), 1)
    group_w = 0.8 * ax.w / max(len(categories), 1)
    bw = group_w / k
    y0 = float(ax.py(0.0))
    for j, ((label, _), v) in enumerate(zip(series, vals)):
        color = PALETTE[j % len(PALETTE)]
        for i, val in enumerate(v):
            x = float(ax.px(i + 0.5)) - group_w / 2 + j * bw
            y = float(ax.py(val))
            ax.parts.append(f'<rect x="{_f(x)}" y="{_f(min(y, y0))}" width="{_f(bw * 0.92)}" '
                            f'height="{_f(max(abs(y0 - y), 0.5))}" fill="{color}"/>')
        ax.add_legend(label, color, kind="box")
    return ax.finish()
