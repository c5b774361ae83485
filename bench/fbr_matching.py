"""Benchmark: FBR's descriptor matching, OpenCV's brute-force matcher against scanflow's matrix products.

    python bench/fbr_matching.py [--features 5000 20000 50000] [--seed 0]

For each size N, two sets of N SIFT-like descriptors (whole numbers 0..255 of length about 512, as
OpenCV's SIFT gives them; a 10 M-point scan's panorama has 45-57 k) are matched both ways: the
nearest two of every query by ``cv2.BFMatcher(NORM_L2).knnMatch(k=2)`` and by
``scanflow.fbr.nearest_two``. Prints the wall time of each, their ratio (measured side by side, so the
host's load cancels) and whether the two agree bit for bit (indices and float32 distances).
Not part of the test suite; results go to BENCHMARKS.md.
"""

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scanflow.fbr import nearest_two  # noqa: E402


def sift_like(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.gamma(0.6, 30.0, (n, 128)) * (rng.random((n, 128)) < 0.7)
    d *= 512.0 / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return np.clip(np.rint(d), 0, 255).astype(np.float32)


def opencv_nearest_two(query: np.ndarray, train: np.ndarray):
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(query, train, k=2)
    return (np.array([m[0].trainIdx for m in knn]), np.array([m[0].distance for m in knn], np.float32),
            np.array([m[1].distance for m in knn], np.float32))  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--features", type=int, nargs="+", default=[5000, 20000, 50000])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"{time.strftime('%Y-%m-%d %H:%M')} {platform.node()} {os.cpu_count()} cores, OpenCV {cv2.__version__}")
    print("| features a x b | OpenCV BFMatcher s | scanflow nearest_two s | ratio | identical |")
    print("|---|---:|---:|---:|---|")
    all_same = True
    for n in args.features:
        query, train = sift_like(rng, n), sift_like(rng, n)
        t0 = time.perf_counter()
        ref = opencv_nearest_two(query, train)
        t1 = time.perf_counter()
        ours = nearest_two(query, train)
        t2 = time.perf_counter()
        same = all(np.array_equal(x, y) for x, y in zip(ours, ref))
        all_same &= same
        print(f"| {n} x {n} | {t1 - t0:.2f} | {t2 - t1:.2f} | {(t1 - t0) / (t2 - t1):.1f} | {'yes' if same else 'NO'} |")
    return 0 if all_same else 1


if __name__ == "__main__":
    sys.exit(main())
