"""dvc.yaml and stages/layout.py name the same paths for every stage of params.yaml."""

from pathlib import Path

import importlib.machinery

import yaml

import layout
from kiss_imu.config import load_params

ROOT = Path(__file__).resolve().parent.parent


def _expected(params, name: str, key: str) -> set[str]:
    rel = lambda p: str(Path(p).relative_to(layout.ROOT))  # noqa: E731
    if name == "simulate":
        return {rel(layout.raw_dir(key))}
    if name == "extract":
        return {rel(layout.extract_dir(params, key))}
    if name == "icp":
        return {rel(layout.icp_path(params, key))}
    if name == "pgo":
        return {rel(layout.pgo_path(params, key))}
    if name == "refine":
        return {rel(layout.refined_icp_path(params, key)), rel(layout.refined_pgo_path(params, key))}
    if name == "select":
        return {rel(layout.labels_path(params, key))}
    if name == "gmm":
        return {rel(layout.gmm_dir(key))}
    if name == "motion":
        return {rel(layout.motion_path(key))}
    if name == "train":
        ds, variant = key.split("-", 1)
        d = layout.model_dir(ds, variant)
        return {rel(d / "model.pt"), rel(d / "metrics.json"), rel(d / "curves.csv")}
    if name == "evaluate":
        return {rel(layout.eval_dir(params, key))}
    if name == "report":
        # run.html and timings.csv are side files: they change between identical runs
        return {rel(layout.REPORTS / n) for n in ("index.html", "metrics.csv", "ttests.csv", "label_errors.csv")}
    raise AssertionError(f"stage {name} unknown to this test")


def test_dvc_outs_match_layout():
    from dvc.repo import Repo
    params = load_params(ROOT / "params.yaml")
    with Repo(str(ROOT)) as repo:
        stages = list(repo.index.stages)
    seen = set()
    for st in stages:
        name, _, key = st.addressing.partition("@")
        outs = {str(Path(o.def_path)) for o in st.outs}
        assert outs == _expected(params, name, key), st.addressing
        seen.add(name)
    assert seen == {"simulate", "extract", "icp", "pgo", "refine", "select", "gmm", "motion", "train",
                    "evaluate", "report"}
    n_seq = len(params.sequences)
    n_names = sum(1 for s in stages if s.addressing.startswith("extract@"))
    assert n_names == n_seq


def test_every_stage_runs_an_existing_script():
    doc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    for name, st in doc["stages"].items():
        cmd = (st.get("do") or st)["cmd"]
        script = cmd.split()[1]
        assert cmd.startswith("python stages/") and (ROOT / script).exists(), (name, cmd)


def test_no_stage_script_shadows_a_module():
    """Stage scripts run with stages/ first on sys.path: a script named like a module
    (stages/select.py once hid the standard library's `select`) breaks every stage."""
    import sys
    stages = str(ROOT / "stages")
    rest = [p for p in sys.path if p != stages]
    for script in (ROOT / "stages").glob("*.py"):
        name = script.stem
        clash = name in sys.stdlib_module_names or importlib.machinery.PathFinder.find_spec(name, rest)
        assert not clash, f"stages/{script.name} shadows the module {name!r}; rename it"
