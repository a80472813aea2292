"""Imported first by every benchmark: the numeric libraries' CPU code paths pinned before numpy
loads, as every stage pins them (kiss_imu.cpu_paths), so a benchmark computes and times the
kernels the pipeline runs, on any x86 machine."""

from kiss_imu.cpu_paths import pin_cpu_paths

pin_cpu_paths()
