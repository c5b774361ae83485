"""Reruns by design (issue #7): a change reruns exactly the jobs that depend on it.

A small two-day campaign is simulated once; its raw files are then processed as a real campaign
would be (a site config listing the days and raw files, no simulation block), so that adding a day
or touching a raw file is what a survey team does. Each test compares three sets of jobs:
  expected  from Snakemake's own DAG (`--forceall --dag`): the jobs the change makes necessary (the
            changed rule's jobs, or the new day's) and every job downstream of them;
  planned   what `snakemake --dry-run` says it will run after the change;
  ran       what the real run then ran.
"""

import copy
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
pytestmark = [pytest.mark.workflow, pytest.mark.slow]
PER_SCAN = {"import_scan", "import_photos", "panorama", "markers", "undistort", "colour"}


def run(workdir: Path, config: Path, *args: str, check: bool = True) -> str:
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir), "--configfile", str(config),
           "--cores", "2", *args]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if check and proc.returncode:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{(proc.stdout + proc.stderr)[-4000:]}")
    return proc.stdout + proc.stderr


def job_key(rule: str, wildcards: str) -> tuple:
    """A job as (rule, sorted wildcard pairs), from Snakemake's "a=x, b=y"."""
    pairs = re.findall(r"(\w+)=([^,]+)", wildcards)
    return (rule, tuple(sorted((k, v.strip()) for k, v in pairs)))


def parse_jobs(text: str) -> list[dict]:
    """The jobs of a dry run's plan or a run's log: each "rule X:" block with its input, output and
    wildcards lines."""
    jobs, job = [], None
    for line in text.splitlines() + ["rule _end:"]:
        m = re.match(r"^(?:local)?rule (\w+):$", line.strip())
        if m:
            if job is not None and job["rule"] != "all":
                job["key"] = job_key(job["rule"], job["wildcards"])
                jobs.append(job)
            job = {"rule": m.group(1), "wildcards": "", "input": [], "output": [], "reason": ""}
        elif job is not None:
            field, _, value = line.strip().partition(": ")
            if field in ("input", "output"):
                job[field] = [v.strip() for v in value.split(", ") if v.strip()]
            elif field in ("wildcards", "reason"):
                job[field] = value
    return jobs


def jobs_in_log(text: str) -> set:
    return {job["key"] for job in parse_jobs(text)}


def dag(workdir: Path, config: Path) -> tuple[dict, dict]:
    """Snakemake's whole DAG (every job of a forced dry run, linked where one job's output is another's
    input): job -> its outputs, and job -> the jobs that read them."""
    jobs = parse_jobs(run(workdir, config, "--forceall", "--dry-run"))
    maker = {out: job["key"] for job in jobs for out in job["output"]}
    consumers: dict[tuple, set] = {job["key"]: set() for job in jobs}
    for job in jobs:
        for path in job["input"]:
            if path in maker:
                consumers[maker[path]].add(job["key"])
    return {job["key"]: job["output"] for job in jobs}, consumers


def downstream(consumers: dict, start: set) -> set:
    """The jobs ``start`` and every job that consumes, directly or not, what they make."""
    seen, todo = set(), list(start)
    while todo:
        job = todo.pop()
        if job not in seen:
            seen.add(job)
            todo.extend(consumers[job])
    return seen


def write_site(path: Path, site: dict) -> Path:
    path.write_text(yaml.safe_dump(site, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A simulated two-day campaign (tiny's room, a third scan on day 2) as raw files, and a site config
    that processes them as a real campaign: day 1 first; the workflow has run to the end on it."""
    from scanflow.config import load_site

    work = tmp_path_factory.mktemp("reruns")
    sim = yaml.safe_load((REPO / "config" / "sites" / "tiny.yaml").read_text())
    sim["site"]["id"] = "rerun-sim"
    sim["raw_dir"] = "results/rerun-sim/raw"
    sim["simulation"]["days"].append({"id": "day2", "scans": [{"id": "scan002", "at": [3.0, 1.2, 90]}]})
    sim_config = write_site(work / "rerun-sim.yaml", sim)
    run(work, sim_config, "--until", "simulate")
    derived = load_site(sim_config)  # the days, camera and robot a real campaign's config would list
    site = {k: derived[k] for k in ("site", "stages", "camera", "robot")}
    site["site"] = dict(site["site"], id="rerun", name="Rerun test campaign")
    site["raw_dir"] = str(work / "results" / "rerun-sim" / "raw")
    all_days = derived["days"]
    config = work / "rerun.yaml"
    write_site(config, dict(site, days=copy.deepcopy(all_days[:1])))
    run(work, config)
    return {"work": work, "config": config, "site": site, "days": all_days}


def check_change(campaign, changed_jobs_of, new_site: dict | None = None) -> tuple[set, set]:
    """Apply a change (a new site config), then: expected (from the DAG) == planned == ran."""
    work, config = campaign["work"], campaign["config"]
    if new_site is not None:
        write_site(config, new_site)
    outputs, consumers = dag(work, config)
    expected = downstream(consumers, {job for job in outputs if changed_jobs_of(job)})
    planned = jobs_in_log(run(work, config, "--dry-run"))
    assert planned == expected, (sorted(planned - expected), sorted(expected - planned))
    ran = jobs_in_log(run(work, config))
    assert ran == planned, (sorted(ran - planned), sorted(planned - ran))
    assert "Nothing to be done" in run(work, config, "--dry-run")
    return expected, ran


def test_adding_a_day_runs_the_new_scans_per_scan_stages_then_the_campaign_stages(campaign):
    work, config = campaign["work"], campaign["config"]
    write_site(config, dict(campaign["site"], days=copy.deepcopy(campaign["days"])))
    outputs, consumers = dag(work, config)
    plan = parse_jobs(run(work, config, "--dry-run"))
    # what the new day makes necessary: the jobs whose outputs do not exist yet, the campaign jobs whose
    # parameters list the scans (pairs), and everything that reads what they make
    new = {job for job, files in outputs.items() if not all((work / f).exists() for f in files)}
    relisted = {job["key"] for job in plan if job["reason"].startswith("Params have changed")}
    assert relisted and all(wc == () for _, wc in relisted), sorted(relisted)  # campaign stages only
    expected = downstream(consumers, new | relisted)
    planned = {job["key"] for job in plan}
    assert planned == expected, (sorted(planned - expected), sorted(expected - planned))
    per_scan = [dict(wc) for rule, wc in planned if rule in PER_SCAN]
    assert {wc.get("scan", wc.get("position")) for wc in per_scan} == {"scan002", "day2-cal0", "day2-cal1"}
    assert ("import_scan", (("scan", "scan002"),)) in planned and ("colour", (("scan", "scan002"),)) in planned
    assert {"import_logs", "cocalibrate", "pairs", "fbr", "icp", "global_registration", "export", "deposit"} <= {
        rule for rule, _ in planned}
    ran = jobs_in_log(run(work, config))
    assert ran == planned, (sorted(ran - planned), sorted(planned - ran))
    assert (work / "results" / "rerun" / "colour" / "scan002.ply").is_file()
    assert "Nothing to be done" in run(work, config, "--dry-run")


def test_an_icp_parameter_reruns_icp_and_what_follows_only(campaign):
    site = yaml.safe_load(campaign["config"].read_text())
    site["stages"]["icp"]["max_iterations"] = site["stages"]["icp"]["max_iterations"] + 7
    expected, ran = check_change(campaign, lambda job: job[0] == "icp", site)
    rules = {rule for rule, _ in ran}
    assert "icp" in rules and "global_registration" in rules and "export" in rules
    assert not rules & {"import_scan", "panorama", "fbr", "colour", "undistort", "import_photos", "intrinsics"}


def test_a_colouring_parameter_reruns_colouring_and_what_follows_only(campaign):
    site = yaml.safe_load(campaign["config"].read_text())
    site["stages"]["colour"]["method"] = "embree" if site["stages"]["colour"]["method"] == "kdtree" else "kdtree"
    expected, ran = check_change(campaign, lambda job: job[0] == "colour", site)
    rules = {rule for rule, _ in ran}
    assert "colour" in rules and "export" in rules
    assert not rules & {"import_scan", "panorama", "fbr", "icp", "global_registration", "undistort", "cocalibrate"}


def test_touching_a_raw_file_reruns_nothing(campaign):
    import os

    work, config = campaign["work"], campaign["config"]
    raw = Path(campaign["site"]["raw_dir"])
    scan = raw / "scans" / "scan000.e57"
    assert scan.stat().st_size > 1_000_000  # above Snakemake's default checksum limit
    for path in (scan, raw / "photos" / "scan000" / "scan000_p0.jpg", raw / "logs" / "day1" / "wheels.csv"):
        os.utime(path)  # touched: newer than every output, same bytes
    assert "Nothing to be done" in run(work, config, "--dry-run")
    # the profile's raised checksum limit is what makes this work: with Snakemake's default the scan reruns
    plan = jobs_in_log(run(work, config, "--dry-run", "--max-checksum-file-size", "1MB"))
    assert ("import_scan", (("scan", "scan000"),)) in plan
