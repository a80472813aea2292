"""Generic sensor_msgs/PointCloud2 decoding and per-point time layouts.

A cloud is decoded from its `fields` alone: every PointField datatype, any offsets and
padding, `point_step`, `row_step` padding of organised clouds and `is_bigendian`. Point
times follow one of the layouts real drivers use (see docs/extraction.md); the layout is
resolved once per topic from params or from the field names.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from kiss_imu.errors import InputError

log = logging.getLogger(__name__)

# sensor_msgs/PointField datatype codes.
DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
UNIT_NS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
# Field name -> (unit, reference) for `auto`: Velodyne, Ouster, absolute (Hesai and others).
AUTO_LAYOUTS = {"time": ("s", "relative"), "t": ("ns", "relative"), "timestamp": ("s", "absolute")}
TIME_PARAM = "sequences.<key>.lidar.time_field"
PAD_FIELD = "_"
# What `auto` assumes of each field's type: Ouster's `t` holds integer ns, the others float s.
AUTO_KINDS = {"t": ("integer", (1, 2, 3, 4, 5, 6)), "time": ("float", (7, 8)), "timestamp": ("float", (7, 8))}


@dataclass(frozen=True)
class TimeLayout:
    field: str | None      # None: no per-point time, every point gets the header stamp
    unit_ns: int           # nanoseconds per unit of the field
    reference: str         # "relative" | "absolute" | "none"
    stamp: str             # "start" | "end": what the header stamp marks (relative only)

    def describe(self) -> dict:
        unit = next((k for k, v in UNIT_NS.items() if v == self.unit_ns), str(self.unit_ns))
        return {"field": self.field, "unit": unit, "reference": self.reference, "stamp": self.stamp}


@dataclass
class DecodedCloud:
    xyz: np.ndarray                # (N, 3) float32, LiDAR frame
    t_ns: np.ndarray               # (N,) int64 absolute point times
    ring: np.ndarray | None        # (N,) uint16
    intensity: np.ndarray | None   # (N,) float32
    n_nonfinite: int = 0           # points dropped for NaN/inf coordinates or times
    n_zero: int = 0                # points dropped at exactly (0, 0, 0)
    last_offset_ns: int = 0        # latest offset of an end-stamped sweep with positive offsets, else 0


def cloud_dtype(fields: Any, point_step: int, is_bigendian: bool) -> np.dtype:
    """Structured dtype of one point: the fields at their offsets, itemsize = point_step."""
    order = ">" if is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if f.name == PAD_FIELD:
            continue  # PCL marks padding bytes as fields named "_", several per cloud
        code = DATATYPES.get(int(f.datatype))
        if code is None:
            raise InputError(f"PointField {f.name!r} has datatype {f.datatype}; expected one of "
                             f"{sorted(DATATYPES)} (int8..float64)")
        fmt = np.dtype(order + code)
        count = max(int(f.count), 1)
        if int(f.offset) + fmt.itemsize * count > point_step:
            raise InputError(f"PointField {f.name!r} at offset {f.offset} (+{fmt.itemsize * count} bytes) "
                             f"runs past point_step {point_step}")
        names.append(f.name)
        formats.append(fmt if count == 1 else (fmt, (count,)))
        offsets.append(int(f.offset))
    if len(set(names)) != len(names):
        raise InputError(f"PointCloud2 has duplicate field names {names}")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})


def cloud_array(msg: Any) -> np.ndarray:
    """The points of a cloud as a flat structured array (organised clouds row-major)."""
    dtype = cloud_dtype(msg.fields, int(msg.point_step), bool(msg.is_bigendian))
    h, w, step, row = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h * w == 0:
        return np.zeros(0, dtype=dtype)
    if row < w * step:
        raise InputError(f"PointCloud2 row_step {row} < width {w} x point_step {step}")
    if data.size < h * row - (row - w * step):
        raise InputError(f"PointCloud2 data has {data.size} bytes; height {h} x row_step {row} needs "
                         f"{h * row} (message truncated?)")
    if row == w * step:
        return np.frombuffer(data, dtype=dtype, count=h * w)  # a view: no copy of the cloud
    # Padding at the end of each row: keep the first w*step bytes of every row. The last
    # row's padding may be absent, so pad the buffer up to h*row before reshaping.
    buf = np.zeros(h * row, dtype=np.uint8)
    buf[: min(data.size, h * row)] = data[: h * row]
    rows = buf.reshape(h, row)[:, : w * step]
    return np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dtype)


def resolve_time_layout(field_names: list[str], time_field: str = "auto", time_unit: str = "auto",
                        time_reference: str = "auto", stamp: str = "start", where: str = "",
                        field_types: dict[str, int] | None = None) -> TimeLayout:
    """Choose the per-point time layout from params, detecting what `auto` leaves open.

    `field_types` (name -> PointField datatype) lets `auto` check that the field's type is the one
    its unit assumes: a float `t` read as integer ns would give every point the same time."""
    prefix = f"{where}: " if where else ""
    if time_field == "none":
        return TimeLayout(None, 1, "none", stamp)
    if time_field == "auto":
        found = [n for n in AUTO_LAYOUTS if n in field_names]
        if not found:
            raise InputError(f"{prefix}no per-point time field among the cloud's fields {field_names}; "
                             f"set {TIME_PARAM} to the field holding point times (and time_unit, "
                             f"time_reference), or to 'none'")
        field = found[0]
    else:
        field = time_field
        if field not in field_names:
            raise InputError(f"{prefix}{TIME_PARAM} = {field!r} is not a field of the cloud; "
                             f"fields found: {field_names}")
    default_unit, default_ref = AUTO_LAYOUTS.get(field, (None, None))
    if time_unit == "auto" and field_types is not None and field in AUTO_KINDS and field in field_types:
        kind, codes = AUTO_KINDS[field]
        code = int(field_types[field])
        if code not in codes:
            raise InputError(f"{prefix}time field {field!r} has datatype {code} ({DATATYPES.get(code, '?')}), but "
                             f"time_unit auto reads {field!r} as {kind} {default_unit}; set "
                             f"sequences.<key>.lidar.time_unit (s|ms|us|ns) to the field's unit")
    unit = default_unit if time_unit == "auto" else time_unit
    ref = default_ref if time_reference == "auto" else time_reference
    if unit is None or ref is None:
        raise InputError(f"{prefix}time field {field!r} has no known layout; set "
                         f"sequences.<key>.lidar.time_unit (s|ms|us|ns) and time_reference "
                         f"(relative|absolute); fields found: {field_names}")
    return TimeLayout(field, UNIT_NS[unit], ref, stamp)


def _to_ns(values: np.ndarray, unit_ns: int) -> np.ndarray:
    """Exact for integer fields; floats rounded to the nearest ns of their exact value."""
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64) * unit_ns
    v = values.astype(np.float64)
    out = np.zeros(v.shape, dtype=np.int64)
    ok = np.isfinite(v)
    # Whole units and the fraction separately: v*1e9 alone loses ns for epoch-sized seconds.
    whole = np.floor(v[ok])
    out[ok] = whole.astype(np.int64) * unit_ns + np.rint((v[ok] - whole) * unit_ns).astype(np.int64)
    return out


def _times(values: np.ndarray | None, stamp_ns: int, layout: TimeLayout, n: int,
           sweep_ns: int | None) -> tuple[np.ndarray, int]:
    """(absolute point times, the message's latest relative offset where the stamp is its end, else 0)."""
    if layout.reference == "none" or values is None:
        return np.full(n, stamp_ns, dtype=np.int64), 0
    t = _to_ns(values, layout.unit_ns)
    if layout.reference == "absolute":
        return t, 0
    if layout.stamp == "end":
        finite = t[np.isfinite(values)] if values.dtype.kind == "f" else t
        last = int(finite.max()) if finite.size else 0
        # Offsets <= 0 count back from the stamp (Velodyne); positive offsets count from a
        # sweep start that the stamp follows by the sweep's length. A driver that drops the points
        # without a return leaves a message whose own latest offset falls short of that length
        # when the sweep ends on open sky: its own maximum would shift every point time.
        if last > 0:
            return stamp_ns + t - (last if sweep_ns is None else max(sweep_ns, last)), last
    return stamp_ns + t, 0


def point_times_ns(values: np.ndarray | None, stamp_ns: int, layout: TimeLayout, n: int,
                   sweep_ns: int | None = None) -> np.ndarray:
    """Absolute time of every point (int64 ns) from the raw field values and header stamp.

    sweep_ns: for end-stamped positive offsets, the sweep's length on this topic (the caller's
    median over recent messages); None takes this message's latest offset."""
    return _times(values, stamp_ns, layout, n, sweep_ns)[0]


def _ring(values: np.ndarray) -> np.ndarray:
    """The laser ring index as uint16; a cast alone would wrap -1 to 65535 and truncate 3.5 to 3."""
    v = np.asarray(values)
    if v.size and v.dtype.kind in "iuf":
        bad = ~np.isfinite(v) if v.dtype.kind == "f" else np.zeros(v.shape, bool)
        with np.errstate(invalid="ignore"):
            bad |= (v < 0) | (v > np.iinfo(np.uint16).max)
            if v.dtype.kind == "f":
                bad |= v != np.round(v)
        if bad.any():
            raise InputError(f"field 'ring' holds {int(bad.sum())} value(s) that are no laser ring index "
                             f"(the first: {v[bad][0]!r}); expected integers 0..65535")
    return v.astype(np.uint16)


def decode_cloud(msg: Any, layout: TimeLayout, stamp_ns: int, drop_zero: bool = True,
                 sweep_ns: int | None = None) -> DecodedCloud:
    """Decode xyz, absolute point times, ring and intensity; drop non-finite points with their times.
    sweep_ns: as point_times_ns."""
    arr = cloud_array(msg)
    names = list(arr.dtype.names or ())
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise InputError(f"PointCloud2 lacks field(s) {missing}; fields found: {names}")
    xyz64 = np.stack([arr[c].astype(np.float64) for c in "xyz"], axis=1)
    raw_t = arr[layout.field] if layout.field is not None else None
    if raw_t is not None and raw_t.ndim > 1:
        raise InputError(f"time field {layout.field!r} has count > 1; expected one value per point")
    t_ns, last = _times(raw_t, stamp_ns, layout, len(arr), sweep_ns)
    keep = np.isfinite(xyz64).all(axis=1)
    if raw_t is not None and raw_t.dtype.kind == "f":
        keep &= np.isfinite(raw_t)
    n_nonfinite = int((~keep).sum())
    n_zero = 0
    if drop_zero:
        zero = keep & (xyz64 == 0.0).all(axis=1)
        n_zero = int(zero.sum())
        keep &= ~zero
    for extra in ("ring", "intensity"):
        if extra in names and arr[extra].ndim > 1:
            raise InputError(f"field {extra!r} has count {arr[extra].shape[1]}; expected one value per point")
    ring = _ring(arr["ring"][keep]) if "ring" in names else None
    intensity = arr["intensity"][keep].astype(np.float32) if "intensity" in names else None
    return DecodedCloud(xyz=xyz64[keep].astype(np.float32), t_ns=t_ns[keep], ring=ring,
                        intensity=intensity, n_nonfinite=n_nonfinite, n_zero=n_zero, last_offset_ns=last)
