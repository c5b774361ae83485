"""Benchmark: a whole campaign end to end (issue #8 part 5): wall, CPU, peak memory per stage, job start-up.

    python bench/campaign.py [--site garden-house] [--workdir DIR] [--keep] [--cores 2]
    python bench/campaign.py --site tiny --step-deg 0.06     # scans of ~10 million points (0.07: 7.35 M)
    python bench/campaign.py --raw-from /tmp/earlier-run      # reuse a run's generated raw data

Runs the site's workflow in a scratch directory (``--workdir``, default a temporary one) in two steps,
timed apart: first the raw data (``--until simulate``: data generation, not part of the campaign's
time), then everything else. ``--step-deg`` rewrites the simulated scanner's step (and the calibration
captures') into a copy of the site config, to measure the stages on large scans. ``--raw-from DIR``
copies the raw data, truth and the simulate job's benchmark and log of an earlier ``--workdir DIR`` run
of the same site (the generator is deterministic), so a second measurement skips the generation; its
time is then the earlier run's.

From Snakemake's benchmark files (results/<site>/benchmarks/, one per job) it takes each job's wall time,
CPU time and peak resident set; from each job's log the ``compute`` line scanflow.stage writes around
the stage's own work (imports and interpreter start excluded). Per stage and in total:

    start-up share = 1 - sum(compute wall) / sum(job wall)

Prints a markdown table (for BENCHMARKS.md) and checks the targets on 2 cores: the campaign under
30 minutes, start-up under 10 % of the jobs' wall time, no stage above 4 GB. Exit code 1 names the
target missed and by how much.
"""

import argparse
import csv
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from scanflow.stage import COMPUTE_PATTERN  # noqa: E402

SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
TARGETS = {"wall_s": 30 * 60, "startup_share": 0.10, "peak_rss_mb": 4096}


def site_config(site: str, step_deg: float | None, workdir: Path) -> tuple[Path, str]:
    """The config file to run and its site id (a copy with the scanner step changed for --step-deg)."""
    source = REPO / "config" / "sites" / f"{site}.yaml"
    if step_deg is None:
        return source, site
    config = yaml.safe_load(source.read_text())
    if "simulation" not in config:
        raise SystemExit(f"{source}: --step-deg needs a simulated site")
    site_id = f"{site}-{step_deg:g}deg".replace(".", "p")
    config["site"]["id"] = site_id
    config["raw_dir"] = f"results/{site_id}/raw"
    config["simulation"]["scanner"]["step_deg"] = step_deg
    config["simulation"].setdefault("calibration", {})["step_deg"] = step_deg
    path = workdir / f"{site_id}.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path, site_id


def snakemake(workdir: Path, config: Path, cores: int, *extra: str) -> tuple[float, float]:
    """Run Snakemake; (wall s, CPU s of all its children). Its output goes to workdir/snakemake-*.log."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    name = "simulate" if "--until" in extra else "campaign"
    with open(workdir / f"snakemake-{name}.log", "w") as out:
        proc = subprocess.run([SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir), "--configfile",
                               str(config), "--cores", str(cores), *extra], stdout=out, stderr=subprocess.STDOUT)  # fmt: skip
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        tail = (workdir / f"snakemake-{name}.log").read_text().splitlines()[-30:]
        raise SystemExit(f"snakemake failed ({name}), exit {proc.returncode}:\n" + "\n".join(tail))
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def reuse_raw(source: Path, results: Path) -> None:
    """Copy what the simulate job wrote (raw/, truth/, its benchmark and log) from an earlier run."""
    for rel in ("raw", "truth", "benchmarks/simulate.tsv", "logs/simulate.log"):
        if not (source / rel).exists():
            raise SystemExit(f"--raw-from: {source / rel} not found (a --workdir of an earlier run of this site?)")
        (results / rel).parent.mkdir(parents=True, exist_ok=True)
        if (source / rel).is_dir():
            shutil.copytree(source / rel, results / rel, dirs_exist_ok=True)
        else:
            shutil.copy2(source / rel, results / rel)


def stage_of(rel: Path) -> str:
    """The stage a benchmark or log file belongs to: its folder below benchmarks/ (or its name)."""
    return "/".join(rel.parts[:-1]) or rel.stem


def jobs(results: Path) -> list[dict]:
    """One record per job: stage, job, wall/CPU s and peak RSS MB (benchmark file), compute s (log)."""
    out = []
    for path in sorted((results / "benchmarks").rglob("*.tsv")):
        rel = path.relative_to(results / "benchmarks")
        with open(path, newline="") as f:
            row = next(csv.DictReader(f, delimiter="\t"))
        log = results / "logs" / rel.with_suffix(".log")
        match = re.search(COMPUTE_PATTERN, log.read_text()) if log.is_file() else None
        number = lambda key: float(row[key]) if row.get(key) not in (None, "", "NA", "-") else None  # noqa: E731
        out.append({"stage": stage_of(rel), "job": rel.with_suffix("").as_posix(), "wall_s": number("s"),
                    "cpu_s": number("cpu_time"), "rss_mb": number("max_rss"),
                    "compute_s": float(match["wall"]) if match else None})  # fmt: skip
    return out


def table(records: list[dict]) -> list[dict]:
    """Per stage: jobs, wall, compute, start-up share, CPU, peak RSS, the longest job; longest total first."""
    stages = {}
    for r in records:
        stages.setdefault(r["stage"], []).append(r)
    rows = []
    for stage, js in stages.items():
        wall = sum(j["wall_s"] or 0 for j in js)
        compute = sum(j["compute_s"] or 0 for j in js)
        rows.append({"stage": stage, "jobs": len(js), "wall_s": wall, "compute_s": compute,
                     "startup_share": 1 - compute / wall if wall else 0.0, "cpu_s": sum(j["cpu_s"] or 0 for j in js),
                     "peak_rss_mb": max((j["rss_mb"] or 0 for j in js), default=0),
                     "longest": max(js, key=lambda j: j["wall_s"] or 0)["job"],
                     "unmeasured": sum(j["compute_s"] is None for j in js)})  # fmt: skip
    return sorted(rows, key=lambda r: -r["wall_s"])


def markdown(rows: list[dict], totals: dict) -> str:
    lines = ["| stage | jobs | job wall s | compute s | start-up | CPU s | peak RSS MB | longest job |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['stage']} | {r['jobs']} | {r['wall_s']:.1f} | {r['compute_s']:.1f} | "
                     f"{100 * r['startup_share']:.1f} % | {r['cpu_s']:.1f} | {r['peak_rss_mb']:.0f} | {r['longest']} |")
    lines.append(f"| **all** | {totals['jobs']} | {totals['job_wall_s']:.1f} | {totals['compute_s']:.1f} | "
                 f"**{100 * totals['startup_share']:.1f} %** | {totals['cpu_s']:.1f} | {totals['peak_rss_mb']:.0f} | |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--site", default="garden-house")
    ap.add_argument("--step-deg", type=float, help="simulated scanner step (0.06: ~10 M points per scan, 0.07: 7.35 M)")
    ap.add_argument("--workdir", type=Path, help="run here (kept) instead of a temporary folder")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write the measurements here")
    ap.add_argument("--raw-from", type=Path, help="an earlier --workdir of the same site: reuse its raw data")
    args = ap.parse_args()

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="scanflow-campaign-"))
    workdir.mkdir(parents=True, exist_ok=True)
    config, site_id = site_config(args.site, args.step_deg, workdir)
    print(f"scanflow campaign benchmark: {site_id} in {workdir} on {args.cores} cores", flush=True)
    try:
        if args.raw_from:
            reuse_raw(args.raw_from / "results" / site_id, workdir / "results" / site_id)
        sim_wall, sim_cpu = snakemake(workdir, config, args.cores, "--until", "simulate")
        if args.raw_from:
            sim_wall = next(j["wall_s"] for j in jobs(workdir / "results" / site_id) if j["stage"] == "simulate")
            sim_cpu = next(j["cpu_s"] for j in jobs(workdir / "results" / site_id) if j["stage"] == "simulate")
        print(f"data generation: {sim_wall:.1f} s wall, {sim_cpu:.1f} s CPU", flush=True)
        wall, cpu = snakemake(workdir, config, args.cores)
        results = workdir / "results" / site_id
        records = [r for r in jobs(results) if r["stage"] != "simulate"]
        rows = table(records)
        job_wall = sum(r["wall_s"] for r in rows)
        compute = sum(r["compute_s"] for r in rows)
        totals = {"jobs": len(records), "job_wall_s": job_wall, "compute_s": compute,
                  "startup_share": 1 - compute / job_wall if job_wall else 0.0, "cpu_s": sum(r["cpu_s"] for r in rows),
                  "peak_rss_mb": max(r["peak_rss_mb"] for r in rows)}  # fmt: skip
        points = [json.loads(p.read_text()).get("points") for p in sorted((results / "import").glob("*.json"))]
        points = [p for p in points if isinstance(p, int)]
        print()
        print(f"{site_id}: {len(points)} scans, {min(points, default=0):,}-{max(points, default=0):,} points each; "
              f"{platform.node()}, {os.cpu_count()} CPUs, {time.strftime('%Y-%m-%d')}")
        print(f"campaign wall {wall:.1f} s ({wall / 60:.1f} min), CPU {cpu:.1f} s; data generation {sim_wall:.1f} s "
              f"(excluded); {len(records)} jobs")
        print()
        print(markdown(rows, totals))
        unmeasured = [r["stage"] for r in rows if r["unmeasured"]]
        if unmeasured:
            print(f"\nno compute line in the logs of: {', '.join(unmeasured)} (counted as all start-up)")
        missed = []
        if wall > TARGETS["wall_s"]:
            missed.append(f"campaign wall {wall / 60:.1f} min > {TARGETS['wall_s'] / 60:.0f} min")
        if totals["startup_share"] > TARGETS["startup_share"]:
            missed.append(f"start-up {100 * totals['startup_share']:.1f} % > {100 * TARGETS['startup_share']:.0f} %")
        missed += [f"{r['stage']} peak {r['peak_rss_mb']:.0f} MB > {TARGETS['peak_rss_mb']} MB"
                   for r in rows if r["peak_rss_mb"] > TARGETS["peak_rss_mb"]]  # fmt: skip
        print("\ntargets: " + ("all met" if not missed else "MISSED: " + "; ".join(missed)))
        if args.json:
            args.json.write_text(json.dumps({"site": site_id, "wall_s": wall, "cpu_s": cpu, "simulate_wall_s": sim_wall,
                                             "stages": rows, "totals": totals, "missed": missed}, indent=2))  # fmt: skip
        return 1 if missed else 0
    finally:
        if args.workdir is None and not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
