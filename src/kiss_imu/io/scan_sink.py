"""The LiDAR half of extraction: decode each cloud, check its times, drop bad points and scans
(counted), and write the kept scans in stamp order.

Scans are written one message late. A single cloud whose header stamp jumps ahead (a clock
glitch) would otherwise make every later cloud look out of order and be dropped; holding one
scan back lets the next stamp show which of the two is wrong.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import Any

import numpy as np

from kiss_imu.errors import InputError
from kiss_imu.io.pointcloud2 import PAD_FIELD, DecodedCloud, TimeLayout, decode_cloud, resolve_time_layout
from kiss_imu.io.scans import ScanWriter

log = logging.getLogger(__name__)

OPTIONAL_FIELDS = ("ring", "intensity")  # written when the first cloud has them: every cloud must
# More scans out of order than this share (and than a few, for short recordings) is a clock
# jump back, not a glitch: dropping them all would lose the recording's rest.
MAX_DROPPED_SHARE = 0.1
MAX_DROPPED_GLITCHES = 3
FLAT_SPAN_SHARE = 0.01  # sweeps spanning under this share of the scan period are not deskewable
SWEEP_WINDOW = 51  # messages whose median latest offset is an end-stamped sweep's length


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class ScanSink:
    """Feed every cloud message to `add`, then call `finish` once."""

    def __init__(self, writer: ScanWriter, lidar: Any, bag: Any, key: str, repairs: Any):
        self.writer, self.lidar, self.bag, self.key, self.repairs = writer, lidar, bag, key, repairs
        self.layout: TimeLayout | None = None
        self.fields: list[str] | None = None
        self.frame = ""
        self.n_msgs = 0
        self.n_points = 0
        self.n_dropped_order = 0
        self.last_written: int | None = None
        self.pending: tuple[int, DecodedCloud] | None = None
        # End-stamped positive offsets: the latest offsets of recent messages, whose median is the
        # sweep's length (a message that lost its last points to open sky reads short).
        self.recent_last: deque[int] = deque(maxlen=SWEEP_WINDOW)

    def _where(self, stamp: int | None = None) -> str:
        at = f", cloud at {stamp} ns" if stamp is not None else ""
        return f"recording {self.bag}, topic {self.lidar.topic}{at}"

    def add(self, msg: Any) -> None:
        self.n_msgs += 1
        stamp = stamp_ns(msg.header)
        if int(msg.width) * int(msg.height) == 0:
            # Before the layout: drivers send empty clouds with no fields at all (no returns yet).
            self.repairs.add("empty_scan_skipped", stamp)
            return
        names = [f.name for f in msg.fields if f.name != PAD_FIELD]
        if self.layout is None:
            types = {f.name: int(f.datatype) for f in msg.fields if f.name != PAD_FIELD}
            self.layout = resolve_time_layout(names, self.lidar.time_field, self.lidar.time_unit,
                                              self.lidar.time_reference, self.lidar.stamp, self._where(),
                                              field_types=types)
            self.fields, self.frame = names, msg.header.frame_id.lstrip("/")
            log.info("%s: fields %s, point times %s", self.lidar.topic, names, self.layout.describe())
        else:
            self._check_fields(names, stamp)
        order = self._order(stamp)
        if order == "drop":
            self._drop_out_of_order(stamp)
            return
        try:
            sweep = int(np.median(self.recent_last)) if self.recent_last else None
            cloud = decode_cloud(msg, self.layout, stamp, self.lidar.drop_zero_points, sweep)
        except InputError as exc:
            raise InputError(f"{self._where(stamp)}: {exc}") from None
        if cloud.last_offset_ns > 0:
            self.recent_last.append(cloud.last_offset_ns)
        if cloud.n_nonfinite:
            self.repairs.add("nonfinite_points_dropped", stamp, cloud.n_nonfinite)
        if cloud.n_zero:
            self.repairs.add("zero_points_dropped", stamp, cloud.n_zero)
        n = len(cloud.t_ns)
        if n == 0:
            self.repairs.add("empty_scan_skipped", stamp)
            return
        if n < self.lidar.min_points:
            self.repairs.add("sparse_scan_skipped", stamp)
            return
        self._check_times(cloud, stamp)
        if order == "drop_held":
            self.repairs.add("scan_stamp_ahead_dropped", self.pending[0])
        elif self.pending is not None:
            self._write(*self.pending)
        self.pending = (stamp, cloud)

    def finish(self) -> None:
        """Write the held scan; fail if the stamps jumped back for a large share of the clouds."""
        if self.pending is not None:
            self._write(*self.pending)
            self.pending = None
        if self.n_dropped_order > max(MAX_DROPPED_SHARE * self.n_msgs, MAX_DROPPED_GLITCHES):
            raise InputError(f"{self._where()}: {self.n_dropped_order} of {self.n_msgs} clouds have a header "
                             f"stamp not after the cloud before them (more than {MAX_DROPPED_SHARE:.0%}); the "
                             f"stamps jump back, e.g. a clock reset; expected increasing stamps")

    def _check_fields(self, names: list[str], stamp: int) -> None:
        if self.layout.field is not None and self.layout.field not in names:
            raise InputError(f"{self._where(stamp)}: lacks time field {self.layout.field!r} of the first cloud; "
                             f"fields found: {names}")
        lost = [f for f in OPTIONAL_FIELDS if f in self.fields and f not in names]
        if lost:
            raise InputError(f"{self._where(stamp)}: lacks field(s) {lost} that the first cloud has; every cloud of "
                             f"a topic must have the same fields; fields found: {names}")

    def _order(self, stamp: int) -> str:
        """'keep' the cloud at `stamp`, 'drop' it (out of order), or keep it and 'drop_held': the
        held scan is ahead of both its neighbours, so its stamp is the glitch."""
        if self.pending is None:
            return "drop" if self.last_written is not None and stamp <= self.last_written else "keep"
        held = self.pending[0]
        if stamp > held:
            return "keep"
        if stamp < held and (self.last_written is None or stamp > self.last_written):
            return "drop_held"
        return "drop"

    def _drop_out_of_order(self, stamp: int) -> None:
        self.n_dropped_order += 1
        self.repairs.add("scan_out_of_order_dropped", stamp)

    def _check_times(self, cloud: DecodedCloud, stamp: int) -> None:
        lay = self.layout.describe()
        read_as = f"with field {lay['field']!r} read as {lay['unit']} {lay['reference']}"
        fix = f"check sequences.{self.key}.lidar.time_unit and time_reference"
        t0, t1 = int(cloud.t_ns.min()), int(cloud.t_ns.max())
        limit = self.lidar.max_sweep_s * 1e9
        if t1 - t0 > limit:
            raise InputError(f"{self._where(stamp)}: spans {(t1 - t0) / 1e9:.3f} s of point times (> lidar.max_sweep_s "
                             f"{self.lidar.max_sweep_s}) {read_as}; {fix}")
        off = max(abs(t0 - stamp), abs(t1 - stamp))
        if self.layout.field is not None and off > limit:
            raise InputError(f"{self._where(stamp)}: point times lie {off / 1e9:.3f} s from the header stamp "
                             f"{read_as}; expected them within lidar.max_sweep_s {self.lidar.max_sweep_s} s of it "
                             f"(offsets in an absolute field, or point times on another clock than the stamps "
                             f"and the IMU); {fix}")

    def _write(self, stamp: int, cloud: DecodedCloud) -> None:
        self.writer.write(cloud.xyz, cloud.t_ns, stamp, cloud.ring, cloud.intensity)
        self.n_points += len(cloud.t_ns)
        self.last_written = stamp

    def flat_sweeps_warning(self, scans: np.ndarray) -> str | None:
        """A warning when most kept sweeps have (nearly) one time for all points: the time field's unit
        is likely wrong and no sweep can be deskewed. `scans`: the writer's rows."""
        if self.layout is None or self.layout.field is None or len(scans) < 2:
            return None
        span = scans[:, 2] - scans[:, 1]
        period = float(np.median(np.diff(scans[:, 3])))
        flat = int((span < FLAT_SPAN_SHARE * period).sum())
        if flat <= len(scans) // 2:
            return None
        lay = self.layout.describe()
        return (f"{self._where()}: {flat} of {len(scans)} sweeps span under {FLAT_SPAN_SHARE:.0%} of the scan "
                f"period {period / 1e9:.3f} s with time field {lay['field']!r} read as {lay['unit']}; they are "
                f"not deskewed; check sequences.{self.key}.lidar.time_unit")
