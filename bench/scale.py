"""Benchmark: how time and memory grow with the number of dense scans (issue #19).

    python bench/scale.py [--scans 2 4 8] [--step-deg 0.06] [--workdir DIR] [--cores 2] [--json FILE]
    python bench/scale.py --from-json FILE   # the tables again from a saved run

Runs the first N scans of the dense site family (``bench/sites/dense.yaml``: the demo's house at 0.06 deg,
about 10 M points a scan) for each N, each in its own folder, as ``bench/campaign.py`` does: the raw data
first (``--until simulate``, not counted), then the campaign. From Snakemake's benchmark files it takes
each job's wall time, CPU time and peak resident set, and prints

- per N, per stage: jobs, wall and CPU time, peak memory of its largest job, and the stage's time per
  scan (per-scan stages: one job a scan) or per pair (campaign stages that walk the pairs: FBR, ICP);
- the ratios of the largest N to the smallest, side by side in one run (the host is shared: absolute
  times drift, ratios hold): peak memory per job (target <= 1.25, held for the jobs above 500 MB) and
  CPU time per scan or pair (<= 1.3; wall time beside it, which also counts the load of the host and of
  the jobs running side by side; the other campaign jobs grow with the scans by design);
- the per-stage figures at the largest N against issue #19's targets at 10 M points;
- a projection for the dense garden house (59 scans, 58 sequential pairs) on 2 cores and on a cluster.

``--step-deg`` changes the scanner step (0.25: the demo's density, for a quick check of the script).
Exit code 1 when a ratio target is missed (each is named, with its amount).
"""

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import campaign  # noqa: E402  (bench/campaign.py: snakemake runs, benchmark files)

REPO = Path(__file__).resolve().parents[1]
DENSE = REPO / "bench" / "sites" / "dense.yaml"
PAIR_STAGES = {"fbr", "icp"}  # campaign jobs whose work is one registration per pair
PER_SCAN_TARGET_S = 20.0  # all per-scan stages of one scan together
TARGETS_PER_PAIR_S = {"icp": 5.0, "fbr": 10.0}
TARGETS_PER_SCAN_S = {"global": 3.0, "export": 3.0, "floorplan": 3.0}
RATIO_MEMORY, RATIO_TIME = 1.25, 1.3
MEMORY_FLOOR_MB = 500  # a job below this at the largest run is far from the 2 GB budget: its ratio is not held to 1.25
GARDEN_HOUSE = {"scans": 59, "pairs": 58}


def family_config(n: int, step_deg: float, workdir: Path) -> tuple[Path, str]:
    """The dense site cut to its first ``n`` scans, as ``dense-<n>`` (its own results folder)."""
    config = yaml.safe_load(DENSE.read_text())
    scans = [s for d in config["simulation"]["days"] for s in d["scans"]]
    if n < 2 or n > len(scans):
        raise SystemExit(f"--scans: {n} is outside 2 .. {len(scans)} (the scans of {DENSE.name})")
    site_id = f"dense-{n}"
    config["site"]["id"] = site_id
    config["raw_dir"] = f"results/{site_id}/raw"
    config["simulation"]["scanner"]["step_deg"] = step_deg
    left = n
    for day in config["simulation"]["days"]:
        day["scans"], left = day["scans"][:left], max(0, left - len(day["scans"]))
    config["simulation"]["days"] = [d for d in config["simulation"]["days"] if d["scans"]]
    path = workdir / f"{site_id}.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path, site_id


def measure(n: int, step_deg: float, root: Path, cores: int) -> dict:
    workdir = root / f"dense-{n}"
    workdir.mkdir(parents=True, exist_ok=True)
    config, site_id = family_config(n, step_deg, workdir)
    print(f"[{time.strftime('%H:%M:%S')}] {site_id}: generating the raw data", flush=True)
    sim_wall, _ = campaign.snakemake(workdir, config, cores, "--until", "simulate")
    print(f"[{time.strftime('%H:%M:%S')}] {site_id}: data {sim_wall:.0f} s; the campaign", flush=True)
    wall, cpu = campaign.snakemake(workdir, config, cores)
    results = workdir / "results" / site_id
    records = [r for r in campaign.jobs(results) if r["stage"] != "simulate"]
    points = [json.loads(p.read_text())["points"] for p in sorted((results / "import").glob("*.json"))]
    icp = json.loads((results / "registration" / "icp.json").read_text())
    print(f"[{time.strftime('%H:%M:%S')}] {site_id}: campaign {wall:.0f} s wall, {cpu:.0f} s CPU", flush=True)
    return {"scans": n, "site": site_id, "wall_s": wall, "cpu_s": cpu, "simulate_s": sim_wall, "jobs": records,
            "points": points, "pairs": len(icp["pairs"])}  # fmt: skip


def per_stage(run: dict) -> dict:
    """stage -> jobs, wall, CPU, peak RSS of its largest job, and time per unit: per scan for the jobs that
    run once a scan (their job name ends in a scan id), per pair for FBR and ICP, per run otherwise."""
    out = {}
    scan_ids = {Path(p).stem for p in run.get("scan_ids", [])} or {f"scan{k:03d}" for k in range(run["scans"])}
    for r in run["jobs"]:
        s = out.setdefault(r["stage"], {"jobs": 0, "wall_s": 0.0, "cpu_s": 0.0, "peak_mb": 0.0, "per_scan": True})
        s["jobs"] += 1
        s["wall_s"] += r["wall_s"] or 0.0
        s["cpu_s"] += r["cpu_s"] or 0.0
        s["peak_mb"] = max(s["peak_mb"], r["rss_mb"] or 0.0)
        s["per_scan"] &= Path(r["job"]).name in scan_ids
    for stage, s in out.items():
        if stage in PAIR_STAGES:
            s["unit"], units = "pair", max(1, run["pairs"])
        elif s["per_scan"] and s["jobs"] == run["scans"]:
            s["unit"], units = "scan", run["scans"]
        else:
            s["unit"], units = "run", 1
        s["per_unit_s"], s["per_unit_cpu_s"] = s["wall_s"] / units, s["cpu_s"] / units
    return out


def linear(first: float, last: float, n_first: int, n_last: int, n: int) -> float:
    """The straight line through two runs' figures, at ``n``: fixed start-up plus a share per scan."""
    slope = (last - first) / (n_last - n_first)
    return max(first + slope * (n - n_first), 0.0)


def report(runs: list[dict]) -> list[str]:
    """Print the tables; return the ratio targets missed."""
    first, last = runs[0], runs[-1]
    stages = {run["scans"]: per_stage(run) for run in runs}
    names = sorted(stages[last["scans"]], key=lambda k: -stages[last["scans"]][k]["wall_s"])
    mean_points = sum(last["points"]) / len(last["points"])
    print(f"\n# bench/scale.py - {platform.node()}, {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"dense site family, {mean_points / 1e6:.2f} M points a scan on average; runs of "
          + ", ".join(f"{r['scans']} scans ({r['wall_s']:.0f} s wall, {r['cpu_s']:.0f} s CPU, data {r['simulate_s']:.0f} s excluded)"
                      for r in runs))  # fmt: skip
    header = " | ".join(f"{r['scans']} scans: wall s / CPU s / peak MB / s per unit" for r in runs)
    print(f"\n| stage | unit | {header} |\n|---|---|" + "---:|" * len(runs))
    for name in names:
        cells = []
        for r in runs:
            s = stages[r["scans"]].get(name)
            cells.append("-" if s is None else f"{s['wall_s']:.1f} / {s['cpu_s']:.1f} / {s['peak_mb']:.0f} / {s['per_unit_s']:.2f}")
        print(f"| {name} | {stages[last['scans']][name]['unit']} | " + " | ".join(cells) + " |")
    missed = []
    # Time per unit is held on CPU seconds: a job's wall time also counts what the host's other work and
    # the per-scan jobs running side by side took from it (the wall ratio is printed beside it).
    print(f"\n| stage | peak MB per job, {last['scans']} / {first['scans']} scans (<= {RATIO_MEMORY}) | "
          f"CPU time per unit, {last['scans']} / {first['scans']} scans (<= {RATIO_TIME}) | wall time per unit |"
          "\n|---|---:|---:|---:|")
    for name in names:
        a, b = stages[first["scans"]].get(name), stages[last["scans"]][name]
        if a is None or not a["peak_mb"] or not a["per_unit_s"]:
            continue
        mem, wall = b["peak_mb"] / a["peak_mb"], b["per_unit_s"] / a["per_unit_s"]
        t = b["per_unit_cpu_s"] / a["per_unit_cpu_s"] if a["per_unit_cpu_s"] else wall
        flags = []
        if mem > RATIO_MEMORY and b["peak_mb"] > MEMORY_FLOOR_MB:
            flags.append(f"{name} memory x{mem:.2f} > {RATIO_MEMORY}")
        if b["unit"] != "run" and t > RATIO_TIME and b["per_unit_cpu_s"] > 0.5:  # sub-second: start-up noise
            flags.append(f"{name} CPU time per {b['unit']} x{t:.2f} > {RATIO_TIME}")
        missed += flags
        grows = b["unit"] == "run"
        time_cell = "(grows with the scans)" if grows else f"{t:.2f}" + (" MISSED" if any("time" in f for f in flags) else "")
        print(f"| {name} | {mem:.2f}{' MISSED' if any('memory' in f for f in flags) else ''} | {time_cell} | "
              f"{'-' if grows else f'{wall:.2f}'} |")
    s = stages[last["scans"]]
    per_scan_jobs = [n for n in names if s[n]["unit"] == "scan"]
    per_scan_total = sum(s[n]["per_unit_s"] for n in per_scan_jobs)
    print(f"\nIssue #19's targets at {mean_points / 1e6:.1f} M points a scan, from the {last['scans']}-scan run:")
    print("| figure | measured | target | |\n|---|---:|---:|---|")
    per_scan_cpu = sum(s[n]["per_unit_cpu_s"] for n in per_scan_jobs)
    # the per-scan target is compute: CPU seconds (the wall, which the host's load inflates, beside it)
    rows = [(f"per-scan stages together ({', '.join(per_scan_jobs)}) per scan, CPU (wall {per_scan_total:.1f} s)",
             per_scan_cpu, PER_SCAN_TARGET_S)]  # fmt: skip
    rows += [(f"{n} per pair", s[n]["per_unit_s"], t) for n, t in TARGETS_PER_PAIR_S.items() if n in s]
    rows += [(f"{n} per scan", s[n]["wall_s"] / last["scans"], t) for n, t in TARGETS_PER_SCAN_S.items() if n in s]
    for what, got, target in rows:
        print(f"| {what} | {got:.1f} s | {target:.0f} s | {'met' if got <= target else f'missed by {got - target:.1f} s'} |")
    # The dense garden house: per-scan jobs spread over the cores; FBR and ICP per pair; every other job
    # (once a run or once a day) on the straight line through the smallest and the largest run.
    cores, n, pairs = 2, GARDEN_HOUSE["scans"], GARDEN_HOUSE["pairs"]
    scan_jobs = per_scan_total * n
    pair_jobs = sum(s[k]["per_unit_s"] for k in PAIR_STAGES if k in s) * pairs
    f = stages[first["scans"]]
    other = sum(linear(f[k]["wall_s"] if k in f else 0.0, s[k]["wall_s"], first["scans"], last["scans"], n)
                for k in names if s[k]["unit"] == "run")  # fmt: skip
    two_cores = scan_jobs / cores + pair_jobs + other
    cluster = per_scan_total + pair_jobs + other  # every scan's jobs on a node of their own, at once
    print(f"\nDense garden house ({n} scans, {pairs} sequential pairs), projected:")
    print(f"- 2 cores: per-scan jobs {per_scan_total:.1f} s x {n} / {cores} = {scan_jobs / cores / 60:.1f} min"
          f" + FBR and ICP {pair_jobs / pairs:.1f} s x {pairs} pairs = {pair_jobs / 60:.1f} min"
          f" + the other jobs, on the line through {first['scans']} and {last['scans']} scans, at {n}: "
          f"{other / 60:.1f} min = **{two_cores / 60:.0f} min** (target 60 min)")  # fmt: skip
    print(f"- a cluster (profiles/slurm), each scan's jobs on a node of their own: {per_scan_total:.0f} s + "
          f"{(pair_jobs + other) / 60:.1f} min of campaign jobs = {cluster / 60:.0f} min")
    return missed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--step-deg", type=float, default=0.06)
    ap.add_argument("--workdir", type=Path, help="run here (kept); default a temporary folder, removed")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write the measurements here")
    ap.add_argument("--from-json", type=Path, help="print the tables of a run saved with --json (nothing is run)")
    args = ap.parse_args()
    if args.from_json:
        missed = report(json.loads(args.from_json.read_text())["runs"])
        print("\nratio targets: " + ("all met" if not missed else "MISSED: " + "; ".join(missed)))
        return 1 if missed else 0
    root = args.workdir or Path(tempfile.mkdtemp(prefix="scanflow-scale-"))
    try:
        runs = [measure(n, args.step_deg, root, args.cores) for n in sorted(args.scans)]
        missed = report(runs)
        if args.json:
            args.json.write_text(json.dumps({"runs": runs, "missed": missed}, indent=1))
        print("\nratio targets: " + ("all met" if not missed else "MISSED: " + "; ".join(missed)))
        return 1 if missed else 0
    finally:
        if args.workdir is None:
            import shutil

            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
