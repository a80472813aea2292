"""Training the IMU network: intervals, losses, the loop, pseudo-label refresh."""
