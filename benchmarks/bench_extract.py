"""Extraction throughput (MB/s of bag, messages/s) and peak memory, short vs 5x longer recording.

Each extraction runs in a fresh subprocess; its peak RSS is VmHWM from /proc/self/status
(getrusage's ru_maxrss survives exec on Linux, so it would report the parent's peak).
Bags are written by another subprocess; an import-only subprocess gives the baseline. Recordings: VLP-16-sized sweeps (16 x 1800
points, Velodyne layout, 10 Hz) with a 400 Hz IMU, written with rosbags.

    .venv/bin/python benchmarks/bench_extract.py [--scans 30] [--formats ros1,mcap]

Writes reports/bench_extract.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import csv
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))


def _peak_rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise RuntimeError("no VmHWM in /proc/self/status (Linux only)")


def _worker(bag: str, out: str) -> None:
    import bagfactory as bf
    from kiss_imu.io.extract import extract_sequence
    params = bf.sequence_params("velodyne", stamp="start")
    t = time.perf_counter()
    s = extract_sequence(Path(bag), params, Path(out))
    dt = time.perf_counter() - t
    print(json.dumps({"seconds": dt, "maxrss_kb": _peak_rss_kb(),
                      "messages": s["lidar"]["messages"] + s["imu"]["messages"], "scans": s["lidar"]["scans_kept"]}))


def _baseline() -> None:
    import bagfactory  # noqa: F401  (same imports as a worker, no extraction)
    import kiss_imu.io.extract  # noqa: F401
    print(json.dumps({"maxrss_kb": _peak_rss_kb()}))


def _write(tmp: Path, fmt: str, n_scans: int) -> Path:
    import numpy as np
    import bagfactory as bf
    rng = np.random.default_rng(n_scans)
    ts = bf.typestore(fmt)
    t0 = 1_700_000_000_000_000_000

    def messages():
        for i in range(n_scans * 40):  # 400 Hz IMU
            t = t0 + i * 2_500_000
            yield "/imu", "sensor_msgs/msg/Imu", t, bf.imu_msg(ts, t, [0, 0, 0.01], [0, 0, 9.81])
            if i % 40 == 39:
                sw = bf.make_sweep(rng, t - bf.SWEEP_NS + 2_500_000, n_rings=16, n_cols=1800, nan_fraction=0.05)
                yield "/points", "sensor_msgs/msg/PointCloud2", t, bf.cloud_msg(ts, sw, "velodyne", rng=rng)
    path = tmp / f"{fmt}_{n_scans}{'.bag' if fmt.startswith('ros1') else ''}"
    bf.write_bag(path, fmt, messages())  # streamed: the writer holds one message at a time
    return path


def _size(p: Path) -> int:
    return p.stat().st_size if p.is_file() else sum(f.stat().st_size for f in p.iterdir())


def _run(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scans", type=int, default=30, help="scans in the short recording (long: 5x)")
    ap.add_argument("--formats", default="ros1,mcap")
    ap.add_argument("--worker", nargs=2)
    ap.add_argument("--baseline", action="store_true")
    ap.add_argument("--write", nargs=3, metavar=("DIR", "FORMAT", "SCANS"))
    a = ap.parse_args()
    if a.worker:
        return _worker(*a.worker)
    if a.write:
        print(json.dumps({"path": str(_write(Path(a.write[0]), a.write[1], int(a.write[2])))}))
        return None
    if a.baseline:
        return _baseline()
    base = _run(["--baseline"])["maxrss_kb"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for fmt in a.formats.split(","):
            for n in (a.scans, 5 * a.scans):
                bag = Path(_run(["--write", str(tmp), fmt, str(n)])["path"])
                r = _run(["--worker", str(bag), str(tmp / f"out_{fmt}_{n}")])
                mb = _size(bag) / 1e6
                rows.append({"format": fmt, "scans": n, "bag_MB": round(mb, 1), "messages": r["messages"],
                             "seconds": round(r["seconds"], 3), "MB_per_s": round(mb / r["seconds"], 1),
                             "msgs_per_s": round(r["messages"] / r["seconds"]),
                             "peak_rss_MB": round(r["maxrss_kb"] / 1024, 1),
                             "rss_over_import_MB": round((r["maxrss_kb"] - base) / 1024, 1)})
                shutil.rmtree(bag) if bag.is_dir() else bag.unlink()
    for fmt in a.formats.split(","):
        short, long_ = [r for r in rows if r["format"] == fmt]
        long_["rss_ratio_long_short"] = round(long_["peak_rss_MB"] / short["peak_rss_MB"], 3)
        short["rss_ratio_long_short"] = 1.0
    cols = list(rows[0])
    lines = [f"# Extraction benchmark\n", f"Import-only baseline RSS: {base / 1024:.1f} MB. "
             f"Command: `.venv/bin/python benchmarks/bench_extract.py --scans {a.scans} --formats {a.formats}`\n",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    (ROOT / "reports").mkdir(exist_ok=True)
    (ROOT / "reports" / "bench_extract.md").write_text(text)
    with open(ROOT / "reports" / "bench_extract.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)


if __name__ == "__main__":
    main()
