"""Benchmark: the export stage's peak memory on a large synthetic campaign (issue #6: 10 M points < 4 GB).

    python bench/export.py [--scans 10] [--points-per-scan 1000000] [--workdir DIR] [--keep] [--max-rss-gb 4]

Generates, in a temporary folder (or ``--workdir``), a campaign of coloured canonical scans (a scanner grid
of rows x columns over a box-shaped room, reflectance, RGB and a colour stage's uncoloured mask), their
import summaries, site-frame poses spread over a site, a site config, and, for two scans, real undistorted
photos (the demo's, else JPEGs encoded here) with a camera-scanner extrinsic so that images land in the E57.
Then runs ``stages/export.py`` from its command line in a child process and measures its peak resident set
(``getrusage(RUSAGE_CHILDREN).ru_maxrss``), wall and CPU time, and, by sampling ``/proc/<pid>/status``,
the peak resident set of each phase (LAZ + PLY pass, E57 scans, E57 images). Checks the outputs (LAZ point
count, E57 scan and image counts) and prints a markdown table. Exit code 1 when the peak exceeds
``--max-rss-gb`` or a check fails. Results go to BENCHMARKS.md.
"""

import argparse
import base64
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "results" / "demo"
SITE_ID = "bench-export"
ROOM = (np.array([-9.0, -6.0, -1.6]), np.array([11.0, 7.0, 3.4]))  # room box around each scanner (m)
PHOTO_SCANS = 2  # scans that get photos


# -- the synthetic campaign -----------------------------------------------------------------------


def _grid(points: int) -> tuple[int, int]:
    """Rows x columns of a scanner grid with the demo's 401:1440 aspect and about 10 % no-return cells."""
    cells = points / 0.9
    columns = int(np.ceil(np.sqrt(cells * 1440 / 401)))
    return int(np.ceil(cells / columns)), columns


def synthetic_scan(points: int, seed: int):
    """One coloured canonical scan: ``points`` returns of a rows x columns grid (elevation -40..+90 deg,
    azimuth 0..360 deg) on the walls of a box room, with reflectance, RGB and an uncoloured mask."""
    from scanflow.scan import Scan

    rng = np.random.default_rng(seed)
    rows, columns = _grid(points)
    cell = np.sort(rng.choice(rows * columns, size=points, replace=False))  # the cells with a return
    row, column = (cell // columns).astype(np.int32), (cell % columns).astype(np.int32)
    elevation = np.radians(90.0 - 130.0 * row / (rows - 1))
    azimuth = 2 * np.pi * column / columns
    d = np.column_stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                         np.sin(elevation)])  # fmt: skip
    lo, hi = ROOM
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, hi / d, np.where(d < 0, lo / d, np.inf)).min(axis=1)
    t += rng.normal(0.0, 0.002, points)  # 2 mm range noise
    xyz = d * t[:, None]
    x, y, z = xyz.T
    pattern = 0.5 + 0.25 * np.sin(3.0 * x) * np.cos(2.0 * y) + 0.15 * np.sin(5.0 * z)
    reflectance = np.clip(pattern + rng.normal(0.0, 0.03, points), 0.0, 1.0).astype(np.float32)
    rgb = np.column_stack([200 * reflectance + 30, 150 * pattern.clip(0, 1) + 40, 120 - 60 * d[:, 2] + 60])
    rgb = rgb.clip(0, 255).astype(np.uint8)
    uncoloured = (np.degrees(elevation) > 60.0) | (rng.random(points) < 0.03)  # above the photos, and gaps
    rgb[uncoloured] = 0
    mask = base64.b64encode(zlib.compress(np.packbits(uncoloured).tobytes(), 6)).decode("ascii")
    colour = {"method": "synthetic", "coloured_points": int((~uncoloured).sum()),
              "uncoloured_points": int(uncoloured.sum()), "uncoloured_rgb": [0, 0, 0],
              "uncoloured_mask": {"data": mask,
                                  "encoding": "base64 of zlib of numpy.packbits(mask) (big bit order)"}}  # fmt: skip
    scan = Scan(xyz=xyz, reflectance=reflectance, row=row, column=column, rgb=rgb, meta={"colour": colour})
    return scan, (rows, columns)


def _pose(k: int, n: int) -> np.ndarray:
    """Scan k's T_site_scan: positions on a grid 15 m apart (a site of rooms), yaw turning with k."""
    from scanflow import se3

    per_row = int(np.ceil(np.sqrt(n)))
    yaw = np.radians(37.0 * k)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    return se3.make(R, [15.0 * (k % per_row), 15.0 * (k // per_row), 0.05 * k])


def _photos(work: Path, scan_id: str, seed: int) -> dict:
    """Undistorted photos of one scan: the demo's scan000 JPEGs and summary when present, else 6 JPEGs
    (1600 x 1067, textured) encoded here with OpenCV. Returns the undistort summary written."""
    folder = work / "undistort" / scan_id
    folder.mkdir(parents=True, exist_ok=True)
    demo = DEMO / "undistort" / "scan000.json"
    if demo.is_file() and all((DEMO / "undistort" / "scan000" / p["file"]).is_file()
                              for p in json.loads(demo.read_text())["photos"]):  # fmt: skip
        summary = json.loads(demo.read_text())
        photos = []
        for k, p in enumerate(summary["photos"]):
            name = f"{scan_id}_p{k}.jpg"
            shutil.copyfile(DEMO / "undistort" / "scan000" / p["file"], folder / name)
            photos.append({"file": name, "head_angle_rad": float(p["head_angle_rad"])})
        summary.update(id=scan_id, photos=photos, count=len(photos))
    else:
        import cv2

        rng = np.random.default_rng(seed)
        width, height = 1600, 1067
        photos = []
        for k in range(6):
            noise = rng.integers(0, 256, (height // 8, width // 8, 3), dtype=np.uint8)
            image = cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC)
            ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
            assert ok
            name = f"{scan_id}_p{k}.jpg"
            (folder / name).write_bytes(jpeg.tobytes())
            photos.append({"file": name, "head_angle_rad": k * np.pi / 3})
        f = 1250.0
        summary = {"id": scan_id, "count": 6, "photos": photos, "camera": {
            "model": "PINHOLE", "width": width, "height": height, "fx": f, "fy": f,
            "cx": (width - 1) / 2, "cy": (height - 1) / 2}}  # fmt: skip
    path = work / "undistort" / f"{scan_id}.json"
    path.write_text(json.dumps(summary, indent=1, sort_keys=True))
    return summary


def _extrinsic(work: Path) -> Path:
    demo = DEMO / "camera" / "extrinsics" / "day1.json"
    if demo.is_file():
        T = json.loads(demo.read_text())["T_scan_camera"]
    else:  # camera looking along the scanner's x axis, 18 cm above its centre (the demo's mounting)
        T = [[0, 0, 1, -0.05], [-1, 0, 0, 0], [0, -1, 0, 0.18], [0, 0, 0, 1]]
    path = work / "extrinsic-day1.json"
    path.write_text(json.dumps({"T_scan_camera": T}, indent=1))
    return path


def _site_config(work: Path, ids: list[str]) -> Path:
    import yaml

    config = {
        "site": {"id": SITE_ID, "name": "Synthetic export benchmark", "crs": None,
                 "description": "bench/export.py: a synthetic campaign of box rooms",
                 "instruments": {"scanner": {"make": "RIEGL", "model": "VZ-400 (synthetic)", "serial": "S-BENCH"},
                                 "camera": {"make": "Canon", "model": "EOS 1000D (synthetic)", "serial": "C-BENCH"}}},
        "raw_dir": str(work / "scans"),
        "days": [{"id": "day1", "date": "2026-05-04",
                  "scans": [{"id": s, "scan": {"file": f"{s}.ply", "driver": "ply"}} for s in ids]}],
    }  # fmt: skip
    path = work / f"{SITE_ID}.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def generate(work: Path, n_scans: int, points: int) -> dict:
    """Write the campaign below ``work``; returns the export stage's command-line arguments and counts."""
    from scanflow.scanfile import write_scan

    (work / "scans").mkdir(parents=True, exist_ok=True)
    (work / "import").mkdir(exist_ok=True)
    ids = [f"scan{k:03d}" for k in range(n_scans)]
    poses, images, grid = {}, 0, None
    for k, scan_id in enumerate(ids):
        scan, grid = synthetic_scan(points, seed=1000 + k)
        acquired = f"2026-05-04T{9 + k // 6:02d}:{(k % 6) * 10:02d}:00Z"
        scan.meta.update(scan_id=scan_id, day="day1", acquired=acquired, reflectance_range=[0.0, 1.0])
        write_scan(work / "scans" / f"{scan_id}.ply", scan)
        summary = {"scan_id": scan_id, "day": "day1", "points": len(scan), "grid": list(grid),
                   "fields": scan.fields, "bbox": {"min": scan.xyz.min(axis=0).tolist(),
                                                  "max": scan.xyz.max(axis=0).tolist()},
                   "driver_meta": {"acquired": acquired, "source_format": "ply"}}  # fmt: skip
        (work / "import" / f"{scan_id}.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
        poses[scan_id] = _pose(k, n_scans).tolist()
        del scan
    (work / "poses").mkdir(exist_ok=True)
    (work / "poses" / "global.json").write_text(json.dumps(poses, indent=1, sort_keys=True))
    photo_args = []
    for scan_id in ids[:PHOTO_SCANS]:
        images += len(_photos(work, scan_id, seed=7)["photos"])
        photo_args.append(f"{scan_id}={work / 'undistort' / f'{scan_id}.json'}")
    args = ["--site-config", str(_site_config(work, ids)), "--poses", str(work / "poses" / "global.json"),
            "--scans", *[str(work / "scans" / f"{s}.ply") for s in ids],
            "--summaries", *[str(work / "import" / f"{s}.json") for s in ids],
            "--photos", *photo_args, "--extrinsic", f"day1={_extrinsic(work)}",
            "--out", str(work / "export")]  # fmt: skip
    return {"args": args, "scans": n_scans, "points": n_scans * points, "images": images, "grid": grid}


# -- running and measuring the stage --------------------------------------------------------------


def _phase(line: str, current: str, scans: int) -> str:
    """The export's phase after a log line: each progress line ends a step, so the next step starts."""
    if "exporting" in line:
        return "LAZ + PLY pass"
    m = re.search(r"\[(\d+)/(\d+)\] scan", line)
    if m:
        return "COPC octree + write" if m.group(1) == m.group(2) else current
    if re.search(r"COPC: \d+ nodes", line):
        return "E57 scans"
    m = re.search(r"E57 scan (\d+) ", line)
    if m:
        return "E57 images + close" if int(m.group(1)) == scans else current
    if re.search(r"E57 .*: \d+ scans, \d+ points", line):
        return "publish + export.json"
    return current


def run_export(args: list[str], scans: int, log_path: Path, interval_s: float = 0.05) -> dict:
    """Run stages/export.py in a child process; its peak RSS (getrusage), wall and CPU time, and the
    largest sampled RSS of each phase (from the log lines it has written when the sample is taken)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.monotonic()
    proc = subprocess.Popen([sys.executable, str(REPO / "stages" / "export.py"), *args], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    state = {"phase": "start-up + config", "lines": []}

    def follow():
        for line in proc.stderr:
            state["lines"].append(line)
            state["phase"] = _phase(line, state["phase"], scans)

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    phases: dict[str, float] = {}
    status = Path(f"/proc/{proc.pid}/status")
    while proc.poll() is None:
        try:
            match = re.search(r"VmRSS:\s+(\d+) kB", status.read_text())
        except OSError:
            break
        if match:
            phase = state["phase"]
            phases[phase] = max(phases.get(phase, 0.0), int(match.group(1)) / 1024)
        time.sleep(interval_s)
    proc.wait()
    wall = time.monotonic() - started
    reader.join()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    log_path.write_text("".join(state["lines"]))
    return {"returncode": proc.returncode, "wall_s": wall, "log": "".join(state["lines"]),
            "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            "peak_mb": after.ru_maxrss / 1024, "phases_mb": phases}  # fmt: skip


def check_outputs(out: Path, campaign: dict) -> list[tuple[str, str, bool]]:
    """(what, found, ok) for the LAZ point count, the per-scan LAZ, the PLY count and the E57 scans/images."""
    import laspy
    import pye57

    from scanflow.e57_export import read_e57_images

    checks = []
    with laspy.open(str(out / f"{SITE_ID}.laz")) as f:
        n = int(f.header.point_count)
    checks.append(("merged LAZ points (laspy header)", f"{n:,}", n == campaign["points"]))
    per_scan = 0
    for p in sorted((out / "scans").glob("*.laz")):
        with laspy.open(str(p)) as f:
            per_scan += int(f.header.point_count)
    checks.append(("per-scan LAZ points", f"{per_scan:,}", per_scan == campaign["points"]))
    with laspy.CopcReader.open(str(out / f"{SITE_ID}.copc.laz")) as f:
        copc = int(f.header.point_count)
    checks.append(("COPC points (laspy COPC reader header)", f"{copc:,}", copc == campaign["points"]))
    with open(out / f"{SITE_ID}.ply", "rb") as f:
        head = f.read(4096).decode("ascii", "replace")
    ply = int(re.search(r"element vertex (\d+)", head).group(1))
    checks.append(("PLY vertices (header)", f"{ply:,}", ply == campaign["points"]))
    e57 = pye57.E57(str(out / f"{SITE_ID}.e57"))
    scans = e57.scan_count
    points = sum(int(e57.get_header(k).point_count) for k in range(scans))
    checks.append(("E57 scans (pye57)", str(scans), scans == campaign["scans"]))
    checks.append(("E57 points (pye57)", f"{points:,}", points == campaign["points"]))
    images = len(read_e57_images(out / f"{SITE_ID}.e57"))
    checks.append(("E57 images", str(images), images == campaign["images"]))
    summary = json.loads((out / "export.json").read_text())
    checks.append(("export.json points / scans / images", f"{summary['points']:,} / {summary['scans']} / "
                   f"{summary['images']}", (summary["points"], summary["scans"], summary["images"])
                   == (campaign["points"], campaign["scans"], campaign["images"])))  # fmt: skip
    return checks


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else path.stat().st_size


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scans", type=int, default=10, help="number of scans (default 10)")
    p.add_argument("--points-per-scan", type=int, default=1_000_000, help="points per scan (default 1,000,000)")
    p.add_argument("--max-rss-gb", type=float, default=4.0, help="the peak-memory target (GB = 2^30 bytes; default 4)")
    p.add_argument("--workdir", help="generate and export here (kept) instead of a temporary folder")
    p.add_argument("--keep", action="store_true", help="keep the temporary folder (its path is printed)")
    p.add_argument("--chunk-points", type=int, help="the export's points per write chunk (default: the stage's)")
    a = p.parse_args(argv)
    if a.scans < PHOTO_SCANS or a.points_per_scan < 100:
        p.error(f"need at least {PHOTO_SCANS} scans of at least 100 points")
    sys.path.insert(0, str(REPO))
    work = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="scanflow-bench-export-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t0, c0 = time.monotonic(), time.process_time()
        campaign = generate(work, a.scans, a.points_per_scan)
        gen_wall, gen_cpu = time.monotonic() - t0, time.process_time() - c0
        inputs = sum(_size(work / f) for f in ("scans", "undistort"))
        print(f"generated {campaign['scans']} scans x {a.points_per_scan:,} points (grid {campaign['grid'][0]} x "
              f"{campaign['grid'][1]}), {campaign['images']} photos, {inputs / 1e6:.0f} MB in {work}: "
              f"{gen_wall:.1f} s wall, {gen_cpu:.1f} s CPU", flush=True)  # fmt: skip
        args = campaign["args"] + (["--chunk-points", str(a.chunk_points)] if a.chunk_points else [])
        run = run_export(args, campaign["scans"], work / "export.log")
        if run["returncode"] != 0:
            print(f"export failed (exit {run['returncode']}):\n{run['log'][-3000:]}")
            return 1
        out = work / "export"
        checks = check_outputs(out, campaign)
        target_mb = a.max_rss_gb * 1024
        ok = run["peak_mb"] <= target_mb
        n = campaign["points"]
        print(f"\n# export benchmark - {platform.node()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}, {time.strftime('%Y-%m-%d', time.gmtime())}\n")  # fmt: skip
        print("| points | scans | images | wall (s) | CPU (s) | points/s | peak RSS (MB) | target (MB) | result |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|---|")
        print(f"| {n:,} | {campaign['scans']} | {campaign['images']} | {run['wall_s']:.1f} | {run['cpu_s']:.1f} | "
              f"{n / run['wall_s'] / 1e6:.2f} M | {run['peak_mb']:.0f} | {target_mb:.0f} | "
              f"{'PASS' if ok else 'FAIL'} |")
        print("\n| phase (sampled every 50 ms) | peak RSS (MB) |\n|---|---:|")
        for phase, mb in run["phases_mb"].items():
            print(f"| {phase} | {mb:.0f} |")
        print("\n| output | MB | bytes/point |\n|---|---:|---:|")
        files = [f"{SITE_ID}.laz", f"{SITE_ID}.copc.laz", f"{SITE_ID}.ply", f"{SITE_ID}.e57", "scans", "matrices", "frames", "export.json"]
        for name in files:
            size = _size(out / name)
            label = name + ("/ (per-scan LAZ)" if name == "scans" else "/" if (out / name).is_dir() else "")
            print(f"| {label} | {size / 1e6:.2f} | {size / n:.2f} |")
        print("\n| check | found | ok |\n|---|---:|---|")
        for what, found, good in checks:
            print(f"| {what} | {found} | {'yes' if good else 'NO'} |")
        print(f"\ndata generation (not in the figures above): {gen_wall:.1f} s wall, {gen_cpu:.1f} s CPU; "
              f"inputs {inputs / 1e6:.0f} MB")  # fmt: skip
        failed = [w for w, _, good in checks if not good]
        if failed:
            print(f"FAILED checks: {', '.join(failed)}")
        if not ok:
            print(f"FAIL: peak RSS {run['peak_mb']:.0f} MB exceeds {target_mb:.0f} MB")
        return 0 if ok and not failed else 1
    finally:
        if a.workdir or a.keep:
            print(f"kept: {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
