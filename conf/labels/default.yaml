# Pseudo-labels (docs/training.md): which relative pose each edge is labelled with.
# The select stage scores both candidates either way (pgo.selection_z, pgo.deskew_overlap).
source: select       # select (overlap rule) | pgo (pose graph on every edge) | icp (ICP edge on every edge)
