"""`kiss-imu repro` through Ray: a local two-CPU cluster started and stopped here."""

import io

import pytest

from kiss_imu.errors import ReproError
from kiss_imu.repro import State, repro
from kiss_imu.repro.progress import Progress
from reprofactory import make_project, run

ITEMS = {"a": {"value": 2, "sleep": 0.3}, "b": {"value": 3}, "c": {"value": 4}}


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")  # pinned in requirements-dev.txt; the pipeline never needs it
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    yield ray
    ray.shutdown()


def test_ray_run_leaves_the_lock_dvc_repro_leaves(tmp_path, local_ray):
    seq = make_project(tmp_path / "seq", ITEMS)
    par = make_project(tmp_path / "ray", ITEMS)
    run(["dvc", "repro"], seq)
    outcomes = repro(root=par, use_ray=True, resources=lambda stage: (1.0, 0.25), progress=Progress(io.StringIO()))
    assert {o.state for o in outcomes.values()} == {State.DONE}
    assert (seq / "dvc.lock").read_bytes() == (par / "dvc.lock").read_bytes()
    assert run(["dvc", "status"], par).stdout.strip().startswith("Data and pipelines are up to date")
    assert local_ray.is_initialized()  # a cluster this process did not start is left running


def test_a_stage_bigger_than_any_node_is_refused_before_anything_runs(tmp_path, local_ray):
    proj = make_project(tmp_path / "p", ITEMS)
    big = lambda stage: (64.0, 1.0) if stage.startswith("square") else (1.0, 0.25)  # noqa: E731
    with pytest.raises(ReproError, match=r"square@a asks for 64 CPUs and 1 GiB .* largest node .* 2 CPUs"):
        repro(root=proj, use_ray=True, resources=big, progress=Progress(io.StringIO()))
    assert not (proj / "out").exists() and not (proj / "dvc.lock").exists()
