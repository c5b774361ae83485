"""Kill and resume (issue #8 part 1): SIGKILL the whole tiny workflow at seeded points, resume, same result.

The workflow runs in its own process group, which is killed with SIGKILL (what the out-of-memory
killer or a pulled plug does: no handler runs, no cleanup) while jobs are running: each time in a
stage not hit before (so the kills spread over the whole DAG), on the n-th start of such a job plus a
delay, n and the delay drawn from a seeded generator. Then the recovery a survey team
would type: ``snakemake --unlock`` (a killed run leaves its lock) and the same command again; the
workflow profile has ``rerun-incomplete``, so jobs that were cut off run again.

After every kill, nothing half-written may pass for complete: every file under results/tiny/ is either
one Snakemake has marked incomplete (.snakemake/incomplete/, it reruns those) or already has its final
content (the same as in the uninterrupted reference run, measured times aside). A temporary file left
behind by a killed writer would fail that, and the final file set must equal the reference's.
"""

import base64
import os
import queue
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _runs import compare_runs, files, same_content, snakemake_command  # noqa: E402

pytestmark = [pytest.mark.workflow, pytest.mark.slow]
SEED = 8
KILLS = 12
MAX_ATTEMPTS = 40


def incomplete_paths(work: Path) -> set[str]:
    """The outputs Snakemake has marked incomplete, relative to ``work`` (its record names are the
    url-safe base64 of the path, split into '@'-prefixed parts where too long)."""
    root = work / ".snakemake" / "incomplete"
    out = set()
    for marker in root.rglob("*") if root.is_dir() else ():
        if marker.is_file() and marker.name != "migration_underway":
            encoded = "".join(part.lstrip("@") for part in marker.relative_to(root).parts)
            output = base64.urlsafe_b64decode(encoded).decode()  # relative to the working directory
            out.add(os.path.relpath(output, work) if os.path.isabs(output) else os.path.normpath(output))
    return out


TEMPORARY = re.compile(r"\.(?P<name>.+?)(?:\.[A-Za-z0-9_]{8})?\.part")  # scanflow.files' writers


def temporary_of(rel: str) -> str | None:
    """The output a writer's temporary (or a file in one) stands for, when ``rel`` is one."""
    parts = rel.split("/")
    for i, part in enumerate(parts):
        if m := TEMPORARY.fullmatch(part):
            return "/".join(parts[:i] + [m["name"]])
    return None


def taken_as_complete_but_not(work: Path, reference: Path) -> list[str]:
    """Files under results/tiny/ that Snakemake would take as complete and that are not final. A killed
    writer's temporary counts only if its output is not marked incomplete (the rerun removes it)."""
    marked = incomplete_paths(work)
    results = work / "results" / "tiny"
    bad = []
    for rel, path in files(results).items() if results.is_dir() else ():
        full = f"results/tiny/{temporary_of(rel) or rel}"
        if any(full == m or full.startswith(m.rstrip("/") + "/") for m in marked):
            continue  # Snakemake reruns its job
        final = reference / rel
        if not final.is_file() or not same_content(rel, path, final):
            bad.append(rel)
    return bad


def run_until_killed(work: Path, hit: set, nth: int, delay: float) -> dict | None:
    """Run the workflow; SIGKILL its process group ``delay`` s after the ``nth`` start of a job whose rule
    is not in ``hit``, while a job runs. The kill (its target, the jobs it cut off) or None when the
    workflow finished first."""
    subprocess.run(snakemake_command(work, "--unlock"), capture_output=True, text=True, check=True)
    proc = subprocess.Popen(snakemake_command(work), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # fmt: skip
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout] + [lines.put(None)], daemon=True).start()
    running: dict[str, str] = {}
    rule, started, kill_at, target, tail = None, 0, None, None, []
    while True:
        try:
            line = lines.get(timeout=None if kill_at is None else max(kill_at - time.monotonic(), 0.0))
        except queue.Empty:
            line = ""
        if line is None:
            break
        tail = (tail + [line])[-40:]
        if m := re.match(r"(?:local)?rule (\w+):", line):
            rule = m[1]
        elif (m := re.match(r"\s+jobid: (\d+)", line)) and rule:
            if rule != "all":
                running[m[1]] = rule
                started += rule not in hit
                if started >= nth and kill_at is None and rule not in hit:
                    kill_at, target = time.monotonic() + delay, rule
            rule = None
        elif m := re.match(r"Finished jobid: (\d+)", line):
            running.pop(m[1], None)
        if kill_at is not None and time.monotonic() >= kill_at:
            if running:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                return {"target": target, "rules": sorted(set(running.values())), "jobs": len(running)}
            kill_at = None
            nth = started + 1  # between jobs: kill inside the next new one
    proc.wait()
    assert proc.returncode == 0, "".join(tail)
    return None


def test_sigkill_at_seeded_points_then_resume_gives_the_uninterrupted_result(clean_tiny, tmp_path):
    rng = random.Random(SEED)
    work = tmp_path / "killed"
    work.mkdir()
    kills, hit, finished = [], set(), False
    for _ in range(MAX_ATTEMPTS):
        if len(kills) == KILLS:
            break
        nth, delay = rng.randint(1, 2), rng.uniform(0.05, 1.0)
        kill = run_until_killed(work, hit, nth, delay)
        if kill is None:
            finished = True
            break
        bad = taken_as_complete_but_not(work, clean_tiny)
        assert bad == [], f"kill {len(kills) + 1} (inside {kill['rules']}): not final yet taken as complete: {bad}"
        kills.append({**kill, "nth": nth, "delay_s": round(delay, 2), "incomplete": len(incomplete_paths(work))})
        hit.add(kill["target"])
    if not finished:
        assert run_until_killed(work, hit, nth=10**6, delay=0.0) is None
    for i, kill in enumerate(kills, 1):
        print(f"kill {i:2d}: start {kill['nth']} of a new stage ({kill['target']}) + {kill['delay_s']:.2f} s, "
              f"inside {', '.join(kill['rules'])} "
              f"({kill['jobs']} jobs); {kill['incomplete']} outputs marked incomplete")
    assert len(kills) >= 10, f"only {len(kills)} kills landed inside a job before the workflow finished"
    stages = {rule for kill in kills for rule in kill["rules"]}
    assert len(stages) >= 8, f"the kills hit only {sorted(stages)}"
    differ, unexplained = compare_runs(clean_tiny, work / "results" / "tiny")
    assert unexplained == [], unexplained
    assert incomplete_paths(work) == set()
