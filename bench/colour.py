"""Benchmark: the colour stage on a 1M-point scan with 10 photos, both visibility methods.

    python bench/colour.py [--step-deg 0.19] [--photos 10] [--width 1600] [--threads 1 2] [--keep DIR]

Builds the data with the simulator (the demo site's scene, one scan position in the atrium at a
fine step, 10 photos 1600 px wide rendered through the true camera), then runs
``stages.colour.colour_scan`` with each method and thread count (best of ``--repeat`` runs) and
prints a table: stage wall time, visibility time (its index or surface built included), visibility
tests per second (tests = point-photo pairs inside a photo's field of view), the wrong-colour
fraction and the coverage against the simulator's truth, and the agreement of the two methods.
Not part of the test suite; results go to BENCHMARKS.md.
"""

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simulator import camera as simcam  # noqa: E402
from simulator.scanner import ScannerSpec, simulate_scan  # noqa: E402
from simulator.scene import build_scene  # noqa: E402
from simulator.simulate import mount_transform, robot_pose  # noqa: E402
from scanflow import se3  # noqa: E402
from scanflow.config import load_site  # noqa: E402
from scanflow.scan import Scan  # noqa: E402
from scanflow.scanfile import write_scan  # noqa: E402
from stages.colour import colour_scan  # noqa: E402


def build(folder: Path, step_deg: float, n_photos: int, width: int) -> dict:
    """The scan (canonical PLY), its photos (JPEG), the camera and the truth of visibility."""
    cfg = load_site(REPO / "config" / "sites" / "demo.yaml")
    sim = cfg["simulation"]
    t = time.monotonic()
    scene = build_scene(sim["scene"], seed=sim["seed"])
    T_site_scan = robot_pose(1.5, 3.0, 0.0) @ mount_transform(sim["mount"])
    spec = ScannerSpec.from_dict({**sim["scanner"], "step_deg": step_deg})
    rng = np.random.default_rng(7)
    sc = simulate_scan(scene, T_site_scan, spec, rng)
    write_scan(
        folder / "scan.ply",
        Scan(xyz=sc.xyz, reflectance=sc.reflectance, row=sc.row, column=sc.column, meta={"scan_id": "bench"}),
    )
    c = sim["camera"]
    camera = simcam.Camera.from_dslr(
        width, c["focal_mm"], c["sensor_width_mm"], c["dist"], sensor_height_mm=c["sensor_height_mm"]
    )
    T0 = simcam.default_T_scan_camera0()
    angles = simcam.head_angles(n_photos)
    photos, visible = [], np.zeros((len(sc.xyz), n_photos), dtype=bool)
    for k, a in enumerate(angles):
        T_site_camera = T_site_scan @ simcam.T_scan_camera_at(T0, a)
        image = simcam.render(scene, camera, T_site_camera, rng=rng)
        path = folder / f"p{k}.jpg"
        simcam.write_jpeg(path, image, time_iso="2026-05-04T09:00:00", focal_mm=c["focal_mm"])
        photos.append(str(path))
        visible[:, k] = simcam.visible_from(scene, camera, T_site_camera, sc.true_site)
    np.save(folder / "visible.npy", np.packbits(visible, axis=1))
    info = {"photos": photos, "angles": [float(a) for a in angles], "camera": camera.to_dict(), "T0": se3.to_rows(T0),
            "points": int(len(sc.xyz)), "n_photos": n_photos, "build_s": time.monotonic() - t}  # fmt: skip
    (folder / "bench.json").write_text(json.dumps(info))
    return info


def run(folder: Path, info: dict, method: str, threads: int, use_test: bool, repeat: int) -> dict:
    best = None
    for _ in range(repeat):
        out = folder / f"out_{method}_{threads}_{int(use_test)}"
        s = colour_scan(
            str(folder / "scan.ply"), info["photos"], info["angles"], info["camera"], info["T0"],
            f"{out}.ply", f"{out}.npz", f"{out}.json", method=method, threads=threads, use_test=use_test,
        )  # fmt: skip
        if best is None or s["stage_seconds"] < best["stage_seconds"]:
            best = s
    choice = np.load(f"{out}.npz")
    truth = np.unpackbits(np.load(folder / "visible.npy"), axis=1)[:, : info["n_photos"]].astype(bool)
    photo = choice["photo"]
    c = photo >= 0
    best["wrong"] = float((~truth[np.flatnonzero(c), photo[c]]).mean()) if c.any() else 0.0
    seen = truth.any(axis=1)
    best["coverage"] = float((c & seen).sum() / max(seen.sum(), 1))
    best["visible_bits"] = np.unpackbits(choice["visible"], axis=1).astype(bool)
    best["candidate_bits"] = np.unpackbits(choice["candidates"], axis=1).astype(bool)
    return best


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--step-deg", type=float, default=0.19, help="scanner step (0.19 deg: about 1M points)")
    p.add_argument("--photos", type=int, default=10)
    p.add_argument("--width", type=int, default=1600)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--keep", help="folder for the generated data (reused when it holds it)")
    args = p.parse_args()
    tmp = None
    if args.keep:
        folder = Path(args.keep)
        folder.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory()
        folder = Path(tmp.name)
    meta = folder / "bench.json"
    info = json.loads(meta.read_text()) if meta.is_file() else None
    if info is None or info["n_photos"] != args.photos or info["camera"]["width"] != args.width:
        info = build(folder, args.step_deg, args.photos, args.width)
        print(
            f"data: {info['points']:,} points, {args.photos} photos {args.width} px, built in {info['build_s']:.0f} s",
            flush=True,
        )
    rows = []
    for method in ("kdtree", "embree"):
        for threads in args.threads:
            rows.append(run(folder, info, method, threads, True, args.repeat))
    rows.append(run(folder, info, "kdtree", max(args.threads), False, args.repeat))
    agree = {}
    for threads in args.threads:
        a = next(r for r in rows if r["method"] == "kdtree" and r["threads"] == threads)
        b = next(r for r in rows if r["method"] == "embree" and r["threads"] == threads)
        cand = a["candidate_bits"]
        agree[threads] = float((a["visible_bits"] == b["visible_bits"])[cand].mean())
    print(
        f"# scanflow colour benchmark - {platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}; {info['points']:,} points, {info['n_photos']} photos {info['camera']['width']} px, best of {args.repeat}"
    )
    print(
        "| method | threads | tests (pairs in view) | stage wall (s) | visibility (s): build + test | tests/s | wrong colour | coverage of visible |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        vis_s = (
            f"{r['visibility_seconds']:.3f} = {r['visibility_build_seconds']:.3f} + {r['visibility_test_seconds']:.3f}"
            if r["use_test"]
            else "-"
        )
        tps = f"{r['tests_per_second'] / 1e6:.2f} M" if r["tests_per_second"] else "-"
        print(
            f"| {r['method']} | {r['threads']} | {r['tests']:,} | {r['stage_seconds']:.2f} | {vis_s} | {tps} | {100 * r['wrong']:.3f} % | {100 * r['coverage']:.2f} % |"
        )
    print(
        "agreement of the two methods' decisions (pairs in view): "
        + ", ".join(f"{100 * v:.2f} % ({t} threads)" for t, v in agree.items())
    )
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
