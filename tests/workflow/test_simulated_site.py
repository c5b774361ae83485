"""The tiny simulated site through snakemake: generated on first use, imported through the real drivers,
registered and evaluated (the session's run of tiny, tests/conftest.py)."""

import json
import subprocess

import pytest

pytestmark = [pytest.mark.workflow, pytest.mark.slow]


def test_tiny_is_generated_and_everything_imported(tiny_reference):
    results = tiny_reference.results
    scenario = json.loads((results / "truth" / "scenario.json").read_text())
    scans = [s for day in scenario["days"].values() for s in day]
    captures = [c for day in scenario["calibration"].values() for c in day]
    for scan_id in scans:
        summary = json.loads((results / "import" / f"{scan_id}.json").read_text())
        assert summary["points"] > 100_000 and summary["grid"] == [201, 720]
        assert summary["fields"] == ["x", "y", "z", "reflectance", "row", "column"]
        photos = json.loads((results / "import" / "photos" / f"{scan_id}.json").read_text())
        assert photos["count"] == 6 and all(p["width"] == 480 and p["focal_mm"] == 18 for p in photos["photos"])
    for capture in captures:
        assert json.loads((results / "import" / "calibration" / f"{capture}.json").read_text())["points"] > 50_000
        assert json.loads((results / "import" / "photos" / f"{capture}.json").read_text())["count"] == 1
    for day in scenario["days"]:
        logs = json.loads((results / "import" / "logs" / f"{day}.json").read_text())["logs"]
        assert sorted(logs) == ["head_angles", "imu", "stops", "wheels"]
        assert sorted(logs["stops"]["scans"]) == sorted(scenario["days"][day])
        assert (results / "import" / "logs" / day / "wheels.csv").is_file()
    metrics = json.loads((results / "report" / "metrics.json").read_text())["import"]
    assert metrics["scans"] == len(scans) and metrics["calibration_captures"] == len(captures)
    assert metrics["photos"] == 6 * len(scans) + len(captures) and metrics["logs"] == 4
    # The registration chain ran from the raw logs and scans alone and lands on the truth.
    all_metrics = json.loads((results / "report" / "metrics.json").read_text())
    reg = all_metrics["registration"]
    assert reg["pairs"]["failed"] == [] and reg["pairs"]["registered"] >= 1 and reg["global_rms_m"] < 0.05
    assert reg["fbr_inliers"]["min"] >= 12
    errors = all_metrics["evaluation"]["registration"]
    assert set(errors) >= {"prior", "odometry", "odometry_wheels", "fbr", "icp", "global"}
    assert errors["fbr"]["trans_err_m"]["max"] < 0.05 and errors["fbr"]["rot_err_deg"]["max"] < 0.5
    # tiny's scanner steps 0.5 deg (the demo's 0.25): point pairs are sparse, a few hundredths of a degree
    assert errors["global"]["trans_err_m"]["max"] < 0.01 and errors["global"]["rot_err_deg"]["max"] < 0.15
    for source in ("odometry", "fbr", "icp", "global"):
        poses = json.loads((results / "poses" / f"{source}.json").read_text())
        assert sorted(poses) == sorted(scans), source
    assert (results / "evaluate" / "topview.png").stat().st_size > 10_000
    assert (results / "panoramas" / scans[0] / "mercator_reflectance.png").is_file()
    # Only what the robot brings home is in raw/: no ground truth there.
    assert not any("truth" in str(p) for p in (results / "raw").rglob("*"))

    again = subprocess.run(tiny_reference.command("--dry-run"), capture_output=True, text=True)
    assert "Nothing to be done" in again.stdout + again.stderr
