"""Scan artifacts: points.parquet (one row group per scan) + scans.parquet, and their readers.

Later stages read one scan at a time through `ScanReader`, so memory does not grow with
the recording's length. Points stay in the LiDAR frame; `read_extrinsic` gives T_imu_lidar.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from kiss_imu.errors import ArtifactError
from kiss_imu.io.artifacts import PARQUET_OPTIONS, read_frame_checked, read_json_checked, write_table

log = logging.getLogger(__name__)

SCAN_COLUMNS = ["scan", "t_start_ns", "t_end_ns", "stamp_ns", "n_points"]
IMU_COLUMNS = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]


def points_schema(with_ring: bool, with_intensity: bool) -> pa.Schema:
    fields = [pa.field("x", pa.float32()), pa.field("y", pa.float32()), pa.field("z", pa.float32()),
              pa.field("dt_ns", pa.int32())]
    if with_ring:
        fields.append(pa.field("ring", pa.uint16()))
    if with_intensity:
        fields.append(pa.field("intensity", pa.float32()))
    return pa.schema(fields)


class ScanWriter:
    """Write scans one row group each into `<dir>/points.parquet`; `close()` writes scans.parquet.

    Meant to run inside `kiss_imu.io.artifacts.atomic_dir`, which makes the directory appear
    only once complete. The first scan fixes which optional columns (ring, intensity) exist.
    """

    def __init__(self, out_dir: str | os.PathLike):
        self.out_dir = Path(out_dir)
        self._writer: pq.ParquetWriter | None = None
        self._schema: pa.Schema | None = None
        self._rows: list[tuple[int, int, int, int, int]] = []

    @property
    def n(self) -> int:
        return len(self._rows)

    @property
    def rows(self) -> list[tuple[int, int, int, int, int]]:
        """(scan, t_start_ns, t_end_ns, stamp_ns, n_points) of every scan written so far."""
        return list(self._rows)

    def write(self, xyz: np.ndarray, t_ns: np.ndarray, stamp_ns: int,
              ring: np.ndarray | None = None, intensity: np.ndarray | None = None) -> None:
        """Append one scan: xyz (N,3) LiDAR frame, t_ns (N,) absolute point times (int64)."""
        t_ns = np.asarray(t_ns, dtype=np.int64)
        if len(t_ns) == 0 or len(t_ns) != len(xyz):
            raise ValueError(f"scan {self.n}: {len(xyz)} points but {len(t_ns)} times")
        t0, t1 = int(t_ns.min()), int(t_ns.max())
        if t1 - t0 > np.iinfo(np.int32).max:
            raise ValueError(f"scan {self.n}: spans {(t1 - t0) / 1e9:.3f} s, more than int32 dt_ns holds")
        if self._schema is None:
            self._schema = points_schema(ring is not None, intensity is not None)
            # Dictionary encoding only pays for ring (few values); trying it on float columns
            # costs 4x the write time for a larger file. Point times compress best as deltas.
            options = {**PARQUET_OPTIONS, "use_dictionary": ["ring"] if ring is not None else False,
                       "column_encoding": {"dt_ns": "DELTA_BINARY_PACKED"}}
            self._writer = pq.ParquetWriter(self.out_dir / "points.parquet", self._schema, **options)
        cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "dt_ns": (t_ns - t0).astype(np.int32)}
        if "ring" in self._schema.names:
            if ring is None:
                raise ValueError(f"scan {self.n}: the first scan had a ring field, this one has none")
            cols["ring"] = ring
        if "intensity" in self._schema.names:
            if intensity is None:
                raise ValueError(f"scan {self.n}: the first scan had intensity, this one has none")
            cols["intensity"] = intensity
        arrays = [pa.array(np.ascontiguousarray(cols[f.name]).astype(f.type.to_pandas_dtype(), copy=False))
                  for f in self._schema]
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self._schema),
                                 row_group_size=len(t_ns))
        self._rows.append((self.n, t0, t1, int(stamp_ns), len(t_ns)))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        rows = np.asarray(self._rows, dtype=np.int64).reshape(-1, 5)
        table = pa.table({
            "scan": pa.array(rows[:, 0].astype(np.int32)),
            "t_start_ns": pa.array(rows[:, 1]), "t_end_ns": pa.array(rows[:, 2]),
            "stamp_ns": pa.array(rows[:, 3]), "n_points": pa.array(rows[:, 4].astype(np.int32))})
        write_table(table, self.out_dir / "scans.parquet")


class ScanReader:
    """Read extracted scans one at a time (row group per scan of points.parquet)."""

    def __init__(self, extract_dir: str | Path):
        self.extract_dir = Path(extract_dir)
        self.index: pd.DataFrame = read_frame_checked(self.extract_dir / "scans.parquet", SCAN_COLUMNS,
                                                      what="scan index")
        self.n: int = len(self.index)
        self._path = self.extract_dir / "points.parquet"
        self._file: pq.ParquetFile | None = None

    def _pf(self) -> pq.ParquetFile:
        if self._file is None:
            if not self._path.exists():
                raise ArtifactError(f"points {self._path} does not exist (run the extract stage)")
            self._file = pq.ParquetFile(self._path)
            if self._file.num_row_groups != self.n:
                raise ArtifactError(f"points {self._path} has {self._file.num_row_groups} row groups but "
                                    f"{self.extract_dir / 'scans.parquet'} lists {self.n} scans")
        return self._file

    def scan(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(xyz float64 (N,3) LiDAR frame, dt_s float64 (N,) >= 0 from the scan's t_start)."""
        if not 0 <= i < self.n:
            raise IndexError(f"scan {i} out of range 0..{self.n - 1}")
        t = self._pf().read_row_group(i, columns=["x", "y", "z", "dt_ns"])
        xyz = np.stack([t.column(c).to_numpy().astype(np.float64) for c in "xyz"], axis=1)
        return xyz, t.column("dt_ns").to_numpy().astype(np.float64) * 1e-9

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        for i in range(self.n):
            xyz, dt = self.scan(i)
            yield i, xyz, dt


def read_imu(extract_dir: str | Path) -> pd.DataFrame:
    """imu.parquet: t_ns int64, gx..az float64 SI."""
    return read_frame_checked(Path(extract_dir) / "imu.parquet", IMU_COLUMNS, what="IMU table")


def read_extrinsic(extract_dir: str | Path) -> np.ndarray:
    """T_imu_lidar (4x4 float64) that extraction used, from extract.json."""
    path = Path(extract_dir) / "extract.json"
    data = read_json_checked(path, ["T_imu_lidar"], what="extraction summary")
    T = np.asarray(data["T_imu_lidar"], dtype=np.float64)
    if T.shape != (16,):
        raise ArtifactError(f"{path}: T_imu_lidar has {T.size} numbers, expected 16 (row-major 4x4)")
    return T.reshape(4, 4)
