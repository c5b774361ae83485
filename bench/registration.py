"""Benchmark: the registration chain's heavy steps, each in a fresh process pinned to one core.

    python bench/registration.py [--cases icp-3dtk icp-1m fbr global-59] [--repeat 3]

Cases:
- icp-3dtk: one sequential ICP pair of the 3DTK example scans (81,360 points each, the 3dtk-dat site's
  parameters: point-to-plane, 5 m range, 25 cm pairs, 3 cm voxels), with its overlap residual;
- icp-1m: one pair of 1M-point scans (two demo-scene positions simulated at 0.18 deg), 5 cm voxels;
- fbr: one demo pair (scan000-scan001) from the imported scans and their panoramas (needs `make demo`);
- g2o-garage: the real pose graph shared/data/g2o_parking_garage (1,661 poses, 6,275 edges) by the same
  pose-graph optimiser, from the file's initial estimates (GTSAM's objective beside it when installed);
- global-59: the global optimisation of 59 scans (garden-house's imported scans and ICP poses when
  they exist, else a synthetic 59-scan corridor of planes).
Each case runs in a child process with OMP_NUM_THREADS=1 (one core); wall time is the best of
``--repeat``, peak memory the child's maximum resident set. Results go to BENCHMARKS.md.
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("SCANFLOW_DATA") or REPO.parent / "shared" / "data")
CASES = ("icp-3dtk", "icp-1m", "fbr", "global-59", "g2o-garage")


def _icp_3dtk() -> dict:
    import yaml

    from drivers import read_scan_file
    from drivers.threedtk import read_pose
    from scanflow import se3
    from scanflow.icp import IcpParams, overlap_residual, register_pair

    folder = DATA / "3dtk_dat"
    a, b = (read_scan_file(folder / f"{s}.3d", "3dtk-uos").xyz for s in ("scan001", "scan002"))
    Pa, Pb = (read_pose(folder / f"{s}.pose") for s in ("scan001", "scan002"))
    site = yaml.safe_load((REPO / "config" / "sites" / "3dtk-dat.yaml").read_text())["stages"]["icp"]
    params = IcpParams.from_dict({k: v for k, v in site.items() if k in IcpParams.__dataclass_fields__})
    started = time.perf_counter()
    result = register_pair(a, b, se3.inverse(Pa) @ Pb, params)
    seconds = time.perf_counter() - started
    res = overlap_residual(a, b, result.T_a_b)
    return {"seconds": seconds, "points": f"{len(a):,} + {len(b):,}",
            "note": f"pair 001-002 overlap residual {100 * res['mean_m']:.2f} cm, kept {res['kept_fraction']:.1%}"}  # fmt: skip


def _icp_1m() -> dict:
    import numpy as np

    from simulator.scanner import ScannerSpec, simulate_scan
    from simulator.scene import build_scene
    from simulator.simulate import mount_transform, robot_pose
    from scanflow import se3
    from scanflow.config import load_site
    from scanflow.icp import IcpParams, register_pair

    sim = load_site(REPO / "config" / "sites" / "demo.yaml")["simulation"]
    scene = build_scene(sim["scene"], seed=sim["seed"])
    spec = ScannerSpec.from_dict({**sim["scanner"], "step_deg": 0.18})
    T = [robot_pose(x, 3.0, yaw) @ mount_transform(sim["mount"]) for x, yaw in ((1.5, 0.0), (4.0, 0.35))]
    a, b = (simulate_scan(scene, Ti, spec, np.random.default_rng(k)).xyz for k, Ti in enumerate(T))
    truth = se3.inverse(T[0]) @ T[1]
    start = truth @ se3.from_axis_angle([0.3, 0.2, 1.0], np.radians(0.4), [0.03, -0.02, 0.01])
    params = IcpParams(max_pair_distance_m=0.1, voxel_m=0.05)
    started = time.perf_counter()
    result = register_pair(a, b, start, params)
    seconds = time.perf_counter() - started
    t, r = se3.pose_error(result.T_a_b, truth)
    return {"seconds": seconds, "points": f"{len(a):,} + {len(b):,}",
            "note": f"error {1000 * t:.2f} mm / {np.degrees(r):.4f} deg from 3 cm / 0.4 deg"}  # fmt: skip


def _fbr() -> dict:
    """Features of both scans (SIFT on the equirectangular panorama), matching, RANSAC, free-space test."""
    import numpy as np

    from scanflow import fbr, se3
    from scanflow.config import load_site
    from scanflow.scanfile import read_scan

    demo = REPO / "results" / "demo"
    params = fbr.check_params(load_site(REPO / "config" / "sites" / "demo.yaml")["stages"]["fbr"], ["scan000", "scan001"])
    started = time.perf_counter()
    features, free = [], []
    for s in ("scan000", "scan001"):
        xyz = read_scan(demo / "import" / f"{s}.ply").xyz
        pano = fbr.load_panorama(demo / "panoramas" / s / f"{params['projection']}.npz", len(xyz))
        features.append(fbr.detect_features(pano, xyz, params["max_features"]))
        free.append(fbr.FreeSpace(xyz))
    record = fbr.register_pair(*features, fbr.pair_params(params, "scan000", "scan001"), free_space=tuple(free))
    seconds = time.perf_counter() - started
    truth = {s: np.array(T) for s, T in json.loads((demo / "truth" / "poses.json").read_text()).items()}
    t, r = se3.pose_error(np.array(record["T_a_b"]), se3.inverse(truth["scan000"]) @ truth["scan001"])
    return {"seconds": seconds, "points": f"{len(features[0].points):,} + {len(features[1].points):,} features",
            "note": f"demo scan000-001 (reading included): {record['inliers']} inliers, error {100 * t:.2f} cm / "
                    f"{np.degrees(r):.3f} deg"}  # fmt: skip


def _global_59() -> dict:
    from scanflow import lum

    out = lum.benchmark_59(REPO / "results" / "garden-house")
    return {"seconds": out["seconds"], "points": f"{out['scans']} scans, {out['edges']} edges",
            "note": f"{Path(out['source']).name}: {out['iterations']} outer iterations, global RMS {100 * out['global_rms_m']:.2f} cm"}


def _g2o_garage() -> dict:
    from drivers import g2o
    from scanflow import posegraph

    graph = g2o.read(DATA / "g2o_parking_garage" / "parking-garage.g2o")
    started = time.perf_counter()
    poses, result = posegraph.optimise(graph)
    seconds = time.perf_counter() - started
    note = f"objective {result.initial_objective:.6g} -> {posegraph.objective(graph, poses):.10g} in {result.iterations} iterations"
    try:
        import gtsam
        import numpy as np

        path = str(DATA / "g2o_parking_garage" / "parking-garage.g2o")
        factors, initial = gtsam.readG2o(path, True)
        factors.add(gtsam.PriorFactorPose3(graph.ids[0], initial.atPose3(graph.ids[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
        lm = gtsam.LevenbergMarquardtParams()
        lm.setRelativeErrorTol(1e-10)
        lm.setAbsoluteErrorTol(1e-10)
        t0 = time.perf_counter()
        solved = gtsam.LevenbergMarquardtOptimizer(factors, initial, lm).optimize()
        theirs = np.array([solved.atPose3(v).matrix() for v in graph.ids])
        note += f"; GTSAM LM {posegraph.objective(graph, theirs):.10g} in {time.perf_counter() - t0:.2f} s"
    except ImportError:
        note += "; GTSAM not installed"
    return {"seconds": seconds, "points": f"{len(graph.ids):,} poses, {len(graph.edges):,} edges", "note": note}


def _child(case: str) -> None:
    sys.path.insert(0, str(REPO))
    out = {"icp-3dtk": _icp_3dtk, "icp-1m": _icp_1m, "fbr": _fbr, "global-59": _global_59, "g2o-garage": _g2o_garage}[case]()
    out["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(out))


def run_case(case: str, repeat: int) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(REPO))
    best = None
    for _ in range(repeat):
        proc = subprocess.run([sys.executable, __file__, "--child", case], capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            return {"seconds": float("nan"), "peak_mb": float("nan"), "points": "-", "note": "failed: " + proc.stderr.strip().splitlines()[-1]}
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        if best is None or out["seconds"] < best["seconds"]:
            best = out
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        _child(args.child)
        return
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"date {time.strftime('%Y-%m-%d')}; one core per case (OMP_NUM_THREADS=1), best of {args.repeat}")  # fmt: skip
    print(f"| {'case':<10} | {'points':>22} | {'best (s)':>9} | {'peak MB':>8} | note")
    print(f"|{'-' * 12}|{'-' * 24}:|{'-' * 10}:|{'-' * 9}:|------")
    for case in args.cases:
        r = run_case(case, args.repeat)
        print(f"| {case:<10} | {r['points']:>22} | {r['seconds']:>9.3f} | {r['peak_mb']:>8.0f} | {r['note']}", flush=True)


if __name__ == "__main__":
    main()
