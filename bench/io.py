"""Benchmark: canonical scan I/O (binary PLY vs numpy .npy) and each driver on the real data sets.

Prints a table; run `python bench/io.py` (SCANFLOW_DATA as for the tests). Not part of the test suite.
"""

import os
import platform
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers import read_scan_file  # noqa: E402
from scanflow.config import data_root  # noqa: E402
from scanflow.scan import Scan  # noqa: E402
from scanflow.scanfile import read_scan, write_scan  # noqa: E402

REAL = [
    ("3dtk_dat/scan000.3d", "3dtk-uos", {}),
    ("e57_pump_libe57/pumpAVisualReferenceImage.e57", "e57", {}),
    ("pdal_las_laz_ptx_samples/autzen_trim.laz", "las", {}),
    ("pdal_las_laz_ptx_samples/1.2-with-color.ptx", "ptx", {}),
    ("stanford_bunny_range_scans/bun000.ply", "ply", {}),
    ("pjlab_lidar_camera_pair/0.pcd", "ascii", {"columns": ["x", "y", "z", "reflectance"], "skip_lines": 11}),
]


def measure(fn, repeat=3):
    """Best wall time of ``repeat`` runs and the peak traced memory (MB) of one."""
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    best = min(_timed(fn) for _ in range(repeat))
    return best, peak


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def synthetic(n):
    rng = np.random.default_rng(0)
    return Scan(
        xyz=rng.normal(size=(n, 3)) * 10,
        reflectance=rng.random(n, dtype=np.float32),
        row=np.arange(n, dtype=np.int32) % 1000,
        column=np.arange(n, dtype=np.int32) // 1000,
        rgb=rng.integers(0, 255, size=(n, 3), dtype=np.uint8),
        meta={"scan_id": "bench"},
    ).validated("bench")


def main():
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (81_360, 2_000_000):
            scan = synthetic(n)
            ply, npy = Path(tmp) / "s.ply", Path(tmp) / "s.npy"
            arr = np.zeros(n, dtype=[("xyz", "<f8", 3), ("r", "<f4"), ("row", "<i4"), ("col", "<i4"), ("rgb", "u1", 3)])
            arr["xyz"], arr["r"], arr["row"], arr["col"], arr["rgb"] = scan.xyz, scan.reflectance, scan.row, scan.column, scan.rgb
            for label, fn in [
                ("canonical PLY write", lambda: write_scan(ply, scan)),
                ("canonical PLY read", lambda: read_scan(ply)),
                (".npy write", lambda: np.save(npy, arr)),
                (".npy read", lambda: np.load(npy)),
            ]:
                t, peak = measure(fn)
                rows.append((f"{label}, {n:,} points", t, peak, (ply if "PLY" in label else npy).stat().st_size / 1e6 if (ply if "PLY" in label else npy).exists() else 0))
        root = data_root()
        for rel, driver, options in REAL:
            path = root / rel
            if not path.exists():
                rows.append((f"{driver}: {rel} (absent)", float("nan"), float("nan"), 0))
                continue
            n = len(read_scan_file(path, driver, **options))
            t, peak = measure(lambda: read_scan_file(path, driver, **options))
            rows.append((f"read {driver}: {Path(rel).name}, {n:,} points", t, peak, path.stat().st_size / 1e6))
    print(f"# scanflow I/O benchmark - {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, {time.strftime('%Y-%m-%d')}")
    print(f"| {'operation':<58} | {'best of 3 (s)':>13} | {'peak MB':>8} | {'file MB':>8} |")
    print(f"|{'-' * 60}|{'-' * 15}:|{'-' * 9}:|{'-' * 9}:|")
    for label, t, peak, size in rows:
        print(f"| {label:<58} | {t:>13.4f} | {peak:>8.1f} | {size:>8.2f} |")


if __name__ == "__main__":
    main()
