"""How far the global optimiser moves the bunny's views when started at bun.conf itself.

    python bench/bunny_reference.py [--ten]

Issue #4 asks for a median of 0.1 degree against bun.conf. If the least-squares alignment of the range
images lies further than that from bun.conf, no optimiser can meet it: this starts the optimisation at
bun.conf's poses and prints, per objective, how far the six turntable views end from it (relative to
bun000, as the evaluate stage measures). ``--ten`` adds the four other views bun.conf aligns. Reads
$SCANFLOW_DATA/stanford_bunny_range_scans; results in docs/registration.md.
"""

import argparse
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers import ply  # noqa: E402
from drivers.stanford_conf import read_conf  # noqa: E402
from scanflow import lum, se3  # noqa: E402
from scanflow.pairgraph import overlapping_pairs  # noqa: E402

SIX = ["bun000", "bun045", "bun090", "bun180", "bun270", "bun315"]
FOUR = ["top2", "top3", "chin", "ear_back"]
OBJECTIVES = [
    {"voxel_m": 0.001, "max_pair_distance_m": 0.002, "measurement": "point_to_point"},  # the bunny site's
    {"voxel_m": 0.001, "max_pair_distance_m": 0.002, "measurement": "point_to_plane"},
    {"voxel_m": 0.0005, "max_pair_distance_m": 0.001, "measurement": "point_to_point"},
]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ten", action="store_true", help="all ten views of bun.conf, not only the six")
    args = p.parse_args()
    folder = Path(os.environ.get("SCANFLOW_DATA", REPO.parent / "shared" / "data")) / "stanford_bunny_range_scans"
    if not folder.is_dir():
        raise SystemExit(f"no bunny data at {folder} (set SCANFLOW_DATA)")
    views = SIX + (FOUR if args.ten else [])
    points = {v: ply.read(folder / f"{v}.ply").xyz for v in views}
    truth = read_conf(folder / "bun.conf")
    edges = overlapping_pairs(points, truth, views, 0.002, 0.10)  # as the bunny test, at bun.conf's poses
    print(f"# {len(views)} views, {len(edges)} edges, started at bun.conf; errors of the six turntable views")
    print("| measurement | voxel (mm) | pair distance (mm) | median (mm, deg) | max (mm, deg) |")
    print("|---|---:|---:|---:|---:|")
    for params in OBJECTIVES:
        poses, _ = lum.optimise_scans(points, dict(truth), edges, views[0], dict(params, epsilon=1e-6))
        err = []
        for s in SIX:
            dt, dr = se3.pose_error(se3.relative_to(poses[SIX[0]], poses[s]), se3.relative_to(truth[SIX[0]], truth[s]))
            err.append((dt * 1000, np.degrees(dr)))
        err = np.array(err)
        print(f"| {params['measurement']} | {params['voxel_m'] * 1000:g} | {params['max_pair_distance_m'] * 1000:g} | "
              f"{np.median(err[1:, 0]):.3f}, {np.median(err[1:, 1]):.3f} | {err[:, 0].max():.3f}, {err[:, 1].max():.3f} |")


if __name__ == "__main__":
    main()
