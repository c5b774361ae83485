"""Benchmark: the monitoring stages on the demo pair (demo-later against demo), and what each part costs.

    python bench/change.py [--results results] [--repeat 2]

Needs `make demo` and `make run SITE=demo-later` (their results are read, nothing is written there).
Runs stages/change.py (and once stages/epoch.py) as Snakemake would, from the command line with 2
threads, into a temporary folder; prints per run the wall and CPU seconds, the peak memory of the job,
and the core points, beside the issue's target (the change stage under 60 s on 2 cores). The parts of a
change run are read from its log's timestamps. Not part of the test suite; results go to BENCHMARKS.md.
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGET_S = 60.0


def _run(cmd: list[str]) -> dict:
    """Run a stage; its wall and CPU seconds and its peak resident memory (sampled every 0.1 s)."""
    import psutil

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="2"))  # fmt: skip
    peak = 0
    watched = psutil.Process(proc.pid)
    while proc.poll() is None:
        try:
            peak = max(peak, watched.memory_info().rss)
        except psutil.Error:
            break
        time.sleep(0.1)
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{cmd[1]} failed:\n{err[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "peak_mb": peak / 2**20}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", default=str(REPO / "results"))
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    res = Path(args.results)
    early, late = res / "demo", res / "demo-later"
    for path in (early / "poses" / "global.json", late / "poses" / "global.json"):
        if not path.is_file():
            raise SystemExit(f"{path} missing: run `make demo` and `make run SITE=demo-later` first")
    e_ids, l_ids = list(json.loads((early / "poses/global.json").read_text())), list(json.loads((late / "poses/global.json").read_text()))
    py = sys.executable
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        epoch_json = Path(tmp) / "epoch.json"
        cmd = [py, str(REPO / "stages/epoch.py"), "--site", "demo-later", "--earlier", "demo",
               "--scans", *[str(late / f"import/{s}.ply") for s in l_ids], "--scan-ids", *l_ids,
               "--poses", str(late / "poses/global.json"), "--panoramas", *[str(late / f"panoramas/{s}") for s in l_ids],
               "--earlier-scans", *[str(early / f"import/{s}.ply") for s in e_ids], "--earlier-scan-ids", *e_ids,
               "--earlier-poses", str(early / "poses/global.json"),
               "--earlier-panoramas", *[str(early / f"panoramas/{s}") for s in e_ids],
               "--out-report", str(epoch_json), "--out-picture", str(Path(tmp) / "stable.png")]  # fmt: skip
        rows.append(("epoch", 1, _run(cmd), None))
        for k in range(args.repeat):
            log = Path(tmp) / f"change{k}.log"
            cmd = [py, str(REPO / "stages/change.py"), "--site", "demo-later", "--earlier", "demo",
                   "--epoch", str(epoch_json), "--scans", *[str(late / f"import/{s}.ply") for s in l_ids],
                   "--scan-ids", *l_ids, "--poses", str(late / "poses/global.json"),
                   "--covariance", str(late / "poses/global_covariance.json"),
                   "--earlier-scans", *[str(early / f"import/{s}.ply") for s in e_ids], "--earlier-scan-ids", *e_ids,
                   "--earlier-poses", str(early / "poses/global.json"),
                   "--earlier-covariance", str(early / "poses/global_covariance.json"),
                   "--out-report", str(Path(tmp) / "change.json"), "--out-laz", str(Path(tmp) / "change.laz"),
                   "--out-map", str(Path(tmp) / "change_map.png"), "--log", str(log)]  # fmt: skip
            m = _run(cmd)
            rows.append(("change", k + 1, m, json.loads((Path(tmp) / "change.json").read_text())["core_points"]))
    print(f"# bench/change.py, {time.strftime('%Y-%m-%d %H:%M')}, {platform.node()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}")  # fmt: skip
    print("| stage | run | wall s | CPU s | peak MB | core points | target |")
    print("|---|---|---|---|---|---|---|")
    for name, k, m, n in rows:
        target = f"< {TARGET_S:.0f} s: {'met' if m['wall_s'] < TARGET_S else 'missed'}" if name == "change" else "-"
        print(f"| {name} | {k} | {m['wall_s']:.1f} | {m['cpu_s']:.1f} | {m['peak_mb']:.0f} | {n if n else '-'} | {target} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
