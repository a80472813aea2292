# What one stage of each kind reserves on a Ray node (`kiss-imu repro --ray`; docs/scaling.md).
# No stage reads this section, so changing it reruns nothing. memory_gb covers the peak
# resident memory measured on the default data with margin; cpus the cores a stage keeps busy.
default: {cpus: 1, memory_gb: 2}
resources:
  simulate: {cpus: 1, memory_gb: 2}
  extract:  {cpus: 1, memory_gb: 2}
  icp:      {cpus: 2, memory_gb: 2}   # registration in the stage plus the edge-extras worker process
  pgo:      {cpus: 1, memory_gb: 2}
  refine:   {cpus: 2, memory_gb: 2}   # registers again, with the same worker process
  select:   {cpus: 1, memory_gb: 2}
  gmm:      {cpus: 1, memory_gb: 2}
  motion:   {cpus: 1, memory_gb: 2}
  train:    {cpus: 1, memory_gb: 4}   # train.threads torch threads (1 by default)
  evaluate: {cpus: 1, memory_gb: 2}
  report:   {cpus: 1, memory_gb: 2}
