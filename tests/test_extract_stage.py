"""stages/extract.py: params -> paths from stages/layout.py -> the same artifacts as the library call."""

from __future__ import annotations

import pytest

import bagfactory as bf
import layout
from kiss_imu.config import validate_params
from kiss_imu.errors import ParamsError
from kiss_imu.io.scans import ScanReader


def test_stage_extracts_to_the_layout_path(tmp_path, monkeypatch):
    import extract as stage  # stages/extract.py (conftest puts stages/ on sys.path)
    rec = bf.simple_recording(tmp_path, "mcap", "ouster")
    seq = bf.sequence_params("ouster").model_dump()
    seq.update(root=str(tmp_path), bag=rec.path.name, dataset="d", role="train")
    params = validate_params({"sequences": {"s1": seq}, "datasets": {"d": {}}, "dataset_names": ["d"]})
    monkeypatch.setattr(layout, "DATA", tmp_path / "data")
    stage.main(params, ["s1"])
    out = tmp_path / "data" / "extract" / "d" / "train" / "s1"
    assert layout.extract_dir(params, "s1") == out
    r = ScanReader(out)
    assert r.n == len(rec.sweeps)
    assert r.index.stamp_ns.tolist() == [s.stamp_ns for s in rec.sweeps]
    with pytest.raises(ParamsError, match=r"KEY, one of sequences \['s1'\]; got \['s2'\]"):
        stage.main(params, ["s2"])
