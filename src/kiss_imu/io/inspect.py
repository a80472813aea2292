"""`kiss-imu inspect BAG`: what a user needs to fill sequences.<key> in params.yaml."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kiss_imu.errors import InputError
from kiss_imu.io.bag import iter_messages, list_topics, open_bag
from kiss_imu.io.pointcloud2 import AUTO_LAYOUTS, DATATYPES

PC2 = "sensor_msgs/msg/PointCloud2"


def inspect_bag(path: str | Path) -> str:
    """Topics, types, counts, rates (from bag times) and each PointCloud2 topic's fields."""
    path = Path(path)
    lines = [f"recording: {path}"]
    with open_bag(path) as reader:
        topics = list_topics(reader)
        span = (reader.end_time - reader.start_time) * 1e-9 if topics else 0.0
        lines.append(f"duration: {span:.3f} s, {sum(t.count for t in topics)} messages")
        lines.append(f"{'topic':<32} {'type':<36} {'count':>8} {'rate Hz':>9}")
        first_last = _topic_times(reader, path)
        for t in topics:
            t0, t1 = first_last.get(t.topic, (0, 0))
            rate = (t.count - 1) / ((t1 - t0) * 1e-9) if t1 > t0 else 0.0
            lines.append(f"{t.topic:<32} {t.msgtype:<36} {t.count:>8} {rate:>9.2f}")
        for t in topics:
            if t.msgtype != PC2:
                continue
            conns = [c for c in reader.connections if c.topic == t.topic]
            for _, _, msg in iter_messages(reader, path, conns):
                lines.append(f"\nPointCloud2 {t.topic}: frame {msg.header.frame_id!r}, height {msg.height}, "
                             f"width {msg.width}, point_step {msg.point_step}, row_step {msg.row_step}, "
                             f"{'big' if msg.is_bigendian else 'little'}-endian")
                for f in msg.fields:
                    kind = np.dtype(DATATYPES.get(int(f.datatype), "V1")).name
                    lines.append(f"    {f.name:<14} offset {f.offset:>3}  {kind:<8} count {f.count}")
                names = [f.name for f in msg.fields]
                found = [n for n in AUTO_LAYOUTS if n in names]
                if found:
                    unit, ref = AUTO_LAYOUTS[found[0]]
                    lines.append(f"    per-point time: auto detects {found[0]!r} ({unit}, {ref})")
                else:
                    lines.append("    per-point time: none detected; set lidar.time_field, time_unit, "
                                 "time_reference")
                break
    return "\n".join(lines)


def _topic_times(reader, path: Path) -> dict[str, tuple[int, int]]:
    """First and last bag time per topic (raw messages, no deserialisation: cheap)."""
    out: dict[str, tuple[int, int]] = {}
    try:
        for conn, t, _ in reader.messages():
            t0, _t1 = out.get(conn.topic, (t, t))
            out[conn.topic] = (min(t0, t), max(_t1, t))
    except Exception as exc:
        raise InputError(f"recording {path}: truncated or corrupt while scanning message times: "
                         f"{type(exc).__name__}: {exc}") from exc
    return out
