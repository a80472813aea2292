# report: the self-contained HTML/CSV report (docs/report.md).
title: KISS-IMU evaluation report
max_plot_points: 1500      # trajectories are decimated to this many points per curve in the SVG figures
ttest_pairs: [[lidar_only, baseline], [lidar_only, full], [baseline, full], [plain, gmm], [gmm, full], [adaptive, full]]  # paired t-tests of per-pose APE
significance: 0.05         # p-value below which a difference is called significant
rpe_tolerance: 0.015       # claim gmm < plain: a relative mean-RPE difference within +-1.5 % is the seed spread (over 2 sd; benchmarks/seed_spread.py, docs/report.md)
