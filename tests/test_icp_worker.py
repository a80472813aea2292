"""run_odometry's worker process (overlap + degeneracy beside the registration): same bits, errors surface."""

from __future__ import annotations

import numpy as np
import pytest

from kiss_imu.config.icp import IcpParams, OverlapParams
from kiss_imu.errors import InputError
from kiss_imu.io.artifacts import write_table
from kiss_imu.lidar import odometry
from kiss_imu.lidar.backend import Registration
from kiss_imu.lidar.edge_extras import WorkerError
from kiss_imu.lidar.odometry import run_odometry
from test_icp import T_IL
from test_icp_scene import sequence


@pytest.fixture(scope="module")
def scans():
    s, t_end, _ = sequence("rich", n_scans=12, n_az=1800, seed=8)
    s = list(s)
    s[6] = (s[6][0][:10], s[6][1][:10])  # a scan that is skipped: its edges take the other path
    return s, np.round(t_end * 1e9).astype(np.int64)


def _run(scans, icp, workers):
    s, t = scans
    return run_odometry(((i, x, d) for i, (x, d) in enumerate(s)), t, T_IL, icp, OverlapParams(), workers=workers)


@pytest.mark.parametrize("icp", [IcpParams(), IcpParams(backend="small_gicp")], ids=["kiss_icp", "small_gicp"])
def test_worker_thread_gives_the_in_process_bytes(scans, icp, tmp_path):
    a, b = _run(scans, icp, 0), _run(scans, icp, 1)
    assert a.failures == b.failures == {"too_few_points": 2}
    ea = write_table(a.edges, tmp_path / "a.parquet").read_bytes()
    assert ea == write_table(b.edges, tmp_path / "b.parquet").read_bytes()
    ov = a.edges.column("overlap").to_numpy()
    assert (ov[[5, 6]] == 0).all() and (ov[:5] > 0.5).all()  # scored where both scans have points


class _Backend:
    """Identity poses; scan `bad` comes back with 2-D points (prepare refuses them); `on_register` hooks."""

    def __init__(self, bad=None, on_register=None):
        self.k, self.bad, self.on_register = 0, bad, on_register

    def register(self, xyz, dt_s):
        self.k += 1
        if self.on_register:
            self.on_register(self.k)
        pts = xyz[:, :2] if self.k == self.bad else xyz
        return Registration(pose=np.eye(4), points=pts, n_points=len(pts), iterations=-1, converged=True)

    def predict(self):
        return np.eye(4)


def _run_with(scans, backend, workers=1):
    s, t = scans
    return run_odometry(((i, x, d) for i, (x, d) in enumerate(s)), t, T_IL, IcpParams(), OverlapParams(),
                        backend=backend, workers=workers)


@pytest.fixture
def procs(monkeypatch):
    """The worker processes run_odometry starts, recorded (to check how they were reaped)."""
    started = []

    class Recorded(odometry.ExtrasProcess):
        def __init__(self, *a):
            super().__init__(*a)
            started.append(self)

    monkeypatch.setattr(odometry, "ExtrasProcess", Recorded)
    return started


def test_a_worker_error_names_the_edge_and_its_traceback(scans, procs):
    with pytest.raises(InputError, match=r"expected shape \(N, 3\)"):  # in-process: the error itself
        _run_with(scans, _Backend(bad=4), workers=0)
    with pytest.raises(WorkerError, match=r"(?s)edge 2 \(scans 2-3\): edge extras worker failed:.*"
                                          r"InputError: scan points: expected shape \(N, 3\)"):
        _run_with(scans, _Backend(bad=4))  # the 4th registered scan is scan 3
    assert procs[-1].exitcode == 1  # reaped, with the worker's own exit code (it reported, then exited)


def test_a_worker_that_dies_is_reported_and_reaped(scans, procs):
    def kill_worker(k):
        if k == 5:
            procs[-1].kill()

    with pytest.raises(WorkerError, match=r"exited with code -9"):
        _run_with(scans, _Backend(on_register=kill_worker))
    assert procs[-1].exitcode == -9
    with pytest.raises(InputError, match="workers = 2"):
        _run_with(scans, _Backend(), workers=2)
