"""Opening recordings of any rosbags format, listing topics, and failing clearly.

One entry point, `open_bag`, for a ROS1 `.bag`, a directory of split ROS1 bags, or a
ROS2 directory (sqlite3 or MCAP). Errors name the file and, for messages that cannot be
read, the position (message index and last good time) so a user can find the damage.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kiss_imu.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str
    count: int


def bag_paths(path: str | Path) -> list[Path]:
    """The files rosbags should open for `path` (split ROS1 recordings: every .bag, sorted)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"recording {path} does not exist (check sequences.<key>.root and .bag)")
    if path.is_file():
        return [path]
    if (path / "metadata.yaml").exists():
        return [path]
    active = sorted(p.name for p in path.iterdir() if p.name.endswith(".bag.active"))
    if active:
        # rosbag record leaves a part as .bag.active when it is killed; skipping it would lose its data.
        raise InputError(f"recording {path}: {active} is an interrupted ROS1 recording part; repair it with "
                         f"`rosbag reindex` and rename it to .bag, or move it out of the directory")
    parts = sorted(p for p in path.iterdir() if p.suffix == ".bag")
    if parts:
        return parts
    # A ROS2 storage file copied without its metadata.yaml: rosbags opens the file itself. Only
    # one, since without the metadata the order of several split files is not known.
    storage = sorted(p for p in path.iterdir() if p.is_file() and p.suffix in (".mcap", ".db3"))
    if len(storage) == 1:
        return storage
    found = sorted(p.name for p in path.iterdir())[:20]
    raise InputError(f"recording {path} is a directory with neither a ROS2 metadata.yaml, ROS1 .bag files nor "
                     f"a single .mcap / .db3 file; it holds {found}")


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[Any]:
    """Open a recording with rosbags' AnyReader; InputError naming the file if it cannot be opened."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    paths = bag_paths(path)
    reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    try:
        reader.open()
    except Exception as exc:  # rosbags raises several types (ReaderError, AnyReaderError, sqlite, ...)
        sizes = ", ".join(f"{f.name} {f.stat().st_size} bytes" for p in paths
                          for f in ([p] if p.is_file() else sorted(p.iterdir())) if f.is_file())
        hint = " (an interrupted ROS1 recording can be repaired with `rosbag reindex`)" \
            if any(p.suffix == ".bag" for p in paths) else ""
        raise InputError(f"recording {path}: cannot be opened as a rosbag, truncated or corrupt while reading "
                         f"its index/header ({sizes}): {type(exc).__name__}: {exc}{hint}") from exc
    try:
        yield reader
    finally:
        reader.close()


def list_topics(reader: Any) -> list[TopicInfo]:
    """Topics with their message type and count, summed over connections, sorted by topic."""
    acc: dict[tuple[str, str], int] = {}
    for c in reader.connections:
        acc[(c.topic, c.msgtype)] = acc.get((c.topic, c.msgtype), 0) + int(c.msgcount)
    return [TopicInfo(t, m, n) for (t, m), n in sorted(acc.items())]


def format_topics(topics: Iterable[TopicInfo]) -> str:
    return "\n".join(f"    {t.topic}  [{t.msgtype}]  {t.count} messages" for t in topics) or "    (none)"


def connections_for(reader: Any, path: str | Path, topic: str, msgtypes: Sequence[str],
                    param: str) -> list[Any]:
    """The connections of `topic`; InputError listing the bag's topics if missing or mistyped."""
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        raise InputError(f"recording {path}: topic {topic!r} (param {param}) is not in the bag; "
                         f"it has:\n{format_topics(list_topics(reader))}")
    wrong = sorted({c.msgtype for c in conns if c.msgtype not in msgtypes})
    if wrong:
        raise InputError(f"recording {path}: topic {topic!r} (param {param}) has type {wrong[0]}, "
                         f"expected one of {list(msgtypes)}")
    return conns


def iter_messages(reader: Any, path: str | Path, connections: Sequence[Any]) -> Iterator[tuple[Any, int, Any]]:
    """Yield (connection, bag time ns, deserialised message) in bag-time order.

    Any failure while reading or decoding becomes an InputError naming the file and the
    position: how many messages were read and the bag time of the last good one.
    """
    count, last_t = 0, None
    it = reader.messages(connections=list(connections))
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:
            raise _corrupt(path, count, last_t, exc) from exc
        conn, t_ns, raw = item
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise _corrupt(path, count, t_ns, exc, topic=conn.topic) from exc
        count += 1
        last_t = t_ns
        yield conn, t_ns, msg


def _corrupt(path: str | Path, count: int, last_t: int | None, exc: Exception, topic: str = "") -> InputError:
    where = f"after message {count}" + (f" (bag time {last_t} ns)" if last_t is not None else "")
    what = f" on topic {topic!r}" if topic else ""
    return InputError(f"recording {path}: truncated or corrupt {where}{what}: {type(exc).__name__}: {exc}")
