"""The epoch registration (scanflow.epoch): a later campaign onto an earlier one, robust to what changed."""

import sys
from pathlib import Path

import numpy as np
import pytest

from scanflow import epoch, se3
from scanflow.errors import ScanflowError

sys.path.insert(0, str(Path(__file__).parent))
from _rooms import ROOM, box_faces, pose, sample, scan_of  # noqa: E402

PARAMS = {
    "coarse": "identity", "coarse_later_scans": 1, "voxel_m": 0.03, "normal_radius_m": 0.09, "min_overlap": 0.3,
    "jackknife": True, "jackknife_iterations": 15,
    "icp": [{"max_correspondence_m": 0.2, "tukey_m": 0.1, "iterations": 30},
            {"max_correspondence_m": 0.05, "tukey_m": 0.03, "iterations": 30},
            {"max_correspondence_m": 0.02, "tukey_m": 0.008, "iterations": 40}],
}  # fmt: skip
# The later campaign's site frame in the earlier's: a few centimetres and a degree (identity start).
T_TRUE = se3.from_axis_angle([0.1, 0.2, 1.0], np.radians(1.0), (0.04, -0.03, 0.01))


def wall_pushed(points, normals):
    """The later epoch's change: the east wall's southern half 15 mm into the room (a quarter of a wall):
    within the last ICP stage's reach (2 cm), beyond its Tukey scale (8 mm)."""
    on = (np.abs(points[:, 0] - ROOM[0]) < 0.01) & (points[:, 1] < ROOM[1] / 2)
    return np.where(on, 0.015, 0.0)


def campaigns(rng):
    faces = box_faces((0, 0, 0), ROOM, inward=True)
    e_pts, e_n = sample(faces, 0.02, rng, 0.001)
    l_pts, l_n = sample(faces, 0.02, rng, 0.001, displace=wall_pushed)
    e_poses = {"s0": pose(1.5, 2.0, 0), "s1": pose(4.5, 2.0, 90)}
    l_site = {"s0": pose(2.0, 1.5, 30), "s1": pose(3.0, 2.5, -60), "s2": pose(4.0, 1.2, 180)}  # in the earlier frame
    earlier = epoch.Campaign("before", {s: scan_of(e_pts, e_n, T, rng, keep=0.5) for s, T in e_poses.items()}, e_poses)
    # later poses are in the later site frame: T_later_scan = inv(T_TRUE) T_earlier_scan
    l_poses = {s: se3.inverse(T_TRUE) @ T for s, T in l_site.items()}
    later = epoch.Campaign("after", {s: scan_of(l_pts, l_n, l_site[s], rng, keep=0.5) for s in l_site}, l_poses)
    return earlier, later


@pytest.fixture(scope="module")
def registered():
    earlier, later = campaigns(np.random.default_rng(7))
    report, arrays = epoch.register(earlier, later, PARAMS, None)
    return report, arrays


def test_robust_registration_recovers_the_transform_and_ignores_the_change(registered):
    report, arrays = registered
    t, r = epoch.transform_difference(se3.from_rows(report["T_earlier_site"]), T_TRUE)
    t_plain, _ = epoch.transform_difference(se3.from_rows(report["without_robust_weights"]["T_earlier_site"]), T_TRUE)
    assert t < 3e-4 and r < 0.01, (t, r)
    # Without the kernel the pushed wall pulls the model towards it: measurably worse.
    assert t_plain > 2 * t and t_plain > 5e-4, (t_plain, t)
    # The pushed quarter wall is what was given no weight.
    pushed = (np.abs(arrays["xyz"][:, 0] - (ROOM[0] - 0.015)) < 0.005) & (arrays["xyz"][:, 1] < ROOM[1] / 2 - 0.05)
    assert np.mean(arrays["weight"][pushed] == 0) > 0.95
    assert 0.9 < report["stable_fraction"] < 0.99
    assert report["coarse"] == {"source": "identity"}


def test_covariances_match_the_error_where_points_are_independent(registered):
    """Synthetic noise is independent, so here the formal covariance is right, and the jackknife agrees
    with it and with the true error within a few times (on real scans the formal one is far too small)."""
    report, _ = registered
    jack, formal = np.array(report["covariance"]), np.array(report["formal_covariance"])
    for C in (jack, formal):
        assert C.shape == (6, 6) and np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > -1e-15)
    assert report["covariance_source"].startswith("jackknife")
    t, _ = epoch.transform_difference(se3.from_rows(report["T_earlier_site"]), T_TRUE)
    for C in (jack, formal):
        sd = np.sqrt(np.trace(C[3:, 3:]))
        assert t / 5 < sd < 5 * t, (sd, t)
    assert report["residual_m"]["weighted_sigma"] == pytest.approx(0.0014, rel=0.4)  # 1 mm noise, both sides


def test_no_overlap_is_an_error_naming_the_earlier_campaign():
    earlier, later = campaigns(np.random.default_rng(8))
    far = {s: se3.from_axis_angle([0, 0, 1], 0.0, (50.0, 0, 0)) @ T for s, T in later.poses.items()}
    with pytest.raises(ScanflowError, match="shares no overlap with the earlier campaign 'before'"):
        epoch.register(earlier, epoch.Campaign("after", later.clouds, far), PARAMS, None)


def test_an_earlier_campaign_that_does_not_exist_or_has_no_poses_is_named(tmp_path):
    with pytest.raises(ScanflowError, match="the earlier campaign 'nowhere' does not exist"):
        epoch.earlier_scan_ids(str(tmp_path / "results"), "nowhere", str(tmp_path / "sites"))
    (tmp_path / "results" / "half").mkdir(parents=True)
    with pytest.raises(ScanflowError, match="'half' has no global poses .* run it first"):
        epoch.earlier_scan_ids(str(tmp_path / "results"), "half", str(tmp_path / "sites"))
    (tmp_path / "results" / "half" / "poses").mkdir()
    (tmp_path / "results" / "half" / "poses" / "global.json").write_text("{}")
    with pytest.raises(ScanflowError, match="has no global poses"):
        epoch.earlier_scan_ids(str(tmp_path / "results"), "half", str(tmp_path / "sites"))
    (tmp_path / "results" / "half" / "poses" / "global.json").write_text('{"a": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}')
    assert epoch.earlier_scan_ids(str(tmp_path / "results"), "half", str(tmp_path / "sites")) == ["a"]


def test_the_stage_fails_in_one_line_and_writes_nothing_when_the_campaigns_do_not_overlap(tmp_path):
    """stages/epoch.py from the command line: a later campaign 50 m away from the earlier one."""
    import json
    import subprocess

    from scanflow.scan import Scan
    from scanflow.scanfile import write_scan

    earlier, later = campaigns(np.random.default_rng(9))
    files = {}
    for tag, c, shift in (("before", earlier, 0.0), ("after", later, 50.0)):
        poses = {s: (se3.from_axis_angle([0, 0, 1], 0.0, (shift, 0, 0)) @ T).tolist() for s, T in c.poses.items()}
        (tmp_path / f"{tag}.json").write_text(json.dumps(poses))
        files[tag] = []
        for s, xyz in c.clouds.items():
            write_scan(tmp_path / f"{tag}-{s}.ply", Scan(xyz=xyz))
            files[tag].append(str(tmp_path / f"{tag}-{s}.ply"))
    params = tmp_path / "params.json"
    params.write_text(json.dumps({k: v for k, v in PARAMS.items() if k != "jackknife_iterations"}))
    report, picture = tmp_path / "out" / "epoch.json", tmp_path / "out" / "stable.png"
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).parents[2] / "stages" / "epoch.py"), "--site", "after", "--earlier", "before",
         "--scans", *files["after"], "--scan-ids", *later.clouds, "--poses", str(tmp_path / "after.json"),
         "--earlier-scans", *files["before"], "--earlier-scan-ids", *earlier.clouds,
         "--earlier-poses", str(tmp_path / "before.json"), "--params", str(params),
         "--out-report", str(report), "--out-picture", str(picture)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if " ERROR " in ln]
    assert len(errors) == 1 and "after shares no overlap with the earlier campaign 'before'" in errors[0], proc.stderr
    out = tmp_path / "out"
    assert not out.exists() or not any(out.iterdir())  # nothing half-written


def test_two_runs_give_the_same_report(registered):
    """Open3D's ICP differs run to run in its last bits; the stage snaps it (se3.snap): the same bytes."""
    earlier, later = campaigns(np.random.default_rng(7))
    again, _ = epoch.register(earlier, later, PARAMS, None)
    first, _ = registered
    assert {k: v for k, v in again.items() if k != "seconds"} == {k: v for k, v in first.items() if k != "seconds"}
