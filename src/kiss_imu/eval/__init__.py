"""Trajectory metrics (APE, the paper's RPE protocol, drift) and adaptive-PGO evaluation pieces."""
