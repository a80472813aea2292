"""The LiDAR-inertial pose graph (paper eq. 6): factors, LM solver, initialisation."""

import numpy as np

from kiss_imu.graph.factors import BiasFactors, ImuFactors, PoseFactors, Prior, States
from kiss_imu.graph.init import initial_states
from kiss_imu.graph.lm import ROBUST_KERNELS, Repreintegration, SolveResult, graph_cost, solve_chain

__all__ = ["States", "PoseFactors", "ImuFactors", "BiasFactors", "Prior", "Repreintegration", "SolveResult", "solve_chain",
           "graph_cost", "initial_states", "relative_poses", "ROBUST_KERNELS"]


def relative_poses(states: States, i=None, j=None) -> np.ndarray:
    """(E,4,4) pose of node j in node i (default: consecutive nodes k -> k+1)."""
    T = states.poses()
    if i is None:
        i, j = np.arange(len(states) - 1), np.arange(1, len(states))
    Ti, Tj = T[np.asarray(i)], T[np.asarray(j)]
    Rt = np.swapaxes(Ti[:, :3, :3], 1, 2)
    out = np.zeros_like(Tj)
    out[:, :3, :3] = Rt @ Tj[:, :3, :3]
    out[:, :3, 3] = np.einsum("eij,ej->ei", Rt, Tj[:, :3, 3] - Ti[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out
