"""The icp stage standalone on the real 3DTK scans, judged by 3DTK's overlap residual (REFERENCE_slam6d.md)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers import read_scan_file
from drivers.threedtk import read_pose
from scanflow import se3
from scanflow.icp import IcpParams, overlap_residual, register_pair
from scanflow.scanfile import write_scan

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "icp.py"
IDS = ["scan000", "scan001", "scan002"]


@pytest.fixture(scope="module")
def threedtk(tmp_path_factory, request):
    """The three scans imported to canonical PLY and their odometry priors as a pose file."""
    from tests.conftest import data_root

    folder = data_root() / "3dtk_dat"
    if not folder.is_dir():
        pytest.skip(f"real data set '3dtk_dat' not found at {folder}: put ../shared/data beside the checkout")
    out = tmp_path_factory.mktemp("3dtk")
    priors = {}
    for s in IDS:
        scan = read_scan_file(folder / f"{s}.3d", "3dtk-uos")
        write_scan(out / f"{s}.ply", scan)
        priors[s] = se3.to_rows(read_pose(folder / f"{s}.pose"))
    (out / "prior.json").write_text(json.dumps(priors))
    return out


def run_icp(folder: Path, params: dict, *extra):
    (folder / "params.json").write_text(json.dumps(params))
    cmd = [sys.executable, str(SCRIPT), "--scans", *[str(folder / f"{s}.ply") for s in IDS], "--scan-ids", *IDS,
           "--initial", str(folder / "prior.json"), "--initial-source", "odometry", "--params", str(folder / "params.json"),
           "--out-poses", str(folder / "icp.json"), "--out-pairs", str(folder / "pairs.json"), *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True)


def site_icp_params() -> dict:
    return yaml.safe_load((REPO / "config" / "sites" / "3dtk-dat.yaml").read_text())["stages"]["icp"]


def test_3dtk_overlap_residual_beats_run_a(threedtk):
    """Acceptance: mean <= 3.6 cm and <= 4.0 cm, kept fraction >= run A's 90.7 % and 84.5 %."""
    proc = run_icp(threedtk, site_icp_params())
    assert proc.returncode == 0, proc.stderr
    out = json.loads((threedtk / "pairs.json").read_text())
    assert [p["status"] for p in out["pairs"]] == ["registered", "registered"]
    res = out["overlap_residual"]
    assert res[0]["mean_m"] <= 0.036 and res[1]["mean_m"] <= 0.040
    assert res[0]["kept_fraction"] >= 0.907 and res[1]["kept_fraction"] >= 0.845
    # the residual of the reference solutions reproduces REFERENCE_slam6d.md's table (odometry, run A)
    assert res[0]["odometry"]["mean_m"] == pytest.approx(0.0371, abs=2e-4)
    assert res[1]["odometry"]["mean_m"] == pytest.approx(0.0376, abs=2e-4)
    run_a = res[1]["3DTK slam6d run A"]
    assert run_a["mean_m"] == pytest.approx(0.0524, abs=2e-4) and run_a["kept_fraction"] == pytest.approx(0.845, abs=2e-3)
    assert res[1]["difference_m"]["3DTK slam6d run A"] < -0.01  # more than 1 cm better than run A on pair 2
    poses = json.loads((threedtk / "icp.json").read_text())
    assert sorted(poses) == IDS and np.allclose(poses["scan000"], json.loads((threedtk / "prior.json").read_text())["scan000"])
    # REFERENCE_slam6d.md: correct-looking ICP set-ups stop 4-10 cm and 1-4 deg from run A on these sparse
    # scans (measured here: 5.5 cm / 0.92 deg and 9.3 cm / 2.86 deg); metres or tens of degrees would be a failure
    run_a = site_icp_params()["compare_with"]["poses"]
    for s in ("scan001", "scan002"):
        t, r = se3.pose_error(np.array(poses[s]), np.array(run_a[s], float))
        assert t < 0.1 and np.degrees(r) < 4, (s, t, np.degrees(r))


def test_copying_run_a_would_not_pass(threedtk):
    """The acceptance threshold is not met by run A's own poses (5.24 cm on pair 2)."""
    params = site_icp_params()
    from scanflow.scanfile import read_scan

    a, b = (read_scan(threedtk / f"{s}.ply").xyz for s in ("scan001", "scan002"))
    P = {s: np.array(T, float) for s, T in params["compare_with"]["poses"].items()}
    res = overlap_residual(a, b, se3.inverse(P["scan001"]) @ P["scan002"])
    assert res["mean_m"] > 0.040


def test_unrelated_scans_fail_loudly(tmp_path):
    """Two scans with nothing in common: the pair ends 'failed' with a reason, never registered."""
    rng = np.random.default_rng(7)
    plane = np.c_[rng.uniform(-5, 5, (20000, 2)), np.zeros(20000)]
    ball = rng.normal(size=(20000, 3))
    ball = 3 * ball / np.linalg.norm(ball, axis=1, keepdims=True) + [40.0, 0, 0]
    result = register_pair(plane, ball, np.eye(4), IcpParams(max_pair_distance_m=0.25))
    assert result.status == "failed" and "overlap" in result.reason


def test_recovers_a_known_motion():
    """Synthetic room corner moved by 5 cm and 2 degrees: both methods recover it to 1 mm / 0.01 deg."""
    rng = np.random.default_rng(3)
    walls = [np.c_[rng.uniform(0, 4, 8000), rng.uniform(0, 3, 8000), np.zeros(8000)],
             np.c_[np.zeros(8000), rng.uniform(0, 3, 8000), rng.uniform(0, 2.5, 8000)],
             np.c_[rng.uniform(0, 4, 8000), np.zeros(8000), rng.uniform(0, 2.5, 8000)],
             np.c_[rng.uniform(1, 1.5, 3000), rng.uniform(1, 1.5, 3000), rng.uniform(0, 1, 3000)] * [1, 1, 1]]  # fmt: skip
    a = np.vstack(walls)
    T_true = se3.from_axis_angle([0.2, 0.3, 1.0], np.radians(2.0), [0.05, -0.03, 0.02])
    b = se3.transform_points(se3.inverse(T_true), a) + rng.normal(scale=0.001, size=a.shape)
    for method in ("point_to_plane", "point_to_point"):
        result = register_pair(a, b, np.eye(4), IcpParams(method=method, max_pair_distance_m=0.2, epsilon=1e-9))
        t, r = se3.pose_error(result.T_a_b, T_true)
        assert result.status == "registered" and t < 1e-3 and np.degrees(r) < 0.01, (method, t, np.degrees(r))


def test_bad_parameter_is_named(threedtk):
    proc = run_icp(threedtk, site_icp_params() | {"bogus": 1})
    assert proc.returncode == 2 and "stages.icp" in proc.stderr and "bogus" in proc.stderr
    assert not (threedtk / "icp.json").exists() or json.loads((threedtk / "icp.json").read_text())


def test_fallback_source_starts_pairs_the_initial_source_cannot(threedtk):
    """The initial source lacks scan002 (as FBR on plain plaster): the fallback (odometry) starts the pair
    coarse to fine and the chain still reaches scan002, to the same residual; without a fallback it is
    'failed' with a reason and scan002 is left out."""
    priors = json.loads((threedtk / "prior.json").read_text())
    partial = threedtk / "partial"
    partial.mkdir(exist_ok=True)
    (partial / "initial.json").write_text(json.dumps({s: priors[s] for s in ("scan000", "scan001")}))
    (threedtk / "params.json").write_text(json.dumps(site_icp_params() | {"fallback_schedule_m": [0.5, 0.25]}))
    base = [sys.executable, str(SCRIPT), "--scans", *[str(threedtk / f"{s}.ply") for s in IDS], "--scan-ids", *IDS,
            "--initial", str(partial / "initial.json"), "--initial-source", "fbr", "--params", str(threedtk / "params.json"),
            "--out-poses", str(partial / "icp.json"), "--out-pairs", str(partial / "pairs.json")]  # fmt: skip
    proc = subprocess.run(base + ["--fallback", f"odometry={threedtk / 'prior.json'}"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    out = json.loads((partial / "pairs.json").read_text())
    assert [(p["start"], p["status"]) for p in out["pairs"]] == [("fbr", "registered"), ("odometry", "registered")]
    assert out["overlap_residual"][1]["mean_m"] <= 0.040
    assert sorted(json.loads((partial / "icp.json").read_text())) == IDS
    proc = subprocess.run(base, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    out = json.loads((partial / "pairs.json").read_text())
    assert out["pairs"][1]["status"] == "failed" and "no initial pose for scan002 in fbr" in out["pairs"][1]["reason"]
    assert out["unplaced"] == ["scan002"] and "scan002" not in json.loads((partial / "icp.json").read_text())
    assert "left out of the ICP poses" in proc.stderr


def test_bad_initial_pose_is_named(threedtk, tmp_path):
    """A pose file whose matrix is not rigid: one line naming the file and the scan, exit 2, no output."""
    bad = json.loads((threedtk / "prior.json").read_text())
    bad["scan001"][0][0] = 2.0
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    (tmp_path / "params.json").write_text(json.dumps(site_icp_params()))
    cmd = [sys.executable, str(SCRIPT), "--scans", *[str(threedtk / f"{s}.ply") for s in IDS], "--scan-ids", *IDS,
           "--initial", str(tmp_path / "bad.json"), "--initial-source", "odometry", "--params", str(tmp_path / "params.json"),
           "--out-poses", str(tmp_path / "icp.json"), "--out-pairs", str(tmp_path / "pairs.json")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 2 and f"{tmp_path / 'bad.json'}: scan001: the pose is not a rigid" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "icp.json").exists() and not (tmp_path / "pairs.json").exists()
