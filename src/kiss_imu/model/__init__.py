"""The CNN-GRU IMU network."""
