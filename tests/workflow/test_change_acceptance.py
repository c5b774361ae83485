"""Issue #20's acceptance: demo-later registered onto demo and compared with it, end to end.

The slow test runs the later campaign in a temporary folder beside the demo's results (`make demo` first:
CI runs it before the tests); the earlier campaign's results are read there, never recomputed. The
bad-input tests stop before any job.
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
LATER = REPO / "config" / "sites" / "demo-later.yaml"
pytestmark = pytest.mark.workflow


def snakemake(workdir: Path, configfile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir), "--configfile", str(configfile),
           "--cores", "2", *args]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True)


def check_acceptance(evaluation: dict, change: dict) -> None:
    c = evaluation["change"]
    assert c["epoch_trans_err_m"] <= 0.001 and c["epoch_rot_err_deg"] <= 0.01, c
    assert c["changed_detected_fraction"] >= 0.95, c
    assert c["stable_flagged_fraction"] <= 0.01, c
    assert abs(abs(c["patch_median_m"]) - 0.008) <= 0.0015 and c["patch_median_m"] < 0, c
    assert all(v["detected_fraction"] >= 0.9 for v in c["per_change"].values()), c["per_change"]
    assert change["earlier"] == "demo" and change["core_points"] > 100000
    assert change["lod_m"]["median"] < 0.004  # the 8 mm loss is twice the level of detection


def test_demo_later_from_a_finished_run():
    """The acceptance on results/demo-later where it has been run (`make run SITE=demo-later`)."""
    results = REPO / "results" / "demo-later"
    path = results / "evaluate" / "evaluation.json"
    if not path.is_file() or not (results / "change" / "change.json").is_file():
        pytest.skip(f"demo-later has not been run: `make run SITE=demo-later` first ({path} missing)")
    evaluation = json.loads(path.read_text())
    if "change" not in evaluation:
        pytest.skip(f"{path} predates the change stage: rerun `make run SITE=demo-later`")
    check_acceptance(evaluation, json.loads((results / "change" / "change.json").read_text()))


@pytest.fixture
def beside_demo(tmp_path):
    """A working folder whose results/demo holds the demo's results (linked; its poses copied, so that
    the test can touch them)."""
    demo = REPO / "results" / "demo"
    if not (demo / "poses" / "global.json").is_file():
        pytest.skip(f"the demo has not been run: `make demo` first ({demo}/poses/global.json missing)")
    earlier = tmp_path / "results" / "demo"
    earlier.mkdir(parents=True)
    for sub in ("import", "panoramas", "truth"):
        (earlier / sub).symlink_to(demo / sub)
    shutil.copytree(demo / "poses", earlier / "poses")
    return tmp_path


@pytest.mark.slow
def test_demo_later_end_to_end_and_reruns_only_when_an_epoch_changes(beside_demo):
    work = beside_demo
    target = "results/demo-later/report/index.html"
    proc = snakemake(work, LATER, target)
    assert proc.returncode == 0, proc.stderr[-4000:]
    results = work / "results" / "demo-later"
    check_acceptance(json.loads((results / "evaluate" / "evaluation.json").read_text()),
                     json.loads((results / "change" / "change.json").read_text()))  # fmt: skip
    metrics = json.loads((results / "report" / "metrics.json").read_text())
    assert metrics["change"]["earlier"] == "demo" and 0 < metrics["change"]["significant_fraction"] < 0.1
    assert metrics["change"]["epoch_registration_rms_m"] < 0.005
    page = (results / "report" / "index.html").read_text()
    assert 'id="change"' in page and "Change since the earlier campaign" in page

    again = snakemake(work, LATER, target, "--dry-run")
    assert again.returncode == 0 and "Nothing to be done" in again.stdout + again.stderr
    # The earlier campaign's poses change (rerun there, say): the epoch and the change stages rerun, no stage
    # of this campaign's own. (A touch alone reruns nothing: the profile has Snakemake compare checksums.)
    poses_file = work / "results" / "demo" / "poses" / "global.json"
    poses = json.loads(poses_file.read_text())
    poses[list(poses)[-1]][0][3] += 1e-4
    poses_file.write_text(json.dumps(poses))
    dry = snakemake(work, LATER, target, "--dry-run", "--quiet", "rules")
    text = dry.stdout + dry.stderr
    assert dry.returncode == 0, text
    assert "epoch" in text and "change" in text, text
    for own in ("fbr", "icp", "global_registration", "import_scan", "colour"):
        assert f"\n{own} " not in text and f" {own}\n" not in text, text


def _later_naming(tmp_path: Path, earlier: str) -> Path:
    cfg = yaml.safe_load(LATER.read_text())
    cfg["earlier"] = earlier
    path = tmp_path / "demo-later.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def test_an_earlier_campaign_that_does_not_exist_stops_the_run_in_one_line(tmp_path):
    cfg = _later_naming(tmp_path, "nowhere")
    proc = snakemake(tmp_path, cfg, "--dry-run")
    assert proc.returncode != 0
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.startswith("scanflow:")]
    assert lines == [f"scanflow: {cfg}: earlier: the earlier campaign 'nowhere' does not exist "
                     f"(no {REPO}/config/sites/nowhere.yaml, no results/nowhere/)"], proc.stderr  # fmt: skip
    assert not (tmp_path / "results").exists()


def test_an_earlier_campaign_without_global_poses_stops_the_run_in_one_line(tmp_path):
    cfg = _later_naming(tmp_path, "garden-house")  # a site file exists; its results do not (here)
    proc = snakemake(tmp_path, cfg, "--dry-run")
    assert proc.returncode != 0
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.startswith("scanflow:")]
    assert lines == [f"scanflow: {cfg}: earlier: the earlier campaign 'garden-house' has no global poses "
                     "(results/garden-house/poses/global.json is missing): run it first (make run SITE=garden-house)"]  # fmt: skip
    assert not (tmp_path / "results").exists()


def test_an_earlier_campaign_without_panoramas_for_the_coarse_step_is_named(tmp_path):
    cfg = _later_naming(tmp_path, "villa-2026")
    poses = tmp_path / "results" / "villa-2026" / "poses"
    poses.mkdir(parents=True)
    (poses / "global.json").write_text('{"scan000": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}')
    proc = snakemake(tmp_path, cfg, "--dry-run")
    assert proc.returncode != 0
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.startswith("scanflow:")]
    assert lines == [f"scanflow: {cfg}: stages.epoch.coarse: fbr needs the earlier campaign's panoramas, and "
                     "results/villa-2026/panoramas/scan000 is missing (its FBR did not run); set coarse: identity "
                     "where both campaigns share a site frame"]  # fmt: skip
    assert not (tmp_path / "results" / "demo-later").exists()
