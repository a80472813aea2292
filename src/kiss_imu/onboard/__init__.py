"""Bringing a user's own recording in: `kiss-imu inspect` (what a bag holds and what its
`sequences.<key>` entry should say) and `kiss-imu add` (append that entry to params.yaml).

No DVC stage depends on this package, so editing it reruns nothing; it reuses `kiss_imu.io`
for reading bags and decoding clouds (one decoder for the whole project).
"""
