"""A tiny DVC project with trivial python stages, for `kiss-imu repro`'s tests.

gen@<key> -> square@<key> -> total, over params `items`. An item may ask its gen stage
to fail after writing part of its output (`fail: true`), to sleep, or to wait until other
gen stages have started (`meet: [keys]`, a rendezvous that only concurrent runs pass).
Every command run leaves a marker in ran/ (outside DVC's outputs) so tests see what ran.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

DVC_YAML = """\
stages:
  gen:
    foreach: ${items}
    do:
      cmd: python step.py gen ${key}
      deps:
        - step.py
      params:
        - items.${key}
      outs:
        - out/gen/${key}.txt
  square:
    foreach: ${items}
    do:
      cmd: python step.py square ${key}
      deps:
        - step.py
        - out/gen/${key}.txt
      outs:
        - out/square/${key}.txt
  total:
    cmd: python step.py total
    deps: [step.py, out/square]
    outs: [out/total.txt]
"""

STEP_PY = """\
import os, sys, time
from pathlib import Path
import yaml

kind, key = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "")
stage = f"{kind}@{key}" if key else kind
Path("ran").mkdir(exist_ok=True)
Path("ran", f"{stage}.{time.time_ns()}").write_text(os.environ.get("DVC_STAGE", ""))
items = yaml.safe_load(open("params.yaml"))["items"]
if kind == "gen":
    item = items[key]
    Path("sync").mkdir(exist_ok=True)
    Path("sync", key).touch()
    deadline = time.monotonic() + item.get("meet_timeout", 20)
    while not all(Path("sync", k).exists() for k in item.get("meet", [])):
        if time.monotonic() > deadline:
            sys.exit(f"gen@{key}: {item['meet']} never started beside it")
        time.sleep(0.02)
    time.sleep(item.get("sleep", 0))
    if item.get("fail_early"):
        sys.exit(f"gen@{key}: asked to fail before writing")
    out = Path("out/gen", f"{key}.txt")
    out.parent.mkdir(parents=True, exist_ok=True)
    if item.get("fail"):
        out.write_text("half")
        sys.exit(f"gen@{key}: asked to fail")
    out.write_text(str(item["value"]))
elif kind == "square":
    v = int(Path("out/gen", f"{key}.txt").read_text())
    Path("out/square").mkdir(parents=True, exist_ok=True)
    Path("out/square", f"{key}.txt").write_text(str(v * v))
else:
    Path("out/total.txt").write_text(str(sum(int(p.read_text()) for p in sorted(Path("out/square").glob("*.txt")))))
"""


def run(cmd: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}",
               DVC_NO_ANALYTICS="1")
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    if check:
        assert res.returncode == 0, f"{cmd} failed:\n{res.stdout}\n{res.stderr}"
    return res


def make_project(path: Path, items: dict) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "dvc.yaml").write_text(DVC_YAML)
    (path / "step.py").write_text(STEP_PY)
    (path / ".gitignore").write_text("/out/\n/ran/\n/sync/\n/logs/\n/reports/\n")
    set_items(path, items)
    run(["git", "init", "-q"], path)
    run(["dvc", "init", "-q"], path)
    run(["dvc", "config", "core.analytics", "false"], path)
    run(["git", "add", "-A"], path)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init"], path)
    return path


def set_items(path: Path, items: dict) -> None:
    (path / "params.yaml").write_text(yaml.safe_dump({"items": items}, sort_keys=False))
    for d in ("sync",):
        for f in (path / d).glob("*"):
            f.unlink()


def ran(path: Path) -> list[str]:
    """Stages whose command ran, in the order they started."""
    marks = sorted((path / "ran").glob("*"), key=lambda p: int(p.suffix[1:])) if (path / "ran").exists() else []
    return [p.stem for p in marks]


def clear_ran(path: Path) -> None:
    for p in (path / "ran").glob("*"):
        p.unlink()
