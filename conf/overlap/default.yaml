# Symmetric overlap score, paper eq. 7 (the `overlap` section; docs/icp.md).
# Defaults suit 16-64 beam spinning LiDARs; the paper's values for denser clouds are
# voxel_size 0.04 and distance 0.06 (too tight for 16 beams: true poses score ~0.7).
voxel_size: 0.2   # both scans are voxelised to this before scoring [m]
distance: 0.3     # a point overlaps if its nearest neighbour is within this [m]
max_range: 100.0  # points farther than this are not scored [m]
