"""Pseudo-label selection (ICP vs PGO by symmetric overlap) and supervisory states."""

from kiss_imu.labels.metrics import (edge_flags, interpolate_poses, label_error_stats, label_errors,
                                     summarize_label_errors)
from kiss_imu.labels.selection import (LABEL_COLUMNS, choose, choose_source, label_table, pgo_relative_poses,
                                       score_edge, score_margin, supervisory_states)

__all__ = ["LABEL_COLUMNS", "choose", "choose_source", "label_table", "pgo_relative_poses", "score_edge",
           "score_margin", "supervisory_states", "edge_flags", "interpolate_poses", "label_errors", "label_error_stats",
           "summarize_label_errors"]
