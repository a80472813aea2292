"""Shared test set-up: stage scripts' helpers (stages/layout.py) are importable; the tiny graph of
tests/test_pipeline_e2e.py runs in the background while the other tests run."""

import os
import sys
from pathlib import Path

from kiss_imu.cpu_paths import pin_cpu_paths

# First, before any test module loads numpy: the tests compute with the CPU code paths every stage
# pins (kiss_imu.cpu_paths), so their measured bounds hold on another x86 machine as they do here.
pin_cpu_paths()

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))

# KISS-ICP reads kiss_icp_* variables over its config; tests must not inherit any.
for _name in [n for n in os.environ if n.lower().startswith("kiss_icp_")]:
    del os.environ[_name]


# The `dvc repro` of the tiny preset that tests/test_pipeline_e2e.py checks is about half the suite's
# time, one stage process at a time: it starts at the first test and the e2e tests run last, so the
# other tests use a second core meanwhile. Same command, same checks.
E2E = "test_pipeline_e2e.py"


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: item.path.name == E2E)  # stable: the rest keep their order


@pytest.fixture(scope="session", autouse=True)
def tiny_graph(request, tmp_path_factory):
    """`dvc repro` of the tiny preset in a scratch copy, started (not waited for) if e2e tests run."""
    if not any(item.path.name == E2E for item in request.session.items):
        yield None
        return
    from scratch import BIN, Background, copy_project, run
    try:
        dst = copy_project(tmp_path_factory.mktemp("proj"))
        run([BIN / "kiss-imu", "params", "dataset=tiny"], dst)
        job = Background(["dvc", "repro"], dst, log=dst.parent / "tiny_dvc_repro.log", timeout=1200)
    except Exception as exc:  # raised by the e2e tests' fixture, not as an error of every test
        job = _Failed(exc)
    yield job
    job.stop()


class _Failed:
    def __init__(self, exc):
        self.exc = exc

    def wait(self):
        raise self.exc

    def stop(self):
        pass
