"""benchmarks/bench_icp_drift.publish, the report writer the benchmarks share: the markdown it writes
carries the reproduce line with the arguments the run had, and the csv is the frame."""

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import bench_icp_drift as bd  # noqa: E402


def test_publish_writes_the_table_and_the_command_that_made_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bd, "ROOT", tmp_path)
    (tmp_path / "reports").mkdir()
    frame = pd.DataFrame({"sequence": ["a", "b"], "x": [1.5, -2.25]})
    bd.publish("bench_x", "# title\n\nbody", frame, "--seeds 0 1")
    md = (tmp_path / "reports" / "bench_x.md").read_text()
    assert md == "# title\n\nbody\n\nReproduce: `.venv/bin/python benchmarks/bench_x.py --seeds 0 1`\n"
    assert md in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "reports" / "bench_x.csv"), frame)
    bd.publish("bench_y", "t", frame)  # no arguments: no trailing space in the command
    assert (tmp_path / "reports" / "bench_y.md").read_text().endswith("`.venv/bin/python benchmarks/bench_y.py`\n")
