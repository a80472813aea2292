"""Simulation speed: simulated seconds per wall second, per platform / LiDAR / bag format.

Run: .venv/bin/python benchmarks/bench_simulate.py [--duration 20]
Uses the shared definitions of conf/simulation/default.yaml; writes reports/bench_simulate.{md,csv}.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import os
import tempfile
import time
from pathlib import Path

import yaml

from kiss_imu.config.sim import SimulationParams
from kiss_imu.io.artifacts import write_text
from kiss_imu.sim.simulate import write_sequence

ROOT = Path(__file__).resolve().parent.parent
CASES = [  # (name, scene, platform, unit, lidar, format)
    ("wheeled garden VLP-16 ros1+lz4", "garden", "wheeled", "xsens", "vlp16", "ros1"),
    ("wheeled garden VLP-16 mcap+zstd", "garden", "wheeled", "xsens", "vlp16", "mcap"),
    ("quadruped forest OS1-32 mcap+zstd", "forest", "quadruped", "ouster_imu", "os1_32", "mcap"),
    ("quadruped forest OS1-32 sqlite3+zstd", "forest", "quadruped", "ouster_imu", "os1_32", "sqlite3"),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    base = yaml.safe_load((ROOT / "conf/simulation/default.yaml").read_text())
    rows = []
    for name, scene, plat, unit, lidar, fmt in CASES:
        base["sequences"] = {"b": {"scene": scene, "platform": plat, "unit": unit, "lidar": lidar, "seed": 1,
                                   "duration_s": args.duration, "format": fmt}}
        sim = SimulationParams.model_validate(base)
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            meta = write_sequence(sim, "b", Path(tmp))
            wall = time.perf_counter() - start
            mb = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file()) / 1e6
        rows.append([name, args.duration, round(wall, 2), round(args.duration / wall, 2), meta["counts"]["sweeps"],
                     meta["counts"]["points"], meta["scene"]["triangles"], round(mb, 1),
                     round(mb / args.duration, 2)])
    head = ["case", "sim_s", "wall_s", "sim_s_per_wall_s", "sweeps", "points", "triangles", "MB", "MB_per_sim_s"]
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    md += ["| " + " | ".join(str(v) for v in r) + " |" for r in rows]
    table = "\n".join(md)
    print(table)
    print(f"load average {os.getloadavg()[0]:.1f}")
    load = os.getloadavg()[0]
    title = (f"# Simulator speed (one process, this machine; load average {load:.1f} on {os.cpu_count()} cores)\n\n"
             "Wall time includes building the scene; the first case also pays the imports.\n\n")
    write_text(title + table + "\n", ROOT / "reports/bench_simulate.md")
    write_text("\n".join(",".join(str(v) for v in r) for r in [head] + rows) + "\n", ROOT / "reports/bench_simulate.csv")


if __name__ == "__main__":
    main()
