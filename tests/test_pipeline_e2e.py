"""The whole DVC graph on the tiny preset, in a scratch copy of the project.

Checks what a user relies on: `dvc repro` produces every artifact, a second `dvc repro`
does nothing, editing one sequence's seed dirties only that sequence's stages (and the
aggregate stages downstream of it), and rerunning a stage gives byte-identical outputs.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent

pytestmark = pytest.mark.slow


def _run(cmd, cwd, timeout=900):
    env = {k: v for k, v in os.environ.items() if not k.lower().startswith("kiss_icp_")}
    env["PATH"] = f"{BIN}:{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(cmd)} failed:\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
    return res.stdout + res.stderr


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    dst = tmp_path_factory.mktemp("proj")
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    for p in ("dvc.lock",):
        (dst / p).unlink(missing_ok=True)
    _run(["git", "init", "-q"], dst)
    _run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "add", "-A"], dst)
    _run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init"], dst)
    _run([str(BIN / "kiss-imu"), "params", "dataset=tiny"], dst)
    _run(["dvc", "repro"], dst, timeout=1200)
    return dst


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
    out = _run(["dvc", "status"], project)
    assert "up to date" in out.lower(), out
    params_path = project / "params.yaml"
    original = params_path.read_text()
    params = yaml.safe_load(original)
    seq = next(k for k, s in params["sequences"].items() if s["role"] == "test")
    params["simulation"]["sequences"][seq]["seed"] += 1
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = yaml.safe_load(_run(["dvc", "status", "--json"], project) or "{}") or {}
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
    out = _run([str(BIN / "kiss-imu"), "repro", "--jobs", "2"], project)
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
        status = yaml.safe_load(_run(["dvc", "status", "--json"], project) or "{}") or {}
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
        status = yaml.safe_load(_run(["dvc", "status", "--json"], project) or "{}") or {}
    finally:
        params_path.write_text(original)
    # Changed directly: the refine stage of every sequence, not icp or pgo (its own params section).
    assert {name.split("@")[0] for name in status} == {"refine"}, sorted(status)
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
    for stage in (f"simulate@{seq}", f"extract@{seq}", f"icp@{seq}", f"refine@{seq}"):
        _run(["dvc", "repro", "-f", "-s", stage], project)
    after = _lock_outs(project)
    assert before == after
