"""`kiss-imu repro` on a tiny synthetic DVC project: the same dvc.lock as `dvc repro`,
real concurrency, failures that stop only their descendants, and a rerun that resumes."""

import contextlib
import hashlib
import io
import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from kiss_imu.cli import app
from kiss_imu.errors import ReproError
from kiss_imu.repro import State, repro
from kiss_imu.repro.progress import Progress
from reprofactory import clear_ran, make_project, ran, run, set_items

ITEMS = {"a": {"value": 2, "sleep": 0.4}, "b": {"value": 3}, "c": {"value": 4}}


def _quiet():
    return Progress(io.StringIO())


def _lock_stages(path: Path) -> dict:
    return yaml.safe_load((path / "dvc.lock").read_text())["stages"]


def _status(path: Path) -> dict:
    """DVC's status (stage -> changes) through its API, run from the project as its CLI would be."""
    from dvc.repo import Repo
    with contextlib.chdir(path), Repo(str(path)) as repo:
        return repo.status()


def _cached_md5s(path: Path) -> set[str]:
    files = (path / ".dvc" / "cache" / "files" / "md5")
    return {p.parent.name + p.name for p in files.glob("*/*")}


def test_parallel_run_leaves_the_lock_dvc_repro_leaves(tmp_path):
    seq = make_project(tmp_path / "seq", ITEMS)
    par = make_project(tmp_path / "par", ITEMS)
    run(["dvc", "repro"], seq)
    outcomes = repro(root=par, jobs=3, progress=_quiet())
    assert {o.state for o in outcomes.values()} == {State.DONE}
    # a sleeps, so b and c finish first: the lock must still list stages in DVC's order.
    assert (seq / "dvc.lock").read_bytes() == (par / "dvc.lock").read_bytes()
    assert (par / "out" / "total.txt").read_text() == "29"
    assert _status(par) == {}
    assert run(["dvc", "status"], par).stdout.strip().startswith("Data and pipelines are up to date")
    # The stage commands saw DVC's environment.
    assert sorted((par / "ran" / p.name).read_text() for p in (par / "ran").iterdir()) == sorted(_lock_stages(par))
    # The run's record for docs/scaling.md: every stage with its time, memory and CPU.
    record = json.loads((par / "reports" / "repro" / "last_run.json").read_text())["stages"]
    assert set(record) == set(_lock_stages(par))
    assert all(r["state"] == "done" and r["cpu_seconds"] > 0 and r["max_rss_mb"] > 1 for r in record.values())
    clear_ran(par)
    again = repro(root=par, jobs=3, progress=_quiet())
    assert {o.state for o in again.values()} == {State.UNCHANGED} and ran(par) == []


def test_independent_stages_run_at_the_same_time(tmp_path):
    # gen@a and gen@b each wait for the other to start: only a concurrent run passes.
    items = {"a": {"value": 1, "meet": ["b"], "meet_timeout": 1.5}, "b": {"value": 2, "meet": ["a"], "meet_timeout": 1.5}}
    proj = make_project(tmp_path / "p", items)
    serial = repro(root=proj, jobs=1, progress=_quiet())
    assert serial["gen@a"].state is State.FAILED
    # New values make both stale again (gen@b passed alone once gen@a had started).
    set_items(proj, {k: dict(v, value=v["value"] + 10) for k, v in items.items()})
    both = repro(root=proj, jobs=2, progress=_quiet())
    assert both["gen@a"].state is State.DONE and both["gen@b"].state is State.DONE
    assert both["total"].state is State.DONE and _status(proj) == {}


def test_failed_stage_stops_its_descendants_and_the_rerun_resumes(tmp_path, monkeypatch):
    items = {"a": {"value": 2}, "b": {"value": 3, "fail": True}, "c": {"value": 4}}
    proj = make_project(tmp_path / "p", items)
    monkeypatch.chdir(proj)
    res = CliRunner().invoke(app, ["repro", "--jobs", "2"])
    assert res.exit_code == 1, res.output
    assert "failed: gen@b: its command exited with status 1" in res.output
    assert "gen@b: asked to fail" in res.output  # the log's tail
    log = proj / "reports" / "repro" / "gen@b.log"
    assert "gen@b: asked to fail" in log.read_text()
    # The others finished and are committed; gen@b's descendants never ran.
    assert set(_lock_stages(proj)) == {"gen@a", "gen@c", "square@a", "square@c"}
    assert not {"square@b", "total"} & set(ran(proj))
    # gen@b wrote half its output before failing: none of it reached the cache.
    assert (proj / "out" / "gen" / "b.txt").read_text() == "half"
    assert hashlib.md5(b"half").hexdigest() not in _cached_md5s(proj)

    set_items(proj, dict(items, b={"value": 3}))
    clear_ran(proj)
    outcomes = repro(root=proj, jobs=2, progress=_quiet())
    assert sorted(ran(proj)) == ["gen@b", "square@b", "total"]
    assert outcomes["gen@a"].state is State.UNCHANGED and outcomes["total"].state is State.DONE
    assert (proj / "out" / "total.txt").read_text() == "29" and _status(proj) == {}


def test_stale_outputs_are_removed_before_the_command_runs(tmp_path):
    proj = make_project(tmp_path / "p", ITEMS)
    repro(root=proj, jobs=2, progress=_quiet())
    set_items(proj, dict(ITEMS, b={"value": 5, "fail_early": True}))
    outcomes = repro(root=proj, jobs=2, progress=_quiet())
    assert outcomes["gen@b"].state is State.FAILED
    # The old output is gone, so it cannot pass for the new params' result.
    assert not (proj / "out" / "gen" / "b.txt").exists()
    assert "gen@b" in _status(proj)
    # Reverting the edit: DVC's run cache restores the committed output without running anything.
    set_items(proj, ITEMS)
    clear_ran(proj)
    back = repro(root=proj, jobs=2, progress=_quiet())
    assert ran(proj) == [] and back["gen@b"].state is State.DONE
    assert (proj / "out" / "gen" / "b.txt").read_text() == "3" and _status(proj) == {}


def test_unknown_target_is_named(tmp_path):
    proj = make_project(tmp_path / "p", ITEMS)
    with pytest.raises(ReproError, match="cannot plan the stages of nosuch"):
        repro(["nosuch"], root=proj, progress=_quiet())
