"""Running the tiny site in a scratch directory and comparing two runs' outputs (determinism, kill-resume).

Every file under results/tiny/ (logs and Snakemake's benchmark files aside) must be byte-identical,
except where a measured time is part of the content; those are named here with the reason, and
compared with the times taken out:
  JSON files      keys that hold durations or rates (``*seconds``, ``*_per_second``) are removed first
  report/index.html   the page shows run times (colouring time per scan, the run-time section): not compared
  deposit/bag-info.txt   Bagging-Date and Payload-Oxum (the byte count follows the files above)
  deposit manifests      compared line by line for every file that must be identical
  ro-crate-metadata.json the run's start and end times and the checksums of the files above
"""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
TINY = REPO / "config" / "sites" / "tiny.yaml"
TIMED_FILES = {"report/index.html", "deposit/data/report/index.html", "deposit/bag-info.txt",
               "deposit/data/ro-crate-metadata.json"}  # fmt: skip
MANIFESTS = {"deposit/manifest-sha256.txt", "deposit/manifest-sha512.txt", "deposit/tagmanifest-sha256.txt",
             "deposit/tagmanifest-sha512.txt"}  # fmt: skip
# What must be identical whatever else may carry a time: poses, the registered model, colours, calibration.
MUST_BE_IDENTICAL = ("poses/global.json", "export/tiny.laz", "export/tiny.e57", "export/tiny.ply", "colour/scan000.ply",
                     "camera/extrinsics/day1.json", "evaluate/evaluation.json", "report/floorplan.png")  # fmt: skip


def snakemake_command(work: Path, *extra: str) -> list[str]:
    return [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(work), "--configfile", str(TINY),
            "--cores", "2", *extra]  # fmt: skip


def run_tiny(work: Path) -> Path:
    """One clean, uninterrupted run of the tiny site in ``work``; its results folder."""
    work.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(snakemake_command(work), capture_output=True, text=True)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return work / "results" / "tiny"


def untimed(value):
    """``value`` without the keys that hold measured durations or rates."""
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if not (k.endswith("seconds") or k.endswith("_per_second"))}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    return value


def files(root: Path) -> dict[str, Path]:
    return {p.relative_to(root).as_posix(): p for p in sorted(root.rglob("*"))
            if p.is_file() and not p.relative_to(root).parts[0] in ("logs", "benchmarks")}  # fmt: skip


def same_content(rel: str, a: Path, b: Path) -> bool:
    """Whether the file ``rel`` is the same in both runs, measured times aside (see the module doc)."""
    if a.read_bytes() == b.read_bytes() or rel in TIMED_FILES or rel in MANIFESTS:
        return True
    if rel.endswith(".json"):
        try:
            return untimed(json.loads(a.read_text())) == untimed(json.loads(b.read_text()))
        except ValueError:
            return False
    return False


def compare_runs(first: Path, second: Path) -> tuple[list[str], list[str]]:
    """(files that differ in bytes, of those the ones not explained by a measured time); asserts the same
    file set, the manifests' agreement on every untimed file and the identity of MUST_BE_IDENTICAL."""
    a, b = files(first), files(second)
    assert sorted(a) == sorted(b), (sorted(set(a) ^ set(b)))[:20]
    differ = sorted(rel for rel in a if a[rel].read_bytes() != b[rel].read_bytes())
    unexplained = [rel for rel in differ if not same_content(rel, a[rel], b[rel])]
    timed_json = [rel for rel in differ if rel.endswith(".json") and rel not in unexplained]
    timed = {f"data/{rel[len('deposit/data/'):]}" for rel in TIMED_FILES | set(timed_json) if rel.startswith("deposit/data/")}
    timed |= {rel[len("deposit/"):] for rel in TIMED_FILES | MANIFESTS if rel.startswith("deposit/")}
    for rel in MANIFESTS:
        lines = [dict(line.split(maxsplit=1)[::-1] for line in p.read_text().splitlines()) for p in (a[rel], b[rel])]
        assert sorted(lines[0]) == sorted(lines[1])
        changed = {path for path in lines[0] if lines[0][path] != lines[1][path]}
        assert changed <= timed, sorted(changed - timed)
    for rel in MUST_BE_IDENTICAL:
        assert rel not in differ, rel
    return differ, unexplained
