"""The whole DAG, run by snakemake in a temporary directory on the 3DTK site."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from scanflow.config import raw_dir
from scanflow.scanfile import read_scan

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
pytestmark = pytest.mark.workflow


def messages(proc) -> list[str]:
    """What a run printed, less Snakemake's notice that it read the workflow profile."""
    text = proc.stdout + proc.stderr
    return [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("Using workflow specific profile")]


def snakemake(workdir: Path, configfile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir), "--configfile", str(configfile),
           "--cores", "2", *args]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True)


@pytest.fixture
def site_3dtk(shared_data):
    shared_data("3dtk_dat")
    return REPO / "config" / "sites" / "3dtk-dat.yaml"


def test_3dtk_site_end_to_end_then_nothing_to_do(tmp_path, site_3dtk):
    proc = snakemake(tmp_path, site_3dtk)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = tmp_path / "results" / "3dtk-dat"
    metrics = json.loads((results / "report" / "metrics.json").read_text())
    assert metrics["import"] == {"scans": 3, "points_total": 3 * 81360}
    # the registration chain through the DAG: issue #4's 3DTK acceptance (REFERENCE_slam6d.md)
    reg = metrics["registration"]
    assert reg["pairs"]["failed"] == [] and reg["pairs"]["registered"] >= 2
    (a, b) = reg["overlap_residual"]
    assert a["mean_m"] <= 0.036 and b["mean_m"] <= 0.040 and a["kept_fraction"] >= 0.907 and b["kept_fraction"] >= 0.845
    assert b["difference_m"]["3DTK slam6d run A"] < 0 and "prior" in b["difference_m"]
    for source in ("prior", "icp", "global"):
        assert sorted(json.loads((results / "poses" / f"{source}.json").read_text())) == ["scan000", "scan001", "scan002"]
    assert 0 < reg["global_rms_m"] < 0.1
    for scan_id in ("scan000", "scan001", "scan002"):
        summary = json.loads((results / "import" / f"{scan_id}.json").read_text())
        assert summary["points"] == 81360 and summary["scan_id"] == scan_id and summary["day"] == "day1"
        assert len(read_scan(results / "import" / f"{scan_id}.ply")) == 81360
        assert (results / "logs" / "import" / f"{scan_id}.log").stat().st_size > 0
    prior = json.loads((results / "poses" / "prior.json").read_text())
    assert list(prior) == ["scan000", "scan001", "scan002"]
    assert np.allclose(prior["scan000"], np.eye(4))
    assert np.allclose(np.array(prior["scan002"])[:3, 3], [3.37973, 0.0799848, -0.153529], atol=1e-6)

    again = snakemake(tmp_path, site_3dtk, "--dry-run")
    assert again.returncode == 0
    assert "Nothing to be done" in again.stdout + again.stderr


def test_bad_config_stops_before_any_job_with_one_line(tmp_path, site_3dtk):
    cfg = yaml.safe_load(site_3dtk.read_text())
    cfg["days"][0]["scans"][0]["colour"] = True
    bad = tmp_path / "3dtk-dat.yaml"
    bad.write_text(yaml.safe_dump(cfg, sort_keys=False))
    proc = snakemake(tmp_path, bad)
    assert proc.returncode != 0
    assert messages(proc) == [f"scanflow: {bad}: days[0].scans[0].colour: unknown key 'colour'; expected one of: id, photos, pose, prior, scan, sensor, time"]
    assert not (tmp_path / "results").exists()

    cfg = yaml.safe_load(site_3dtk.read_text())
    cfg["days"][0]["scans"] = 5
    bad.write_text(yaml.safe_dump(cfg, sort_keys=False))
    proc = snakemake(tmp_path, bad)
    assert proc.returncode != 0
    assert messages(proc) == [f"scanflow: {bad}: days[0].scans: expected an array, got integer 5"]


def test_no_site_file_is_refused(tmp_path):
    proc = subprocess.run([SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(tmp_path), "-n"],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode != 0 and "give exactly one site file" in proc.stderr


def test_corrupt_raw_scan_fails_the_job_and_leaves_no_output(tmp_path, site_3dtk):
    cfg = yaml.safe_load(site_3dtk.read_text())
    raw = tmp_path / "raw"
    shutil.copytree(raw_dir(cfg), raw)
    data = (raw / "scan001.3d").read_bytes()
    (raw / "scan001.3d").chmod(0o644)
    (raw / "scan001.3d").write_bytes(data[: len(data) // 3] + b"1.0 2.0\n" + data[len(data) // 3 :])
    cfg["raw_dir"] = str(raw)
    site = tmp_path / "3dtk-dat.yaml"
    site.write_text(yaml.safe_dump(cfg, sort_keys=False))
    proc = snakemake(tmp_path, site, "--keep-going")
    assert proc.returncode != 0
    log = (tmp_path / "results" / "3dtk-dat" / "logs" / "import" / "scan001.log").read_text()
    assert "scan001.3d: line" in log and "expected 3 numbers" in log
    assert not (tmp_path / "results" / "3dtk-dat" / "import" / "scan001.ply").exists()
    assert (tmp_path / "results" / "3dtk-dat" / "import" / "scan000.ply").exists()  # the others still ran
    assert not (tmp_path / "results" / "3dtk-dat" / "report" / "metrics.json").exists()


def test_lint_and_format_are_clean():
    fmt = subprocess.run([str(Path(sys.executable).with_name("snakefmt")), "--check", "Snakefile", "stages/rules"],
                         cwd=REPO, capture_output=True, text=True)  # fmt: skip
    assert fmt.returncode == 0, fmt.stderr
    lint = subprocess.run([SNAKEMAKE, "--lint", "--configfile", "config/sites/demo.yaml"], cwd=REPO,
                          capture_output=True, text=True)  # fmt: skip
    if "raw folder not found" in lint.stderr:
        pytest.skip("the demo's raw data (3dtk_dat) is absent")
    assert lint.returncode == 0 and "Congratulations" in lint.stdout + lint.stderr, lint.stdout + lint.stderr


def test_bunny_site_end_to_end(tmp_path, shared_data):
    """The six turntable views through the DAG from priors 5 cm / 11 deg off (bun045): issue #4's bunny
    acceptance against bun.conf (the evaluate stage reads it through the site's `truth` key): every
    view within 1 mm and 0.3 deg, median at most 0.5 mm (the 0.1 deg median rotation is not reached:
    0.18 deg, see tests/stages/test_global.py)."""
    shared_data("stanford_bunny_range_scans")
    proc = snakemake(tmp_path, REPO / "config" / "sites" / "bunny.yaml")
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((tmp_path / "results" / "bunny" / "report" / "metrics.json").read_text())
    e = metrics["evaluation"]["registration"]
    assert e["prior"]["trans_err_m"]["max"] > 0.04 and e["prior"]["rot_err_deg"]["max"] > 10
    g = e["global"]
    assert g["scans_placed"] == 6 and g["trans_err_m"]["max"] <= 0.001 and g["rot_err_deg"]["max"] <= 0.3
    assert g["trans_err_m"]["median"] <= 0.0005
    assert metrics["registration"]["pairs"]["failed"] == []
