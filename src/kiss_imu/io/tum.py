"""TUM trajectory text files: `t x y z qx qy qz qw`, t in seconds (evo reads them unchanged)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from kiss_imu.errors import InputError
from kiss_imu.io.artifacts import write_text
from kiss_imu.io.decimal_time import decimal_to_ns


def write_tum(path: str | os.PathLike, t_ns: np.ndarray, xyz: np.ndarray, quat_xyzw: np.ndarray) -> Path:
    """Write poses atomically. t_ns int64 ns; xyz (N,3); quat_xyzw (N,4)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    xyz = np.asarray(xyz, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if not (len(t_ns) == len(xyz) == len(q)) or xyz.shape[1:] != (3,) or q.shape[1:] != (4,):
        raise ValueError(f"write_tum({path}): shapes t{t_ns.shape} xyz{xyz.shape} q{q.shape} do not match")
    # Integer seconds and nanoseconds printed separately: no float rounding of the stamp.
    sec, nsec = np.divmod(t_ns, 1_000_000_000)
    lines = [f"{s}.{n:09d} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {r[0]:.12f} {r[1]:.12f} {r[2]:.12f} {r[3]:.12f}"
             for s, n, p, r in zip(sec, nsec, xyz, q)]
    return write_text("\n".join(lines) + ("\n" if lines else ""), path)


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM file -> (t_ns int64, xyz (N,3), quat_xyzw (N,4)). Comment lines (#) are skipped."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"trajectory file {path} does not exist")
    t_list, rows = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(f"{path}:{lineno}: expected 8 columns 't x y z qx qy qz qw', got {len(parts)}")
        try:
            t_list.append(decimal_to_ns(parts[0]))
            rows.append([float(v) for v in parts[1:]])
        except ValueError:
            raise InputError(f"{path}:{lineno}: not a number in {line!r}") from None
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    return np.asarray(t_list, dtype=np.int64), data[:, :3], data[:, 3:]
