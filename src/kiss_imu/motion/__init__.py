"""Motion analysis (paper Sec. III-C): window descriptors, GMM, class-balanced weights.

Submodules: `descriptors` (IMU windows -> feature vectors), `gmm` (standardisation, BIC
model selection, responsibilities, the stored model), `weights` (class-balanced weights,
occupancy, `window_weights_at`), `distances` (1-D Wasserstein distances, histograms).
Import them directly; this package imports nothing heavy.
"""
