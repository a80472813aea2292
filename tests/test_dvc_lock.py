"""The committed dvc.lock is in step with params.yaml and dvc.yaml (README, 'dvc.lock').

A fresh clone's `make run` rewrites dvc.lock from what it ran; it leaves `git status` clean only if
the committed lock already says the same. Stage outputs' hashes cannot be checked without running
the pipeline, but what a lock can fall behind on cheaply is checked here: the stages it lists, their
commands, dependency and output paths, and every params value it recorded.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _load(path: Path):
    """Read YAML as DVC does (ruamel, YAML 1.2): PyYAML would read dvc.lock's 2e-05 as a string."""
    from ruamel.yaml import YAML
    return YAML(typ="safe", pure=True).load(path.read_text())


@pytest.fixture(scope="module")
def graph():
    from dvc.dependency.param import ParamsDependency
    from dvc.repo import Repo
    lock = _load(ROOT / "dvc.lock")["stages"]
    with Repo(str(ROOT)) as repo:
        stages = {st.name: {"cmd": st.cmd,
                            "deps": sorted(str(d.def_path) for d in st.deps if not isinstance(d, ParamsDependency)),
                            "params": sorted(k for d in st.deps if isinstance(d, ParamsDependency) for k in d.params),
                            "outs": sorted(str(o.def_path) for o in st.outs)}
                  for st in repo.index.stages}
    return lock, stages


def _dotted(values, key):
    for part in key.split("."):
        values = values[part]
    return values


def test_lock_lists_exactly_the_stages_of_dvc_yaml(graph):
    lock, stages = graph
    assert sorted(lock) == sorted(stages), (sorted(set(stages) - set(lock)), sorted(set(lock) - set(stages)))
    for name, st in stages.items():
        assert lock[name]["cmd"] == st["cmd"], name
        assert sorted(d["path"] for d in lock[name].get("deps", [])) == st["deps"], name
        assert sorted(o["path"] for o in lock[name].get("outs", [])) == st["outs"], name


def test_lock_params_equal_params_yaml(graph):
    lock, stages = graph
    params = _load(ROOT / "params.yaml")
    for name, st in stages.items():
        recorded = lock[name].get("params", {}).get("params.yaml", {})
        assert sorted(recorded) == st["params"], name
        for key, value in recorded.items():
            assert value == _dotted(params, key), f"dvc.lock {name}: {key} = {value!r}, params.yaml has " \
                                                  f"{_dotted(params, key)!r}: regenerate dvc.lock (make run)"


def test_lock_source_dependencies_exist(graph):
    """Dependencies that are tracked source (stages/, src/) exist: a renamed module leaves a stale lock."""
    lock, _ = graph
    for name, st in lock.items():
        for d in st.get("deps", []):
            if d["path"].startswith(("stages/", "src/")):
                assert (ROOT / d["path"]).exists(), f"dvc.lock {name}: dependency {d['path']} does not exist"


def test_gitignore_covers_what_make_run_writes(graph):
    """Every output of every stage, and the side files stages write, are ignored by git: make run
    leaves `git status` clean."""
    import subprocess
    _, stages = graph
    paths = sorted({o for st in stages.values() for o in st["outs"]}) + [
        "reports/timings/extract@x.json", "reports/icp/x.json", "reports/bench_icp.md", ".dvc/tmp/x", ".dvc/cache/x"]
    res = subprocess.run(["git", "check-ignore", "--no-index", *paths], cwd=ROOT, capture_output=True, text=True)
    ignored = set(res.stdout.split())
    assert ignored == set(paths), sorted(set(paths) - ignored)


def _covers(declared, key: str) -> bool:
    """DVC's rule: a stage that declares `a.b` depends on `a.b` and everything below it."""
    return any(key == d or key.startswith(d + ".") for d in declared)


@pytest.mark.parametrize("key, readers", [
    # the overlap rule: the select stage and the training-time refresh (and the report's caption)
    ("labels.selection_z", {"select", "train", "report"}),
    ("labels.deskew_overlap", {"select", "train", "report"}),
    # the learned graphs' residual-bias prior: the refresh and evaluate's learned variants
    ("train.learned_bias_prior_scale", {"train", "evaluate"}),
    ("train.epochs", {"train"}),
    # a setting of the graph itself: every stage that solves one
    ("pgo.w_icp", {"pgo", "refine", "train", "evaluate"}),
])
def test_a_param_reruns_only_the_stages_that_read_it(graph, key, readers):
    """Editing one key marks only its readers as changed (everything else reruns only if their
    inputs' hashes change): a training-only or select-only key must not rerun pgo and refine."""
    _, stages = graph
    direct = {name.split("@")[0] for name, st in stages.items() if _covers(st["params"], key)}
    assert direct == readers, key


def test_the_report_page_follows_every_edit_of_params_yaml(graph):
    """index.html shows params.yaml verbatim, so the report must rerun on any edit of it, also of a
    section it does not read (scaling.*) or of a comment; its declared params sections alone miss those."""
    _, stages = graph
    assert "params.yaml" in stages["report"]["deps"]
    assert not any(_covers(stages["report"]["params"], k) for k in ("scaling.default.cpus", "pgo.w_icp"))


def test_a_sequences_outage_spans_rerun_only_that_sequences_evaluation(graph):
    """Explicit outage spans live in sequences.<key>: editing one sequence's marks its extract (whose
    outputs do not change, so nothing between reruns), its evaluate and the report, not the other
    sequences' evaluations, which the outage rule in `evaluate` would all rerun."""
    _, stages = graph
    params = _load(ROOT / "params.yaml")
    keys = [k for k, s in params["sequences"].items() if s["role"] == "test"]
    assert len(keys) >= 2
    for key in keys:
        direct = {name for name, st in stages.items() if _covers(st["params"], f"sequences.{key}.outages")}
        assert direct == {f"extract@{key}", f"evaluate@{key}", "report"}, key
    # and none are left in the section every evaluation declares
    assert "outages" not in params["evaluate"]
    rule = {name for name, st in stages.items() if _covers(st["params"], "evaluate.auto_outages")}
    assert rule == {f"evaluate@{k}" for k in params["sequences"]} | {"report"}


def _section_modules():
    """{top-level params key: the source file of the model that validates it (and holds its defaults)}."""
    import inspect
    import typing

    from pydantic import BaseModel

    from kiss_imu.config.params import Params

    out = {}
    for name, field in Params.model_fields.items():
        # the section's model, or the value model of a dict of them (sequences, datasets)
        models = [t for t in (field.annotation, *typing.get_args(field.annotation))
                  if inspect.isclass(t) and issubclass(t, BaseModel)]
        module = inspect.getmodule(models[0] if models else Params)  # plain lists: their defaults live in Params
        out[name] = str(Path(module.__file__).resolve().relative_to(ROOT))
    return out


def test_a_stage_depends_on_the_code_that_gives_its_params_their_defaults(graph):
    """params.yaml need not spell out every key (a sequence's optional ones, a simulated sequence's
    motion): the models' defaults fill them in. A stage therefore depends on the config module of
    every section it declares, or a changed default would leave its cached outputs stale."""
    _, stages = graph
    modules = _section_modules()
    assert modules["pgo"] == "src/kiss_imu/config/pgo.py" and modules["sequences"] == "src/kiss_imu/config/sequence.py"
    for name, st in stages.items():
        need = {modules[p.split(".")[0]] for p in st["params"] if p.split(".")[0] in modules}
        assert need <= set(st["deps"]), (name, sorted(need - set(st["deps"])))


def _imported_files(script: Path) -> set[str]:
    """Project files a stage script runs: its `kiss_imu` and stage-module imports, function-local ones
    included, followed transitively (package `__init__`s with them). Not followed into config/ and
    errors.py: validation and defaults, where a stage's params are tracked by `params:` and their
    defaults by the test above."""
    src, stages_dir = ROOT / "src", ROOT / "stages"

    def files(name: str) -> list[Path]:
        parts = name.split(".")
        base = src if parts[0] == "kiss_imu" else stages_dir
        found = []
        for k in range(1, len(parts) + 1):  # every package on the way runs its __init__
            stem = base.joinpath(*parts[:k])
            for f in (stem / "__init__.py", stem.with_suffix(".py")):
                if f.is_file():
                    found.append(f)
        return found

    seen: set[str] = set()
    todo = [script]
    while todo:
        f = todo.pop()
        rel = f.relative_to(ROOT).as_posix()
        if rel in seen or rel.startswith("src/kiss_imu/config/") or rel == "src/kiss_imu/errors.py":
            continue
        seen.add(rel)
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                if name.split(".")[0] == "kiss_imu" or (stages_dir / f"{name.split('.')[0]}.py").is_file():
                    todo += files(name)
    return seen - {"src/kiss_imu/__init__.py"}


def test_every_stage_depends_on_the_project_code_it_runs(graph):
    """A stage whose deps miss a module it imports keeps its cached outputs when that code changes:
    `dvc status` clean over stale artifacts (the report stage read labels/metrics.py and io/tum.py
    without depending on them, a review found)."""
    _, stages = graph
    for name, st in stages.items():
        script = ROOT / next(w for w in st["cmd"].split() if w.startswith("stages/"))
        covered = lambda rel: any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in st["deps"])  # noqa: E731
        missing = sorted(f for f in _imported_files(script) if not covered(f))
        assert not missing, (name, missing)
