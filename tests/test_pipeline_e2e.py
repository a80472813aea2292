"""The whole DVC graph on the tiny preset, in a scratch copy of the project.

Checks what a user relies on: `dvc repro` produces every artifact, a second `dvc repro`
does nothing, editing one sequence's seed dirties only that sequence's stages (and the
aggregate stages downstream of it), and rerunning a stage gives byte-identical outputs.
"""

import re
from pathlib import Path

import pytest
import yaml

from scratch import BIN, run

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def project(tiny_graph):
    """A scratch copy with params from `kiss-imu params dataset=tiny` after `dvc repro` (conftest.py
    starts both at the first test of the session; this waits for them)."""
    tiny_graph.wait()
    return tiny_graph.cwd


def _lock_outs(project: Path) -> dict[str, str]:
    lock = yaml.safe_load((project / "dvc.lock").read_text())
    return {f"{name}:{o['path']}": o.get("md5", "")
            for name, st in lock["stages"].items() for o in st.get("outs", [])}


def test_repro_writes_every_artifact(project):
    params = yaml.safe_load((project / "params.yaml").read_text())
    for seq, s in params["sequences"].items():
        d = project / "data" / "extract" / s["dataset"] / s["role"] / seq
        assert (d / "imu.parquet").exists() and (d / "points.parquet").exists()
        assert (project / "data" / "labels" / s["dataset"] / s["role"] / f"{seq}.parquet").exists()
        for v in params["variants"]:
            assert (project / "data" / "eval" / s["dataset"] / s["role"] / seq / f"{v}.tum").exists()
    html = (project / "reports" / "index.html").read_text()
    for seq in params["sequences"]:
        assert seq in html


def test_second_repro_is_noop_and_seed_edit_is_local(project):
    out = run(["dvc", "status"], project)
    assert "up to date" in out.lower(), out
    params_path = project / "params.yaml"
    original = params_path.read_text()
    params = yaml.safe_load(original)
    seq = next(k for k, s in params["sequences"].items() if s["role"] == "test")
    params["simulation"]["sequences"][seq]["seed"] += 1
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = yaml.safe_load(run(["dvc", "status", "--json"], project) or "{}") or {}
    finally:
        params_path.write_text(original)
    changed = set(status)
    assert f"simulate@{seq}" in changed
    others = [k for k in params["sequences"] if k != seq]
    for k in others:
        assert not any(name.endswith(f"@{k}") for name in changed), (k, changed)
    # A test sequence never retrains a model.
    assert not any(name.startswith("train@") for name in changed), changed


def test_kiss_imu_repro_plans_the_whole_graph_and_finds_nothing_stale(project):
    # After dvc repro, the parallel runner must agree: every stage planned, none run, lock untouched.
    lock = (project / "dvc.lock").read_bytes()
    out = run([str(BIN / "kiss-imu"), "repro", "--jobs", "2"], project)
    n = len(yaml.safe_load(lock)["stages"])
    assert f"repro: {n} stages in" in out and f"{n} unchanged" in out, out[-2000:]
    assert " start " not in out
    assert (project / "dvc.lock").read_bytes() == lock


def test_evaluation_param_dirties_only_evaluate_and_report(project):
    params_path = project / "params.yaml"
    original = params_path.read_text()
    params = yaml.safe_load(original)
    params["evaluate"]["kappa_p"] *= 2
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = yaml.safe_load(run(["dvc", "status", "--json"], project) or "{}") or {}
    finally:
        params_path.write_text(original)
    names = {name.split("@")[0] for name in status}
    assert names == {"evaluate", "report"}, sorted(status)
    assert sum(name.startswith("evaluate@") for name in status) == len(params["sequences"])


def test_refine_param_dirties_only_refine_and_what_reads_it(project):
    params_path = project / "params.yaml"
    original = params_path.read_text()
    params = yaml.safe_load(original)
    params["refine"]["enabled"] = False
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = yaml.safe_load(run(["dvc", "status", "--json"], project) or "{}") or {}
    finally:
        params_path.write_text(original)
    # Changed directly: the refine stage of every sequence, not icp or pgo (its own params section),
    # and the report, which shows params.yaml verbatim and so follows every edit of it.
    assert {name.split("@")[0] for name in status} == {"refine", "report"}, sorted(status)
    assert sum(name.startswith("refine@") for name in status) == len(params["sequences"])
    # Downstream, the stages that read refine's outputs (and so rerun after it): select, train,
    # evaluate, report; icp and pgo do not.
    from dvc.repo import Repo
    with Repo(str(project)) as repo:
        readers = {st.name.split("@")[0] for st in repo.index.stages
                   if any(str(d.def_path).startswith("data/refine") for d in st.deps)}
    assert readers == {"select", "train", "evaluate", "report"}, sorted(readers)


def test_forced_rerun_is_byte_identical(project):
    before = _lock_outs(project)
    params = yaml.safe_load((project / "params.yaml").read_text())
    seq = next(iter(params["sequences"]))
    # One dvc call for the four (with -s, DVC runs its targets in the order given, each forced).
    stages = [f"simulate@{seq}", f"extract@{seq}", f"icp@{seq}", f"refine@{seq}"]
    out = run(["dvc", "repro", "-f", "-s", *stages], project)
    assert re.findall(r"Running stage '([^']+)'", out) == stages, out[-2000:]
    after = _lock_outs(project)
    assert before == after


def test_own_recording_walkthrough(project):
    """README's walkthrough on the run graph: a recording added with `kiss-imu add` as a test sequence of
    an existing dataset reruns only its own stages, the dataset's motion distances and the report."""
    from simconf import sim_params
    from kiss_imu.sim.simulate import write_sequence
    params_path = project / "params.yaml"
    dataset = next(iter(yaml.safe_load(params_path.read_text())["datasets"]))
    key = "own_mcap"
    rec = project / "data" / "recordings" / key
    rec.mkdir(parents=True)
    write_sequence(sim_params("mcap", "ouster"), "s", rec)
    assert "from_tf_static: true" in run([str(BIN / "kiss-imu"), "inspect", rec / "recording"], project)
    original = params_path.read_text()
    run([str(BIN / "kiss-imu"), "add", rec / "recording", "--dataset", dataset, "--role", "test", "--key", key,
         "--gt", rec / "gt.tum"], project)
    own = {f"{s}@{key}" for s in ("extract", "icp", "pgo", "refine", "select", "evaluate")}
    try:
        status = yaml.safe_load(run(["dvc", "status", "--json"], project) or "{}") or {}
        assert set(status) == own | {"report"}, sorted(status)  # report: params `sequences` changed
        ran = set(re.findall(r"Running stage '([^']+)'", run(["dvc", "repro"], project, timeout=600)))
        assert ran == own | {f"motion@{dataset}", "report"}, sorted(ran)
        assert key in (project / "reports" / "index.html").read_text()
        metrics = project / "data" / "eval" / dataset / "test" / key / "metrics.json"
        assert metrics.exists()
    finally:
        params_path.write_text(original)
