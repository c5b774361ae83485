"""The whole simulated campaign (tiny preset): deterministic bytes, the declared files, consistent truth."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from drivers import head_angles, read_scan_file, scan_stops
from scanflow.simulated_layout import raw_files, truth_files
from simulator.simulate import simulate_campaign
from scanflow import se3
from scanflow.config import load_site

REPO = Path(__file__).resolve().parents[2]


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    config = load_site(REPO / "config" / "sites" / "tiny.yaml")
    out = tmp_path_factory.mktemp("tiny")
    simulate_campaign(config["simulation"], out / "a" / "raw", out / "a" / "truth", workers=2)
    return config, out


def test_same_seed_gives_byte_identical_files_whatever_the_workers(tiny):
    config, out = tiny
    simulate_campaign(config["simulation"], out / "b" / "raw", out / "b" / "truth", workers=1)
    a, b = digest(out / "a"), digest(out / "b")
    assert a == b and len(a) > 20


def test_another_seed_changes_the_data(tiny, tmp_path):
    config, out = tiny
    sim = json.loads(json.dumps(config["simulation"]))
    sim["seed"] += 1
    sim["calibration"]["captures_per_day"] = 0
    simulate_campaign(sim, tmp_path / "raw", tmp_path / "truth")
    a = (out / "a" / "raw" / "scans" / "scan000.e57").read_bytes()
    assert a != (tmp_path / "raw" / "scans" / "scan000.e57").read_bytes()


def test_writes_exactly_the_declared_files(tiny):
    config, out = tiny
    raw = {str(p.relative_to(out / "a" / "raw")) for p in (out / "a" / "raw").rglob("*") if p.is_file()}
    assert raw == set(raw_files(config["days"], config["camera"]))
    truth = {str(p.relative_to(out / "a" / "truth")) for p in (out / "a" / "truth").rglob("*") if p.is_file()}
    assert truth == set(truth_files(config["days"], tracking=False))


def test_truth_is_consistent_with_the_raw_data(tiny):
    config, out = tiny
    raw, truth = out / "a" / "raw", out / "a" / "truth"
    scenario = json.loads((truth / "scenario.json").read_text())
    assert scenario["days"] == {"day1": ["scan000", "scan001"]}
    assert scenario["calibration"] == {"day1": ["day1-cal0", "day1-cal1"]}
    assert scenario["thinnest_wall_m"] == pytest.approx(0.3)
    poses = json.loads((truth / "poses.json").read_text())
    assert set(poses) == {"scan000", "scan001"}
    for scan_id, at in (("scan000", [1.8, 2.0, 0]), ("scan001", [4.2, 2.3, 30])):
        T = np.array(poses[scan_id])
        assert np.allclose(T[:2, 3], at[:2], atol=1e-6) and np.isclose(T[2, 3], 1.1)  # mount height
        yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
        assert abs(yaw - at[2]) < 1e-6
    cameras = json.loads((truth / "cameras.json").read_text())
    assert se3.is_rigid(np.array(cameras["day1"]["T_scan_camera"]), tol=1e-6)
    assert cameras["day1"]["intrinsics"]["width"] == 480
    # Every photo has a head angle; every scan a stop.
    angles = head_angles.read(raw / "logs" / "day1" / "head_angles.csv")
    assert sorted(angles) == ["day1-cal0", "day1-cal1", "scan000", "scan001"]
    assert [len(angles[s]) for s in ("scan000", "scan001")] == [6, 6]
    stops = scan_stops.read(raw / "logs" / "day1" / "scans.csv")
    assert list(stops) == ["scan000", "scan001"]
    # The colour truth is per point of the E57, in its order, with one visibility bit per photo.
    colour = np.load(truth / "colour" / "scan000.npz")
    scan = read_scan_file(raw / "scans" / "scan000.e57", "e57")
    assert colour["rgb"].shape == (len(scan), 3) and int(colour["photos"]) == 6
    visible = np.unpackbits(colour["visible"], axis=1)[:, :6].astype(bool)
    seen = visible.any(axis=1).mean()
    # One row of photos (vertical field of view 44 degrees of the scanner's 100) misses the floor near
    # the scanner and the ceiling; occluded points are not seen either.
    assert 0.35 < seen < 0.8
    # The board's inner corners all project into the calibration photo.
    calibration = json.loads((truth / "calibration.json").read_text())["day1"]
    for capture in calibration.values():
        assert capture["corners_in_photo"] == 9 * 6
