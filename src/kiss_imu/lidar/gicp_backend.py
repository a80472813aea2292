"""small_gicp scan-to-scan registration (GICP with a KD-tree, or VGICP with a Gaussian voxel map).

Each scan is range-cropped, deskewed with the previous sweep's motion (constant velocity,
`transforms.deskew`), downsampled, and aligned to the previous scan from the constant-velocity
guess.
"""

from __future__ import annotations

import logging

import numpy as np

from kiss_imu.config.icp import IcpParams
from kiss_imu.lidar.backend import Registration
from kiss_imu.lidar.transforms import deskew
from kiss_imu.lie import se3_exp, se3_log

log = logging.getLogger(__name__)


class SmallGicpBackend:
    def __init__(self, params: IcpParams):
        import small_gicp

        self._sg = small_gicp
        self._p = params
        self._pose = np.eye(4)
        self._delta = np.eye(4)
        self._target = None  # (cloud, tree) or a GaussianVoxelMap for VGICP
        self._periods = 1  # scan periods between the target and the next scan (skipped scans add one)

    def register(self, xyz: np.ndarray, dt_s: np.ndarray | None) -> Registration:
        p, sg = self._p, self._sg
        r2 = np.einsum("ij,ij->i", xyz, xyz)
        keep = (r2 <= p.max_range**2) & (r2 >= p.min_range**2)
        pts = np.asarray(xyz[keep], dtype=np.float64)
        if p.deskew != "none" and dt_s is not None:
            # Normalised over the whole sweep (as KISS-ICP does), not over the points kept: the
            # crop may leave points of a single time (0/0), and the sweep's span is the motion's.
            s = ((dt_s - dt_s.min()) / np.ptp(dt_s))[keep]
            pts = deskew(pts, s, self._delta)
        cloud, tree = sg.preprocess_points(pts, downsampling_resolution=p.gicp_downsampling,
                                           num_neighbors=p.gicp_neighbors, num_threads=p.num_threads)
        iterations, converged = 0, True
        if self._target is not None:
            guess = np.linalg.matrix_power(self._delta, self._periods)
            common = dict(init_T_target_source=guess, max_correspondence_distance=p.gicp_max_correspondence,
                          num_threads=p.num_threads, max_iterations=p.gicp_max_iterations)
            if p.gicp_type == "VGICP":
                res = sg.align(self._target, cloud, **common)
            else:
                res = sg.align(self._target[0], cloud, self._target[1], registration_type="GICP", **common)
            T = np.array(res.T_target_source)
            iterations, converged = int(res.iterations), bool(res.converged)
            if not np.isfinite(T).all():
                # Not registered: the odometry flags it diverged, predicts its pose and calls skip().
                # The target stays the last registered scan and the motion model is kept, as after
                # a scan with too few points (placing this scan at the old pose would put the next
                # scan's target, and the edge, one period behind). Its convergence flag stays the
                # backend's own: a diverged scan is not also a non-converged one.
                return Registration(pose=np.full((4, 4), np.nan), points=pts, n_points=cloud.size(),
                                    iterations=iterations, converged=converged)
            self._delta = T if self._periods == 1 else se3_exp(se3_log(T) / self._periods)
            self._pose = self._target_pose @ T
        self._target_pose, self._periods = self._pose.copy(), 1
        if p.gicp_type == "VGICP":
            vmap = sg.GaussianVoxelMap(p.gicp_voxel_resolution)
            vmap.insert(cloud)
            self._target = vmap
        else:
            self._target = (cloud, tree)
        return Registration(pose=self._pose.copy(), points=pts, n_points=cloud.size(),
                            iterations=iterations, converged=converged)

    def predict(self) -> np.ndarray:
        return self._pose @ self._delta

    def skip(self, pose: np.ndarray) -> None:
        # Scan-to-scan: the next scan still aligns to the last registered one, now a period further
        # back; its result is spread back over the periods for the motion model.
        self._pose = np.array(pose, dtype=np.float64)
        self._periods += 1
