"""KISS-ICP (scan-to-map, adaptive threshold, deskewing from per-point times) through its Python API."""

from __future__ import annotations

import logging
import os

import numpy as np

from kiss_imu.config.icp import IcpParams
from kiss_imu.errors import ParamsError
from kiss_imu.lidar.backend import Registration

log = logging.getLogger(__name__)


def _refuse_env_overrides() -> None:
    # KISSConfig is a pydantic BaseSettings with env_prefix "kiss_icp_" (case-insensitive): such a
    # variable would silently override params.yaml and break the DVC cache's premise.
    found = sorted(k for k in os.environ if k.lower().startswith("kiss_icp_"))
    if found:
        raise ParamsError(f"environment variable(s) {found} would override the icp params of KISS-ICP; "
                          "unset them (configure KISS-ICP through params.yaml `icp:` only)")


class KissIcpBackend:
    def __init__(self, params: IcpParams):
        _refuse_env_overrides()
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP
        from kiss_icp.preprocess import Preprocessor

        cfg = load_config(None)
        cfg.data.max_range = params.max_range
        cfg.data.min_range = params.min_range
        cfg.data.deskew = params.deskew != "none"  # imu: the constant-velocity fallback
        cfg.mapping.voxel_size = params.voxel_size
        cfg.mapping.max_points_per_voxel = params.max_points_per_voxel
        cfg.registration.max_num_iterations = params.max_iterations
        cfg.registration.convergence_criterion = params.convergence_criterion
        cfg.registration.max_num_threads = params.num_threads
        cfg.adaptive_threshold.initial_threshold = params.initial_threshold
        cfg.adaptive_threshold.min_motion_th = params.min_motion_th
        self._odom = KissICP(config=cfg)
        self._deskewing = self._odom.preprocessor
        # KISS-ICP normalises per-point times by their span: constant times give 0/0 and abort
        # the process inside Sophus, so such scans go through a crop-only preprocessor.
        self._plain = Preprocessor(params.max_range, params.min_range, False, params.num_threads)

    def register(self, xyz: np.ndarray, dt_s: np.ndarray | None) -> Registration:
        # KissICP.register_frame's steps, in its order, with one change: the update step (adaptive
        # threshold, local map, motion model) runs only for a finite pose. A non-finite pose reaching
        # local_map.update aborts the process inside Sophus ("R is not orthogonal"), and a merged
        # diverged scan would stay in the map. Its pose and motion model are left as they were, for
        # predict() and skip().
        odom = self._odom
        pre = self._plain if dt_s is None else self._deskewing
        dt_s = np.zeros(len(xyz)) if dt_s is None else dt_s
        frame = pre.preprocess(np.ascontiguousarray(xyz, dtype=np.float64),
                               np.ascontiguousarray(dt_s, dtype=np.float64), odom.last_delta)
        source, frame_downsample = odom.voxelize(frame)
        sigma = odom.adaptive_threshold.get_threshold()
        guess = odom.last_pose @ odom.last_delta
        pose = np.array(odom.registration.align_points_to_map(
            points=source, voxel_map=odom.local_map, initial_guess=guess,
            max_correspondance_distance=3 * sigma, kernel=sigma))
        if np.isfinite(pose).all():
            odom.adaptive_threshold.update_model_deviation(np.linalg.inv(guess) @ pose)
            odom.local_map.update(frame_downsample, pose)
            odom.last_delta = np.linalg.inv(odom.last_pose) @ pose
            odom.last_pose = pose
        return Registration(pose=pose, points=np.asarray(frame), n_points=len(source), iterations=-1,
                            converged=True)

    def preload_map(self, frames, poses) -> int:
        """Fill the (empty) local map with registered sweeps at their poses in this run's frame, in
        the order given, as register() would have added them; returns the map's size
        (lidar/map_warmup.py). The adaptive threshold and the motion model stay fresh."""
        for frame, pose in zip(frames, poses):
            _, down = self._odom.voxelize(np.ascontiguousarray(frame, dtype=np.float64))
            self._odom.local_map.update(down, np.asarray(pose, dtype=np.float64))
        return len(self._odom.local_map.point_cloud())

    def predict(self) -> np.ndarray:
        return self._odom.last_pose @ self._odom.last_delta

    def skip(self, pose: np.ndarray) -> None:
        # KISS-ICP guesses last_pose @ last_delta and sets last_delta = last_pose^-1 @ new pose:
        # without this the scan after a skipped one starts a period behind, and its delta (the next
        # guess and the next sweep's deskew motion) spans two periods.
        self._odom.last_pose = np.array(pose, dtype=np.float64)
