# Pseudo-labels (docs/training.md): which relative pose each edge is labelled with.
# The select stage scores both candidates either way, with the overlap rule's settings below.
source: pgo          # pgo (pose graph on every edge; measured best, docs/training.md) | select (overlap rule) | icp (ICP edge)
deskew_overlap: true # deskew scans with each candidate's motion before scoring overlap
selection_z: 2.0     # ICP must lead PGO's overlap by this many standard errors (0 = plain comparison)
