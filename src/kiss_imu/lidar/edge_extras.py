"""Per-edge extras of the odometry (overlap score, degeneracy indicator, point-to-plane information),
in-process or in a worker process.

`EdgeExtras.step(points, T_l)` takes each registered scan in order and returns the edge's
(overlap, degeneracy, Information in the LiDAR frame) (None for the first scan). Each scan's
degeneracy voxel set with its normals (`PlaneCloud`) is built once: for its own indicator, and kept
as the target planes of the next edge's information (kiss_imu.lidar.information).
`ExtrasProcess` runs the same code in a forked child process so that it overlaps with the
registration on a second core. Threads do not: KISS-ICP releases the GIL while it registers, but
small_gicp and numpy's many small operations hold it (measured: one worker thread slowed the
registration by as much as it saved). Inputs cross the
pipe as exact float64 arrays (pickle), so the results are the in-process bits.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import traceback

import numpy as np

from kiss_imu.config.icp import IcpParams, OverlapParams
from kiss_imu.lidar.degeneracy import cloud_degeneracy, plane_cloud
from kiss_imu.lidar.information import point_to_plane_information
from kiss_imu.lidar.overlap import overlap, prepare


class EdgeExtras:
    """Overlap, degeneracy and information of consecutive scans; keeps the previous scan's clouds."""

    def __init__(self, icp: IcpParams, ov: OverlapParams):
        self.icp, self.ov, self.prev, self.prev_planes = icp, ov, None, None

    def step(self, points: np.ndarray, T_l: np.ndarray | None):
        prep = prepare(points, self.ov.voxel_size, self.ov.max_range)
        planes = plane_cloud(points, self.icp.degeneracy_voxel, self.icp.degeneracy_neighbors)
        (prev, self.prev), (prev_planes, self.prev_planes) = (self.prev, prep), (self.prev_planes, planes)
        if T_l is None:
            return None
        score = overlap(prev, prep, T_l, self.ov.distance)  # 0 when either scan is empty
        deg = cloud_degeneracy(planes, self.icp.degeneracy_neighbors)  # NaN when too few
        # Correspondences gated at the overlap distance: an inlier is a point the overlap score counts
        # as overlapping (docs/icp.md, 'Information of an edge', for why not a wider gate).
        info = point_to_plane_information(prev_planes, planes.points, T_l, self.ov.distance,
                                          self.icp.information_sigma_floor)  # NaN when not determined
        return float(score), float(deg), info


class WorkerError(RuntimeError):
    pass


class ExtrasProcess:
    """EdgeExtras in a child process: `submit` in scan order, `result(k)` for the k-th submission.

    The child is forked (it inherits the loaded modules: no second ~1.5 s of imports) before any
    registration runs. No threads on this side (they would contend for the GIL with the
    registration): `submit` writes to the pipe (blocking only while the child is behind, which
    bounds the queue), results are drained without blocking. `close` always reaps the child
    (killed if it does not exit in time); a failure in it raises WorkerError with its traceback.
    """

    def __init__(self, icp: IcpParams, ov: OverlapParams):
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        to_r, self._to_w = ctx.Pipe(duplex=False)
        self._from_r, from_w = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_serve, args=(to_r, self._to_w, self._from_r, from_w, icp, ov),
                                 name="edge-extras", daemon=True)
        self._proc.start()
        to_r.close()  # the child's ends: EOF reaches each side when the other exits
        from_w.close()
        self._results: list = []
        self._ended = False  # the child's output is over (EOF or its error message)
        self._broken = False  # its input is: it died; result() reads what it left

    def _drain(self, block: bool) -> None:
        try:
            while not self._ended and (block or self._from_r.poll()):
                msg = self._from_r.recv()
                self._results.append(msg)
                if _is_error(msg):
                    self._ended = True
                block = False
        except (EOFError, OSError):
            self._ended = True

    def submit(self, points: np.ndarray, T_l: np.ndarray | None) -> None:
        self._drain(block=False)
        if self._ended or self._broken:
            return  # the failure is raised by result()
        try:
            self._to_w.send((np.ascontiguousarray(points, dtype=np.float64), T_l))
        except OSError:
            self._broken = True

    def ready(self, k: int) -> bool:
        self._drain(block=False)
        return len(self._results) > k or self._ended or self._broken

    def result(self, k: int):
        while len(self._results) <= k and not self._ended:
            self._drain(block=True)
        if len(self._results) > k and not _is_error(self._results[k]):
            return self._results[k]
        err = next((m for m in self._results if _is_error(m)), None)
        if err is not None:
            raise WorkerError(f"edge extras worker failed:\n{err[1]}")
        self._proc.join()
        raise WorkerError(f"edge extras worker exited with code {self._proc.exitcode} before its result {k}")

    @property
    def exitcode(self):
        return self._proc.exitcode

    def kill(self) -> None:
        self._proc.kill()
        self._proc.join()

    def close(self, timeout: float = 60.0) -> None:
        """Close the child's input (it exits when done) and reap it; kill it after `timeout` seconds."""
        self._to_w.close()
        self._proc.join(timeout)
        if self._proc.exitcode is None:
            self._proc.kill()
            self._proc.join()
        self._from_r.close()


def _is_error(msg) -> bool:
    return isinstance(msg, tuple) and len(msg) == 2 and msg[0] == "error"


def _serve(to_r, to_w, from_r, from_w, icp: IcpParams, ov: OverlapParams) -> None:
    """The child: results (or one ('error', traceback)) in input order until its input ends."""
    to_w.close()  # the parent's ends, inherited through fork
    from_r.close()
    try:
        extras = EdgeExtras(icp, ov)
        while True:
            try:
                points, T_l = to_r.recv()
            except EOFError:
                return
            from_w.send(extras.step(points, T_l))
    except Exception:
        from_w.send(("error", traceback.format_exc()))
        sys.exit(1)
