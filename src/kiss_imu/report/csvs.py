"""CSV text for the report's tables (written atomically by the caller via kiss_imu.io.artifacts)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence


def csv_text(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """Header plus one line per row; floats with repr precision, NaN/None as empty cells."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in columns])
    return buf.getvalue()


def _fmt(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(float(v))
    return str(v)


METRICS_COLUMNS = ("sequence", "role", "variant", "metric", "value")
TTEST_COLUMNS = ("sequence", "role", "a", "b", "n", "blocks", "block_poses", "mean_diff_m", "p_value", "p_holm")
TIMING_COLUMNS = ("stage", "seconds")
