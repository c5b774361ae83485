"""The tiny site run twice, plainly and with `--sdm apptainer` in the stage image: every job of the second
run ran inside the image, and both runs wrote the same files (docs/containers.md says which files carry
times and are left out of the comparison).

Needs apptainer and results/images/scanflow-stage.sif, both made by `.ci/container`; skips without them
(fails in CI, where the CI variable is set). About 4 minutes on two cores.
"""

import base64
import difflib
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
SIF = REPO / "results" / "images" / "scanflow-stage.sif"
TOOLS_APPTAINER = Path(os.environ.get("SCANFLOW_TOOLS", "/opt/scanflow-tools")) / "apptainer" / "bin" / "apptainer"
pytestmark = [pytest.mark.workflow, pytest.mark.slow]

# Left out of the comparison: what records when and how a run ran, not what it computed.
SKIPPED_FOLDERS = ("logs/", "benchmarks/")
TIME_BEARING = {
    # the report's run-time section (from benchmarks/), job start/end times, each job's container image
    # and the deposit job's Python version (ro-crate); their numbers are in metrics.json, compared below
    "report/index.html", "deposit/data/report/index.html", "deposit/data/ro-crate-metadata.json",
}  # fmt: skip
TIME_KEY = re.compile(r"seconds|per_second")  # durations inside JSON outputs
# Tolerance (docs/containers.md): ICP runs on 2 threads (OpenMP reductions in open3d), so its poses
# differ in the last bits from run to run, plain or not; everything downstream inherits that.
ABS, REL = 1e-9, 1e-9  # floats: |a - b| <= ABS + REL * |b| (metres, radians, pixels, ...)
FEW = 1e-3  # at most this fraction of points (colours) or pixels (figures) may differ, by one step
def apptainer() -> Path | None:
    found = shutil.which("apptainer")
    if found:
        return Path(found)
    return TOOLS_APPTAINER if TOOLS_APPTAINER.is_file() else None


@pytest.fixture(scope="module")
def stage_image():
    binary = apptainer()
    missing = [what for what, ok in (("apptainer", binary), (str(SIF), SIF.is_file())) if not ok]
    if missing:
        message = f"{' and '.join(missing)} not found: run .ci/container (as root) to build them"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return binary, SIF


def run(workdir: Path, *args: str, env: dict | None = None) -> tuple[subprocess.CompletedProcess, float]:
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir),
           "--configfile", str(REPO / "config" / "sites" / "tiny.yaml"), "--cores", "2", *args]  # fmt: skip
    start = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
    return proc, time.monotonic() - start


def checksums(results: Path) -> dict[str, str]:
    """sha256 of every file the run computed, by path relative to results/tiny/."""
    sums = {}
    for path in sorted(results.rglob("*")):
        rel = path.relative_to(results).as_posix()
        if path.is_dir() or rel.startswith(SKIPPED_FOLDERS) or path.name == ".snakemake_timestamp":
            continue
        sums[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return sums


def close(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and bool(np.allclose(a, b, atol=ABS, rtol=REL, equal_nan=True))


def few_steps(a, b, step: float) -> bool:
    """Integer samples (colours): equal but for at most FEW of them, by at most one step."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return False
    ne = a != b
    return ne.mean() <= FEW and bool((np.abs(a - b)[ne] <= step).all())


def json_problems(a, b, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{where}: keys {sorted(set(a) ^ set(b))}"]
        out = []
        for k in a:
            if TIME_KEY.search(k):
                continue
            if k.endswith("_b64") and isinstance(a[k], str):
                if not few_steps(np.frombuffer(base64.b64decode(a[k]), np.uint8),
                                 np.frombuffer(base64.b64decode(b[k]), np.uint8), 1):  # fmt: skip
                    out.append(f"{where}.{k}: more than a few bytes differ")
                continue
            out += json_problems(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} != {len(b)} items"]
        return [p for i, (x, y) in enumerate(zip(a, b)) for p in json_problems(x, y, f"{where}[{i}]")]
    if isinstance(a, float) or isinstance(b, float):
        ok = isinstance(a, (int, float)) and isinstance(b, (int, float)) and close(a, b)
        return [] if ok else [f"{where}: {a!r} != {b!r}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def text_problems(a: str, b: str) -> list[str]:
    """Text with numbers: the same words, the numbers within the tolerance."""
    if NUMBER.sub("#", a) != NUMBER.sub("#", b):
        return ["text differs beyond its numbers"]
    return [] if close(np.array(NUMBER.findall(a), float), np.array(NUMBER.findall(b), float)) else ["numbers differ"]


def compare(rel: str, a: Path, b: Path, same: set[str]) -> list[str]:
    """Why the file ``rel`` of the two runs is not the same within the tolerance ([] where it is)."""
    suffix = a.suffix
    if suffix == ".json":
        return json_problems(json.loads(a.read_text()), json.loads(b.read_text()))
    if suffix == ".npz":  # the zip's compressed bytes depend on the zlib build; the arrays must agree
        x, y = np.load(a), np.load(b)
        if sorted(x.files) != sorted(y.files):
            return ["arrays differ"]
        return [k for k in x.files
                if not (close(x[k], y[k]) if x[k].dtype.kind == "f" else np.array_equal(x[k], y[k]))]  # fmt: skip
    if suffix == ".ply":
        import plyfile

        x, y = plyfile.PlyData.read(str(a)), plyfile.PlyData.read(str(b))
        shapes = [[(e.name, e.count, e.data.dtype) for e in ply.elements] for ply in (x, y)]
        if shapes[0] != shapes[1]:
            return ["elements differ"]
        if x.comments != y.comments or x.obj_info != y.obj_info:
            return ["header differs"]
        def agree(u, v):
            return close(u, v) if u.dtype.kind == "f" else few_steps(u, v, 1)

        return [f"{ex.name}.{n}" for ex, ey in zip(x.elements, y.elements) for n in ex.data.dtype.names
                if not agree(ex.data[n], ey.data[n])]  # fmt: skip
    if suffix == ".laz":
        import laspy

        x, y = laspy.read(a), laspy.read(b)
        if list(x.point_format.dimension_names) != list(y.point_format.dimension_names):
            return ["point format differs"]
        same_frame = close(x.header.scales, y.header.scales) and close(x.header.offsets, y.header.offsets)
        out = [] if same_frame else ["header"]
        for d in x.point_format.dimension_names:
            step = 1 if d in ("X", "Y", "Z") else 257 if d in ("red", "green", "blue") else 0
            if not few_steps(np.asarray(x[d]), np.asarray(y[d]), step) if step else not np.array_equal(x[d], y[d]):
                out.append(d)
        return out
    if suffix == ".e57":  # GUIDs are derived from the exact poses: compare points and poses
        import pye57

        x, y = pye57.E57(str(a)), pye57.E57(str(b))
        if x.scan_count != y.scan_count:
            return ["scan count"]
        out = []
        for i in range(x.scan_count):
            hx, hy = x.get_header(i), y.get_header(i)
            if not (close(hx.rotation, hy.rotation) and close(hx.translation, hy.translation)):
                out.append(f"scan {i} pose")
            u, v = (e.read_scan_raw(i, ignore_unsupported_fields=True) for e in (x, y))
            out += [f"scan {i} {k}" for k in u
                    if not (close(u[k], v[k]) if u[k].dtype.kind == "f" else few_steps(u[k], v[k], 1))]  # fmt: skip
        return out
    if suffix == ".png":
        from PIL import Image

        u, v = np.asarray(Image.open(a)), np.asarray(Image.open(b))
        if u.shape != v.shape:
            return ["image size"]
        return [] if (u != v).reshape(len(u), u.shape[1], -1).any(-1).mean() <= FEW else ["pixels"]
    if suffix == ".js":  # the viewer's points: JSON after `window.SCANFLOW_POINTS = `
        ja, jb = (json.loads(p.read_text().split(" = ", 1)[1].rstrip().rstrip(";")) for p in (a, b))
        return json_problems(ja, jb)
    if suffix == ".svg":  # a rendering of the points: a point near a cell edge may move to the next cell
        la, lb = a.read_text().splitlines(), b.read_text().splitlines()
        return [] if difflib.SequenceMatcher(None, la, lb, autojunk=False).ratio() >= 0.99 else ["drawing"]
    if a.name.startswith(("manifest-", "tagmanifest-")):  # the bag's checksums: equal for equal files
        ma, mb = (dict(reversed(ln.split(None, 1)) for ln in p.read_text().splitlines()) for p in (a, b))
        if sorted(ma) != sorted(mb):
            return ["files listed differ"]
        base = rel.rsplit("/", 1)[0] + "/"
        return [f for f in ma if base + f in same and ma[f] != mb[f]]
    if a.name == "bag-info.txt":  # today's date, and the payload's size in bytes (its number of files is kept)
        fa, fb = ({k: v for k, v in (ln.split(": ", 1) for ln in p.read_text().splitlines()) if k != "Bagging-Date"}
                  for p in (a, b))  # fmt: skip
        fa["Payload-Oxum"], fb["Payload-Oxum"] = fa["Payload-Oxum"].split(".")[1], fb["Payload-Oxum"].split(".")[1]
        return [k for k in fa if fa[k] != fb.get(k)] + [k for k in fb if k not in fa]
    if suffix == ".txt":
        return text_problems(a.read_text(), b.read_text())
    return ["bytes differ"]


def job_records(workdir: Path) -> dict[str, dict]:
    """Snakemake's record of each output file (.snakemake/metadata), by output path."""
    records = {}
    for f in (workdir / ".snakemake" / "metadata").iterdir():
        name = base64.urlsafe_b64decode(f.name + "=" * (-len(f.name) % 4)).decode()
        records[name] = json.loads(f.read_text())
    return records


def started_jobs(proc) -> list[str]:
    """The rule of each job Snakemake started (`rule x:` / `localrule x:` headers), less the target."""
    heads = [ln.split()[-1].rstrip(":") for ln in (proc.stdout + proc.stderr).splitlines()
             if ln.startswith(("rule ", "localrule ")) and ln.rstrip().endswith(":")]  # fmt: skip
    return [h for h in heads if h != "all"]


def test_tiny_site_in_the_stage_image_gives_the_same_outputs(tmp_path, stage_image, tiny_reference):
    binary, sif = stage_image
    # the plain run is the session's run of tiny (tests/conftest.py), made with the same command
    plain_dir, plain_log, plain_s = tiny_reference.work, tiny_reference.log, tiny_reference.seconds
    image_dir = tmp_path / "apptainer"

    env = dict(os.environ, APPTAINER_DROP_CAPS="CAP_SYS_RESOURCE",
               PATH=f"{binary.parent}{os.pathsep}{os.environ['PATH']}")  # fmt: skip
    # apptainer binds the working directory (Snakemake passes it as --home); the repo, whose stage
    # scripts and package the jobs run, is bound and put on the path explicitly (docs/containers.md).
    image, image_s = run(image_dir, "--sdm", "apptainer", "--config", f"container_image={sif}",
                         "--apptainer-args", f"--bind {REPO} --env PYTHONPATH={REPO}", env=env)  # fmt: skip
    assert image.returncode == 0, image.stderr[-5000:]
    print(f"tiny site: plain {plain_s:.0f} s, apptainer {image_s:.0f} s")

    # every job ran inside the image: Snakemake wrapped each one in `apptainer exec <sif>` ...
    jobs = started_jobs(image)
    output = (image.stdout + image.stderr).splitlines()
    activated = [ln for ln in output if ln.startswith("Activating singularity image")]
    assert len(jobs) >= 30 and len(activated) == len(jobs), (len(jobs), len(activated))
    assert set(activated) == {f"Activating singularity image {sif}"}
    assert "Activating singularity" not in plain_log
    # ... and recorded the image as each output's software stack
    records = job_records(image_dir)
    assert records and {r.get("container_img_url") for r in records.values()} == {str(sif)}

    plain_results, image_results = plain_dir / "results" / "tiny", image_dir / "results" / "tiny"
    plain_sums, image_sums = checksums(plain_results), checksums(image_results)
    assert len(plain_sums) > 100 and sorted(plain_sums) == sorted(image_sums)
    same = {rel for rel in plain_sums if plain_sums[rel] == image_sums[rel]}
    differ = sorted(set(plain_sums) - same - TIME_BEARING)
    print(f"{len(same)} of {len(plain_sums)} files identical; within the tolerance: {differ}")
    problems = {rel: compare(rel, plain_results / rel, image_results / rel, same) for rel in differ}
    assert {rel: p for rel, p in problems.items() if p} == {}
