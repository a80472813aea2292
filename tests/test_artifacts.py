"""Atomic writes leave either the old file or the complete new one; reads name what is wrong."""

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from kiss_imu.errors import ArtifactError
from kiss_imu.io import artifacts


def test_write_table_roundtrip_and_deterministic(tmp_path):
    df = pd.DataFrame({"t_ns": np.arange(5, dtype=np.int64) * 10, "x": np.linspace(0, 1, 5)})
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    artifacts.write_table(df, a)
    artifacts.write_table(df, b)
    assert a.read_bytes() == b.read_bytes()
    back = pq.read_table(a).to_pandas()
    pd.testing.assert_frame_equal(back, df)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_crash_inside_atomic_path_keeps_old_file(tmp_path):
    target = tmp_path / "x.json"
    artifacts.write_json({"v": 1}, target)
    with pytest.raises(RuntimeError):
        with artifacts.atomic_path(target) as tmp:
            tmp.write_text("{half")
            raise RuntimeError("crash")
    assert json.loads(target.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_atomic_dir_replaces_whole_or_nothing(tmp_path):
    target = tmp_path / "out"
    with artifacts.atomic_dir(target) as d:
        (d / "a.txt").write_text("1")
    with pytest.raises(ValueError):
        with artifacts.atomic_dir(target) as d:
            (d / "b.txt").write_text("2")
            raise ValueError("crash")
    assert sorted(p.name for p in target.iterdir()) == ["a.txt"]
    with artifacts.atomic_dir(target) as d:
        (d / "c.txt").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == ["c.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_read_checked_names_file_and_missing_column(tmp_path):
    path = tmp_path / "imu.parquet"
    artifacts.write_table(pd.DataFrame({"t_ns": [1, 2], "gx": [0.0, 0.1]}), path)
    with pytest.raises(ArtifactError) as err:
        artifacts.read_table_checked(path, ["t_ns", "gx", "ay"])
    assert str(path) in str(err.value) and "'ay'" in str(err.value)
    with pytest.raises(ArtifactError, match="does not exist"):
        artifacts.read_table_checked(tmp_path / "nope.parquet", ["t_ns"])
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(ArtifactError, match="not a readable Parquet"):
        artifacts.read_table_checked(bad)


def test_npz_and_json(tmp_path):
    arr = np.arange(12.0).reshape(3, 4)
    artifacts.write_npz(tmp_path / "m.npz", w=arr)
    assert np.array_equal(np.load(tmp_path / "m.npz")["w"], arr)
    artifacts.write_json({"b": np.float64(1.5), "a": np.arange(2)}, tmp_path / "m.json")
    assert (tmp_path / "m.json").read_text() == '{\n  "a": [\n    0,\n    1\n  ],\n  "b": 1.5\n}\n'
    with pytest.raises(ArtifactError, match="lacks key"):
        artifacts.read_json_checked(tmp_path / "m.json", ["c"])
