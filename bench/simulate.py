"""Benchmark: generating the simulated presets (data generation alone, no pipeline stage).

    python bench/simulate.py [--workers 2] [site ...]      default: tiny demo

Writes into a temporary folder and prints a table: scans, photos, files, bytes, wall and CPU time,
peak memory. Not part of the test suite; results go to BENCHMARKS.md.
"""

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = """
import json, sys, time, resource
from scanflow.config import load_site
from simulator.simulate import simulate_campaign
cfg = load_site(sys.argv[1])
t = time.monotonic()
summary = simulate_campaign(cfg["simulation"], sys.argv[2] + "/raw", sys.argv[2] + "/truth", workers=int(sys.argv[3]))
summary["wall_s"] = time.monotonic() - t
print(json.dumps(summary))
"""


def run(site: str, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, str(REPO / "config" / "sites" / f"{site}.yaml"), tmp, str(workers)],
            capture_output=True, text=True, cwd=REPO,
        )  # fmt: skip
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode:
            raise SystemExit(f"{site}: simulation failed:\n{proc.stderr[-2000:]}")
        import json

        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        files = [p for p in Path(tmp).rglob("*") if p.is_file()]
        summary.update(
            site=site,
            files=len(files),
            mbytes=sum(p.stat().st_size for p in files) / 1e6,
            cpu_s=(after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            peak_mb=after.ru_maxrss / 1024,  # the largest child (Linux: kB)
        )
        return summary


QUIET_REFERENCE_S = 3.1  # the Python loop on this VM when nothing else ran on its host (2026-12-19)

PHOTO_PROBE = """
import time, numpy as np
from scanflow.config import load_site
from scanflow.odometry import mount_transform, robot_pose
from simulator import camera as cam, scene as scn
from simulator.simulate import single_threaded_blas
sim = load_site("config/sites/demo.yaml")["simulation"]
scene = scn.build_scene(sim["scene"], seed=sim["seed"])
scn.compile_texture_loops()
scn.set_ray_threads(1)
c = sim["camera"]
camera = cam.Camera.from_dslr(c["width_px"], c["focal_mm"], c["sensor_width_mm"], c["dist"], sensor_height_mm=c["sensor_height_mm"])
at = sim["days"][0]["scans"][1]["at"]
T = robot_pose(at[0], at[1], np.radians(at[2])) @ mount_transform(sim["mount"]) @ cam.default_T_scan_camera0()
times = []
with single_threaded_blas():
    for k in range(3):
        t = time.perf_counter()
        cam.render(scene, camera, T, rng=np.random.default_rng(k))
        times.append(time.perf_counter() - t)
print(min(times[1:]))
"""


def machine_speed() -> tuple[float, float, float]:
    """How fast this machine is right now: a fixed pure-Python loop alone and with a second copy beside it,
    and one demo photo rendered on one core (Embree, textures, numpy: memory-bound work, which a cloud VM's
    neighbours slow down far more than the loop: on 2026-12-20 a photo took 1.4 s at one hour and 2.2-2.6 s the
    next, and the demo 53 s and 98 s, while the loop stayed at 3 s). The table's times are to be read against these."""
    loop = "import time\ndef f():\n    s = 0\n    for i in range(20_000_000): s += i * i\nt = time.perf_counter(); f(); print(time.perf_counter() - t)"
    alone = float(subprocess.run([sys.executable, "-c", loop], capture_output=True, text=True).stdout)
    pair = [subprocess.Popen([sys.executable, "-c", loop], stdout=subprocess.PIPE, text=True) for _ in range(2)]
    beside = max(float(p.communicate()[0]) for p in pair)
    photo = subprocess.run([sys.executable, "-c", PHOTO_PROBE], capture_output=True, text=True, cwd=REPO)
    if photo.returncode:
        raise SystemExit(f"photo probe failed:\n{photo.stderr[-2000:]}")
    return alone, beside, float(photo.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sites", nargs="*", default=["tiny", "demo"])
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    alone, beside, photo = machine_speed()
    rows = [run(site, args.workers) for site in args.sites]
    print(f"# scanflow simulation benchmark - {platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"{args.workers} workers, {time.strftime('%Y-%m-%d')}")
    print(f"# machine speed: a fixed Python loop {alone:.2f} s alone, {beside:.2f} s with a second beside it "
          f"({QUIET_REFERENCE_S} s alone on a quiet host); one demo photo on one core {photo:.2f} s")
    print("| site | scans | photos | files | MB written | wall (s) | CPU (s) | peak memory (MB) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['site']} | {r['scans']} | {r['photos']} | {r['files']} | {r['mbytes']:.0f} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['peak_mb']:.0f} |")


if __name__ == "__main__":
    main()
