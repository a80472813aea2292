"""Atomic artifact writes and schema-checked reads.

Every artifact is written to a temporary file in the destination's directory, flushed
to disk and renamed over the destination, so a crash never leaves a file that looks
complete. Directory artifacts are built in a temporary sibling directory and swapped in.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kiss_imu.errors import ArtifactError

# Fixed writer options keep Parquet output byte-identical across runs.
PARQUET_OPTIONS = dict(compression="zstd", compression_level=3, write_statistics=True)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield an empty temporary directory; on success it replaces `path` as a whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_table(table: pa.Table | Any, path: str | os.PathLike) -> Path:
    """Write a pyarrow Table or pandas DataFrame to Parquet atomically (no index column)."""
    if not isinstance(table, pa.Table):
        table = pa.Table.from_pandas(table, preserve_index=False)
    # pandas metadata embeds library versions and index layout; drop it for reproducibility.
    table = table.replace_schema_metadata(None)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, **PARQUET_OPTIONS)
    return Path(path)


def copy_file(src: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Copy an artifact byte for byte, atomically (a stage that passes its input through)."""
    if not Path(src).is_file():
        raise ArtifactError(f"{src}: missing; expected the artifact to copy to {path}")
    with atomic_path(path) as tmp:
        shutil.copyfile(src, tmp)
    return Path(path)


def write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """Write arrays to an uncompressed .npz atomically (uncompressed: memory-mappable members)."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return Path(path)


def write_json(obj: Any, path: str | os.PathLike) -> Path:
    """Write JSON with sorted keys and a trailing newline, atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n"
    return write_text(text, path)


def write_text(text: str, path: str | os.PathLike) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def read_table_checked(path: str | os.PathLike, columns: Sequence[str] | None = None,
                       what: str = "artifact", all_columns: bool = False) -> pa.Table:
    """Read a Parquet file, failing with the file and the missing columns named.

    Reads only `columns` unless `all_columns` (then they are required, the rest optional)."""
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{what} {path} does not exist (run the stage that writes it: `dvc repro`)")
    try:
        schema = pq.read_schema(path)
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise ArtifactError(f"{what} {path} is not a readable Parquet file: {exc}") from exc
    if columns is not None:
        missing = [c for c in columns if c not in schema.names]
        if missing:
            raise ArtifactError(
                f"{what} {path} lacks column(s) {missing}; it has {schema.names}. "
                "It was written by an older or different stage: rerun it with `dvc repro`.")
    subset = list(columns) if columns is not None and not all_columns else None
    return pq.read_table(path, columns=subset)


def read_frame_checked(path: str | os.PathLike, columns: Sequence[str] | None = None,
                       what: str = "artifact", all_columns: bool = False):
    """Like read_table_checked but returns a pandas DataFrame."""
    return read_table_checked(path, columns, what, all_columns).to_pandas()


def read_json_checked(path: str | os.PathLike, keys: Sequence[str] = (), what: str = "artifact") -> dict:
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{what} {path} does not exist (run the stage that writes it: `dvc repro`)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{what} {path} is not valid JSON: {exc}") from exc
    missing = [k for k in keys if k not in data]
    if missing:
        raise ArtifactError(f"{what} {path} lacks key(s) {missing}; it has {sorted(data)}")
    return data
