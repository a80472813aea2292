# Pseudo-labels (docs/training.md): which relative pose each edge is labelled with.
# The select stage scores both candidates either way (pgo.selection_z, pgo.deskew_overlap).
source: pgo          # pgo (pose graph on every edge; measured best, docs/training.md) | select (overlap rule) | icp (ICP edge)
