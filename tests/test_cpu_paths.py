"""Stages pin numpy's, OpenBLAS's and torch's CPU code paths before those libraries load, so that
artifacts are byte-identical across x86 machines (kiss_imu/cpu_paths.py)."""

from __future__ import annotations

import ast
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from kiss_imu.cpu_paths import PINNED_PATHS, cpu_flags, pin_cpu_paths

ROOT = Path(__file__).resolve().parent.parent
STAGES = ROOT / "stages"


def test_an_avx2_x86_machine_gets_every_variable_and_a_users_own_setting_stays():
    env = {"OPENBLAS_CORETYPE": "Zen"}
    done = pin_cpu_paths(env, machine="x86_64", flags={"avx2", "fma", "sse4_2"})
    assert env["OPENBLAS_CORETYPE"] == "Zen" and "OPENBLAS_CORETYPE" not in done
    assert done == {k: v for k, v in PINNED_PATHS.items() if k != "OPENBLAS_CORETYPE"}
    assert all(env[k] == v for k, v in done.items())


@pytest.mark.parametrize("machine, flags", [("aarch64", {"avx2", "fma"}), ("x86_64", {"sse4_2", "avx"}),
                                            ("x86_64", set())])
def test_nothing_is_pinned_off_x86_or_below_avx2(machine, flags):
    # Haswell kernels on a CPU without AVX2 would stop the process on an illegal instruction.
    env: dict[str, str] = {}
    assert pin_cpu_paths(env, machine=machine, flags=flags) == {} and env == {}


def test_the_late_load_warning_names_only_a_pin_that_came_too_late():
    """A benchmark pins first, then imports a stage helper that pins again after numpy loaded: that
    second call has nothing to set and must not warn; a first call after numpy must (on a machine
    where anything is pinned at all)."""
    pins = platform.machine().lower() in ("x86_64", "amd64") and {"avx2", "fma"} <= cpu_flags()
    env = {k: v for k, v in os.environ.items() if k not in PINNED_PATHS}
    code = ("import logging, sys; logging.basicConfig(level=logging.WARNING); "
            "from kiss_imu.cpu_paths import pin_cpu_paths; {first}import numpy; print(sorted(pin_cpu_paths()))")
    for first, warns in (("pin_cpu_paths(); ", False), ("", pins)):
        r = subprocess.run([sys.executable, "-c", code.format(first=first)], env=env, cwd=ROOT,
                           capture_output=True, text=True, check=True)
        assert ("numpy already loaded" in r.stderr) is warns, (first, r.stderr)
        assert (r.stdout.strip() == "[]") is not warns


def test_cpu_flags_are_read_from_the_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: X\nflags\t\t: fpu sse2 avx2 fma\n\nprocessor\t: 1\n")
    assert cpu_flags(info) == {"fpu", "sse2", "avx2", "fma"}
    assert cpu_flags(tmp_path / "missing") == set()


def _first_import(path: Path) -> str | None:
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.module == "__future__":
            continue
        if isinstance(node, ast.Import):
            return node.names[0].name
        if isinstance(node, ast.ImportFrom):
            return node.module
    return None


def test_every_stage_script_imports_the_pin_before_anything_else():
    scripts = [p for p in sorted(STAGES.glob("*.py")) if p.name not in ("_stage.py", "layout.py")]
    assert len(scripts) >= 11
    assert {p.name: _first_import(p) for p in scripts} == {p.name: "_stage" for p in scripts}
    # and _stage pins before it imports anything of the project that loads numpy
    body = (STAGES / "_stage.py").read_text()
    assert "\nPINNED = pin_cpu_paths()\n" in body
    assert body.index("\nPINNED = pin_cpu_paths()\n") < body.index("from kiss_imu.config import")


def test_a_stage_process_runs_numpy_and_torch_at_the_avx2_level():
    """In a fresh process with none of the variables set, as a stage starts: numpy's AVX-512
    dispatch targets are off and torch runs its AVX2 kernels, whatever more this CPU has."""
    env = {k: v for k, v in os.environ.items() if k not in PINNED_PATHS}
    code = ("import sys, json; sys.path.insert(0, 'stages'); import _stage, numpy, torch\n"
            "from numpy._core._multiarray_umath import __cpu_features__ as f\n"
            "print(json.dumps({'v4': f['X86_V4'], 'icl': f['AVX512_ICL'], 'v3': f['X86_V3'],\n"
            "                  'torch': torch.backends.cpu.get_cpu_capability(), 'pinned': _stage.PINNED}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if not {"avx2", "fma"} <= cpu_flags():  # a CPU below AVX2 keeps its own kernels
        assert got["pinned"] == {} and got["torch"] != "AVX2"
        return
    assert got["pinned"] == PINNED_PATHS
    assert not got["v4"] and not got["icl"] and got["v3"]
    assert got["torch"] == "AVX2"


def test_the_tests_and_every_benchmark_run_on_the_pinned_paths():
    """The suite's own process (tests/conftest.py pins before any test module loads numpy) and every
    benchmark script (its first import is benchmarks/_pinned.py) compute with the stages' kernels."""
    from numpy._core._multiarray_umath import __cpu_features__ as f
    import torch

    if {"avx2", "fma"} <= cpu_flags():
        assert {k: os.environ.get(k) for k in PINNED_PATHS} == PINNED_PATHS
        assert not f["X86_V4"] and not f["AVX512_ICL"] and f["X86_V3"]
        assert torch.backends.cpu.get_cpu_capability() == "AVX2"
    scripts = [p for p in sorted((ROOT / "benchmarks").glob("*.py")) if p.name != "_pinned.py"]
    assert len(scripts) >= 20
    assert {p.name: _first_import(p) for p in scripts} == {p.name: "_pinned" for p in scripts}
