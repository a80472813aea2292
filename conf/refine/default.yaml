# The refine stage (docs/icp.md, "Refinement pass"): every sweep deskewed again with the pgo
# stage's trajectory (poses, velocities, the graph's biases), registered again, and the graph
# re-solved on those edges; select, train and evaluate read the refined edges and graph.
enabled: true  # false: the refine stage passes the icp and pgo artifacts through unchanged
map_warmup_s: 15.0  # KISS-ICP's first map from a backward pass over the first 2 x 15 s (docs/icp.md, "Map warm-up"); 0 = empty map
