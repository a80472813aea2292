"""How an ICP edge's 6x6 information is stored in the icp artifact: 21 columns, upper triangle.

[rot, trans] order, IMU frame, right perturbation (docs/icp.md, "Information of an edge"). The
codec sits below both its writer (lidar/) and its readers (graph/, the stages).
"""

from __future__ import annotations

import numpy as np

from kiss_imu.errors import ArtifactError

__all__ = ["INFO_PAIRS", "INFO_COLUMNS", "SIGMA_COLUMN", "INLIERS_COLUMN", "info_upper", "info_from_upper",
           "information_from_table", "has_information"]

# Upper triangle of the 6x6 information, row-major, [rot, trans] order, IMU frame.
INFO_PAIRS: tuple[tuple[int, int], ...] = tuple((a, b) for a in range(6) for b in range(a, 6))
INFO_COLUMNS: list[str] = [f"info_{a}{b}" for a, b in INFO_PAIRS]
SIGMA_COLUMN, INLIERS_COLUMN = "p2p_sigma", "p2p_inliers"

_IU = (np.array([a for a, _ in INFO_PAIRS]), np.array([b for _, b in INFO_PAIRS]))


def info_upper(info: np.ndarray) -> np.ndarray:
    """(..., 6, 6) -> (..., 21): the upper triangle in row-major order (INFO_COLUMNS)."""
    return np.asarray(info, dtype=np.float64)[..., _IU[0], _IU[1]]


def info_from_upper(upper: np.ndarray) -> np.ndarray:
    """(..., 21) -> (..., 6, 6) symmetric."""
    upper = np.asarray(upper, dtype=np.float64)
    out = np.zeros(upper.shape[:-1] + (6, 6))
    out[..., _IU[0], _IU[1]] = upper
    out[..., _IU[1], _IU[0]] = upper
    return out


def information_from_table(df) -> np.ndarray:
    """(E, 6, 6) IMU-frame information ([rot, trans]) of an icp edge table (pandas DataFrame or
    pyarrow Table with INFO_COLUMNS); rows are NaN where the registration did not determine it."""
    if hasattr(df, "column_names"):  # pyarrow.Table
        missing = [c for c in INFO_COLUMNS if c not in df.column_names]
        cols = None if missing else [df.column(c).to_numpy() for c in INFO_COLUMNS]
    else:
        missing = [c for c in INFO_COLUMNS if c not in df.columns]
        cols = None if missing else [df[c].to_numpy(np.float64) for c in INFO_COLUMNS]
    if missing:
        more = "..." if len(missing) > 3 else ""
        raise ArtifactError(f"icp edge table lacks information column(s) {missing[:3]}{more} (expected "
                            f"{INFO_COLUMNS[0]}..{INFO_COLUMNS[-1]}): rerun the icp stage (docs/icp.md, "
                            "'Information of an edge')")
    return info_from_upper(np.stack(cols, axis=-1).astype(np.float64))


def has_information(df) -> bool:
    """Whether an edge table carries the information columns (an older artifact does not)."""
    names = df.column_names if hasattr(df, "column_names") else list(df.columns)
    return all(c in names for c in INFO_COLUMNS)
