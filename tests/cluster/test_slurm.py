"""The tiny site through a real single-node SLURM (`--workflow-profile profiles/slurm`) gives the same outputs as
a local run (docs/cluster.md).

The fixture `slurm_cluster` (conftest.py) brings up munge, slurmctld and slurmd on localhost; `.ci/slurm`
installs them. Every file under results/tiny/ is compared by sha256, except the run's own records
(logs/, benchmarks/, Snakemake's .snakemake_timestamp markers) and the files that carry the time of the
run, which are compared with their time fields removed (TIME_BEARING below).
"""

import hashlib
import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pye57
import pytest
from plyfile import PlyData

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
SITE = "tiny"
TIMEOUT_S = 900  # the SLURM run of tiny takes about a minute here; a stuck status check must not hang CI
pytestmark = [pytest.mark.workflow, pytest.mark.slow]

SKIPPED_DIRS = {"logs", "benchmarks", ".snakemake"}
# Measured durations inside the outputs (JSON keys): they differ between any two runs.
DURATION_KEY = re.compile(r"(^|_)seconds$|_per_second$")
TIME_KEYS = {"startTime", "endTime", "datePublished", "dateCreated", "dateModified"}  # the RO-Crate's
# Floating-point results whose last bits depend on the thread count and on the order of parallel reductions
# (Open3D's ICP, BLAS): equal within this tolerance (metres, radians, degrees, or relative).
REL_TOL = ABS_TOL = 1e-9


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _strip(node):
    """A JSON tree without duration keys and the RO-Crate's start/end/publication times."""
    if isinstance(node, dict):
        return {k: _strip(v) for k, v in node.items() if k not in TIME_KEYS and not DURATION_KEY.search(k)}
    if isinstance(node, list):
        return [_strip(v) for v in node]
    return node


def _close(a, b, where="") -> list[str]:
    """Where two JSON trees (or arrays) differ beyond the tolerance; exact for everything but floats."""
    if isinstance(a, dict) and isinstance(b, dict):
        if sorted(a) != sorted(b):
            return [f"{where}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in _close(a[k], b[k], f"{where}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _close(x, y, f"{where}[{i}]")]
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return [f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"]
        if a.dtype.kind == "f":
            ok = np.isclose(a, b, rtol=REL_TOL, atol=ABS_TOL, equal_nan=True)
            return [] if ok.all() else [f"{where}: {np.count_nonzero(~ok)} values beyond tolerance"]
        return [] if np.array_equal(a, b) else [f"{where}: {np.count_nonzero(a != b)} values differ"]
    if isinstance(a, float) and isinstance(b, (int, float)) or isinstance(b, float) and isinstance(a, (int, float)):
        return [] if math.isclose(a, b, rel_tol=REL_TOL, abs_tol=ABS_TOL) else [f"{where}: {a!r} != {b!r}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def _report_text(path: Path) -> str:
    """The report without its run-time section and the colouring's measured times and speed."""
    text = re.sub(r'<section id="runtime">.*?</section>', "", path.read_text(), flags=re.S)
    text = re.sub(r"(<th>[^<]*(time \(s\)|per second)</th><td>)[^<]*", r"\1", text)  # stage time, tests per second
    return re.sub(r"(<td>[\d.]+%</td><td>)[\d.]+(</td></tr>)", r"\1\2", text)  # colouring: time (s) column


def _ply(path: Path) -> dict:
    ply = PlyData.read(str(path))
    return {"comments": list(ply.comments), "obj_info": list(ply.obj_info),
            **{f"{e.name}.{p.name}": np.asarray(e.data[p.name]) for e in ply.elements for p in e.properties}}


def _e57(path: Path) -> dict:
    e57 = pye57.E57(str(path))
    out = {"scans": e57.scan_count, "bytes": path.stat().st_size}
    for i in range(e57.scan_count):
        header = e57.get_header(i)
        out[f"{i}.pose"] = [np.asarray(header.rotation), np.asarray(header.translation)]
        for name, values in e57.read_scan_raw(i, ignore_unsupported_fields=True).items():
            out[f"{i}.{name}"] = np.asarray(values)
    return out


def _text(path: Path) -> list | None:
    """A text output (matrices/*.txt, frames, CSV) as its tokens, numbers as floats; None if not text."""
    try:
        tokens = re.split(r"[\s,;]+", path.read_text())
    except UnicodeDecodeError:
        return None
    out = []
    for token in tokens:
        try:
            out.append(float(token))
        except ValueError:
            out.append(token)
    return out


def _bag_info(a: Path, b: Path) -> list[str]:
    """bag-info.txt: Bagging-Date is the day; Payload-Oxum's byte count follows the sizes of the JSON files
    whose floats differ in their last digits (a shorter repr), its file count must not differ."""
    def fields(path):
        out = {}
        for line in path.read_text().splitlines():
            key, _, value = line.partition(":")
            if key == "Payload-Oxum":
                value = value.split(".")[-1]  # <bytes>.<files>
            if key != "Bagging-Date":
                out[key] = value.strip()
        return out

    fa, fb = fields(a), fields(b)
    return [f"{k}: {fa.get(k)!r} != {fb.get(k)!r}" for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)]


def _crate(a: Path, b: Path, may_differ: set) -> list[str]:
    """The RO-Crate: the same entities; times dropped, and the checksum and size of a file dropped where
    that file itself may differ (compared above) or is a log."""
    def entities(path):
        graph = json.loads(path.read_text())["@graph"]
        for entity in graph:
            ident = entity["@id"]
            prefix = f"#file:results/{SITE}/"
            rel = ident[len(prefix):] if ident.startswith(prefix) else f"deposit/data/{ident}"
            if rel in may_differ or rel.split("/")[0] in SKIPPED_DIRS:
                entity.pop("sha256", None)
                entity.pop("contentSize", None)
        return _strip(graph)

    ea, eb = entities(a), entities(b)
    actions = [sum(e.get("@type") == "CreateAction" for e in g) for g in (ea, eb)]
    if actions[0] != actions[1]:
        return [f"the crate records {actions[0]} jobs in the local run, {actions[1]} in the SLURM run (each "
                "job of a SLURM run once per output: scanflow/provenance.py groups an output's record into a "
                "job by its start and end times, and the submitting Snakemake writes starttime > endtime)"]
    return _close(ea, eb, "@graph")


def _manifest_lines(path: Path) -> dict:
    """(tag)manifest-*.txt of the BagIt deposit: {file named: checksum}."""
    return dict(reversed(line.split(None, 1)) for line in path.read_text().splitlines() if line.strip())


def _compare(local: Path, slurm: Path) -> tuple[int, dict, list[str]]:
    """Compare every output of the two runs: (files compared, {file: how it differs but passes}, [failures])."""
    def files(root):
        return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()
                      and p.relative_to(root).parts[0] not in SKIPPED_DIRS and p.name != ".snakemake_timestamp")

    names = files(local)
    assert names == files(slurm), sorted(set(names) ^ set(files(slurm)))
    differ = [rel for rel in names if _sha(local / rel) != _sha(slurm / rel)]
    passed, failed = {}, []
    for rel in differ:
        a, b = local / rel, slurm / rel
        if rel.endswith("bag-info.txt"):
            problems, why = _bag_info(a, b), "Bagging-Date; payload bytes (file sizes above)"
        elif rel.endswith("ro-crate-metadata.json"):
            problems = _crate(a, b, set(differ))
            why = "start/end times; checksums and sizes of the files above and of logs/"
        elif rel.endswith("index.html") and "/report/" in f"/{rel}":
            problems = [] if _report_text(a) == _report_text(b) else ["beyond the run-time section and colour timings"]
            why = "run-time section, colouring seconds and speed"
        elif rel.endswith(".json"):
            problems = _close(_strip(json.loads(a.read_text())), _strip(json.loads(b.read_text())))
            why = "durations"
            if _strip(json.loads(a.read_text())) != _strip(json.loads(b.read_text())):
                why += f"; floats within {REL_TOL:g}"
        elif rel.endswith(".ply"):
            problems, why = _close(_ply(a), _ply(b)), f"coordinates within {REL_TOL:g}"
        elif rel.endswith(".e57"):
            problems, why = _close(_e57(a), _e57(b)), f"coordinates within {REL_TOL:g}"
        elif re.search(r"(^|/)(tag)?manifest-sha\d+\.txt$", rel):
            ma, mb = _manifest_lines(a), _manifest_lines(b)
            folder = rel.rsplit("/", 1)[0] + "/" if "/" in rel else ""
            bad = [n for n in sorted(set(ma) | set(mb)) if ma.get(n) != mb.get(n) and f"{folder}{n}" not in differ]
            problems, why = [f"checksum of {n}" for n in bad], "checksums of the files above"
        elif rel.startswith("deposit/data/workflow/"):
            problems, why = ["the workflow's own source differs: was the checkout edited between the runs?"], ""
        elif _text(a) is not None and _text(b) is not None:
            problems, why = _close(_text(a), _text(b)), f"numbers within {REL_TOL:g}"
        else:
            problems, why = ["no tolerance defined for this file"], ""
        if problems:
            failed.append(f"{rel}: {'; '.join(problems[:5])}")
        else:
            passed[rel] = why
    return len(names), passed, failed


def _snakemake(env: dict, workdir: Path, *extra, timeout=None) -> tuple[subprocess.CompletedProcess, float]:
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir),
           "--configfile", str(REPO / "config" / "sites" / f"{SITE}.yaml"), *extra]  # fmt: skip
    if timeout:
        cmd = ["timeout", "--kill-after=30", str(timeout), *cmd]
    start = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=workdir)
    return proc, time.monotonic() - start


def _jobs_run(log: str) -> int:
    """Jobs Snakemake ran, from its "Job stats" table (the target rule `all` is no job)."""
    table = log.split("Job stats:", 1)[1]
    counts = dict(re.findall(r"^(\w+)\s+(\d+)\s*$", table, flags=re.M))
    return sum(int(n) for rule, n in counts.items() if rule not in ("total", "all"))


def test_tiny_through_slurm_matches_local(slurm_cluster, tiny_reference, tmp_path):
    # the local run is the session's plain run of tiny (tests/conftest.py), made with the same command
    local_dir, local_log, local_s = tiny_reference.work, tiny_reference.log, tiny_reference.seconds
    slurm_dir = tmp_path / "slurm"
    slurm_dir.mkdir()

    slurm, slurm_s = _snakemake(
        slurm_cluster.env, slurm_dir, "--workflow-profile", str(REPO / "profiles" / "slurm"),
        # Keep the per-job SLURM logs (counted below); poll an idle one-node cluster every second (the
        # profile's 5 s suit a shared cluster; MinJobAge=300 stays above 3 x the initial wait).
        "--slurm-keep-successful-logs", "--slurm-init-seconds-before-status-checks", "1",
        "--seconds-between-status-checks", "1",
        timeout=TIMEOUT_S)
    log = slurm.stdout + slurm.stderr
    assert slurm.returncode == 0, f"exit {slurm.returncode} (124: timed out after {TIMEOUT_S} s)\n{log[-4000:]}"
    print(f"tiny: local {local_s:.1f} s, SLURM {slurm_s:.1f} s")

    # The jobs really went through SLURM: per job Snakemake ran, one sbatch submission, one job that
    # slurmctld saw end with exit code 0 and one SLURM log; nothing but the target `all` ran locally.
    jobs = _jobs_run(local_log)
    assert jobs >= 20 and _jobs_run(log) == jobs
    submitted = set(re.findall(r"has been submitted with SLURM jobid (\d+)", log))
    assert len(submitted) == jobs, log[-3000:]
    completed = set(re.findall(r"_job_complete: JobId=(\d+) WEXITSTATUS 0", slurm_cluster.ctld_log.read_text()))
    assert submitted <= completed, sorted(submitted - completed)
    slurm_logs = list((slurm_dir / ".snakemake" / "slurm_logs").rglob("*.log"))
    assert len(slurm_logs) == jobs, sorted(p.name for p in slurm_logs)
    assert "localrule" not in log.replace("localrule all:", "")

    # Same outputs: identical, or differing only where the run's time or thread-dependent last bits show.
    compared, passed, failed = _compare(local_dir / "results" / SITE, slurm_dir / "results" / SITE)
    print(f"  {compared} files compared, {compared - len(passed) - len(failed)} identical; differ but accepted:")
    for rel, why in sorted(passed.items()):
        print(f"    {rel} ({why})")
    assert failed == [], failed
