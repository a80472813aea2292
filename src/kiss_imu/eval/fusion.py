"""Inference-time PGO over a whole sequence: the evaluate stage's name for the one sequence graph.

Every variant (fixed or adaptive weights, raw or corrected IMU, outages) is
``kiss_imu.graph.sequence.solve_sequence``; this module keeps the evaluation's vocabulary.
"""

from kiss_imu.graph.sequence import Edges, SequenceResult, Solver, Weights, solve_sequence

FusionResult = SequenceResult
fuse = solve_sequence

__all__ = ["Edges", "Weights", "Solver", "FusionResult", "fuse"]
