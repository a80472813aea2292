"""File formats: artifacts, trajectories, rosbags."""
