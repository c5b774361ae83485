"""Tracking calibration: marker blobs on a synthetic scan, matching without a prior pose, the average
of the per-scan offsets, the markers and tracking stages on the demo against the truth, bad input."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from drivers import csv_log, scan_stops
from simulator import tracking as sim_tracking
from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.markers import DetectParams, MatchParams, detect_blobs, match_markers
from scanflow.tracking_calibration import CalibrationParams, average_offsets, robust_sensor_pose

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "results" / "demo"


def _load_stage(name: str):
    spec = importlib.util.spec_from_file_location(f"stage_{name}", REPO / "stages" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tracking_stage = _load_stage("tracking")


# -- a synthetic scan: a box room with discs on its walls ----------------------------------------------
BOX = np.array([[-4.0, 6.0], [-3.0, 5.0], [-1.1, 2.5]])  # scanner at the origin
R_DISC = 0.05
# (centre on the wall, wall normal into the room): A straddles azimuth 0 (the grid's column seam),
# F is seen at 57 deg incidence
MARKERS = {
    "A": ([6.0, 0.0, 0.5], [-1, 0, 0]),
    "B": ([6.0, 2.5, 1.2], [-1, 0, 0]),
    "C": ([1.0, 5.0, 0.8], [0, -1, 0]),
    "D": ([-4.0, -1.0, 0.3], [1, 0, 0]),
    "E": ([2.0, -3.0, 1.5], [0, 1, 0]),
    "F": ([4.6, -3.0, 0.5], [0, 1, 0]),
}
BRIGHT_WALL = ([6.0, -1.5, 0.0], 0.10, 0.85)  # a square patch of the brightest non-marker albedo, half side 0.1
BIG_MARKER = ([1.0, -3.0, 0.0], 0.30)  # marker material, but 0.6 m wide: not a marker


def synthetic_scan(seed=0, step_deg=0.25):
    """xyz, reflectance, row, column of a full-turn scan; and the true disc centres (2 mm proud)."""
    rng = np.random.default_rng(seed)
    step = np.radians(step_deg)
    el = np.radians(60.0) - step * np.arange(int(round(100 / step_deg)) + 1)
    az = step * np.arange(int(round(360 / step_deg)))
    E, A = np.meshgrid(el, az, indexing="ij")
    row, col = np.meshgrid(np.arange(len(el)), np.arange(len(az)), indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    t = np.full(len(d), np.inf)
    normal = np.zeros_like(d)
    for axis in range(3):
        for bound in BOX[axis]:
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = bound / d[:, axis]
            hit = (tt > 0) & (tt < t)
            t[hit] = tt[hit]
            normal[hit] = 0.0
            normal[hit, axis] = -np.sign(bound)
    p = d * t[:, None]
    albedo = 0.55 + 0.12 * np.sin(7 * p[:, 0]) * np.sin(5 * p[:, 1] + 3 * p[:, 2])
    c, h, a = BRIGHT_WALL
    patch = (np.abs(p[:, 0] - 6.0) < 1e-6) & (np.abs(p[:, 1] - c[1]) < h) & (np.abs(p[:, 2] - c[2]) < h)
    albedo[patch] = a
    centres = {}
    discs = [(k, np.array(c0, float), np.array(n, float), R_DISC) for k, (c0, n) in MARKERS.items()]
    discs.append(("big", np.array(BIG_MARKER[0]), np.array([0.0, 1.0, 0.0]), BIG_MARKER[1]))
    for key, c0, n, radius in discs:
        c = c0 + 0.002 * n
        centres[key] = c
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = (c @ n) / (d @ n)
            q = d * tt[:, None]
        on = (tt > 0) & (tt < t) & (np.linalg.norm(q - c, axis=1) <= radius)
        t[on] = tt[on]
        normal[on] = n
        albedo[on] = 0.99
    cos = np.abs(np.einsum("ij,ij->i", normal, d))
    refl = np.clip(albedo * (0.35 + 0.65 * cos) + rng.normal(0, 0.01, len(d)), 0, 1)
    xyz = d * (t + rng.normal(0, 0.003, len(d)))[:, None]
    return xyz, refl.astype(np.float32), row.ravel(), col.ravel(), centres


@pytest.fixture(scope="module")
def synthetic():
    return synthetic_scan()


def test_blobs_on_synthetic_scan(synthetic):
    xyz, refl, row, col, centres = synthetic
    blobs = detect_blobs(xyz, refl, row, col, DetectParams())
    assert len(blobs) == len(MARKERS), [b["centre"] for b in blobs]  # no bright wall, no 0.6 m "marker"
    errors = {}
    for key in MARKERS:
        d = [np.linalg.norm(np.array(b["centre"]) - centres[key]) for b in blobs]
        k = int(np.argmin(d))
        errors[key] = d[k]
        b = blobs[k]
        assert 0.97 < b["corrected_reflectance"] < 1.01, (key, b["corrected_reflectance"])
        assert b["diameter_m"] < 2 * R_DISC + 0.01
        assert b["points"] >= 5
    e = np.array(list(errors.values()))
    assert np.median(e) < 0.0035 and e.max() < 0.006, errors  # measured: 2.7 mm and 4.4 mm
    # the seam: marker A is one blob with columns at both ends of the turn
    a = blobs[int(np.argmin([np.linalg.norm(np.array(b["centre"]) - centres["A"]) for b in blobs]))]
    assert a["columns"][0] > 1400 and a["columns"][1] < 40, a["columns"]
    assert a["points"] >= 8  # all of it: pi r^2 over the 2.6 cm spacing at 6 m
    # the incidence of F
    f = blobs[int(np.argmin([np.linalg.norm(np.array(b["centre"]) - centres["F"]) for b in blobs]))]
    assert abs(f["incidence_deg"] - 57.0) < 1.0, f["incidence_deg"]


def test_blob_uncertainty_and_centre(synthetic):
    """sigma_m predicts the centre error (it weights the pose fit), and the centre is as good as the points' mean."""
    xyz, refl, row, col, centres = synthetic
    ours, plain, z = [], [], []
    for b in detect_blobs(xyz, refl, row, col):
        c = min(centres.values(), key=lambda c: np.linalg.norm(np.array(b["centre"]) - c))
        ours.append(np.linalg.norm(np.array(b["centre"]) - c))
        plain.append(np.linalg.norm(np.array(b["point_mean"]) - c))
        z.append(ours[-1] / b["sigma_m"])
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    assert 0.4 < rms(z) < 1.5, z
    assert rms(ours) < 1.05 * rms(plain), (ours, plain)


def test_no_incidence_correction_misses_oblique_markers(synthetic):
    xyz, refl, row, col, _ = synthetic
    assert len(detect_blobs(xyz, refl, row, col, DetectParams(incidence_floor=1.0))) < len(MARKERS)


def _known_markers(rng, n=9):
    return {f"M{k}": rng.uniform([-10, -8, 0], [10, 8, 4]) for k in range(n)}


def test_match_without_prior_with_distractor():
    rng = np.random.default_rng(4)
    markers = _known_markers(rng)
    T_true = se3.make(Rotation.from_euler("zyx", [123, 4, -7], degrees=True).as_matrix(), [6.4, -3.1, -1.2])
    seen = ["M1", "M2", "M4", "M5", "M7", "M8"]
    centres = se3.transform_points(se3.inverse(T_true), np.array([markers[m] for m in seen]))
    centres += rng.normal(0, 0.002, centres.shape)
    distractor = centres[0] + [0.7, -1.9, 0.4]
    order = rng.permutation(len(seen) + 1)
    blobs = np.vstack([centres, distractor])[order]
    match = match_markers(blobs, np.full(len(blobs), 0.002), markers)
    assert match.status == "matched", match.reason
    labels = [*seen, None]
    assert sorted((int(b), m) for b, m in match.pairs) == sorted(
        (int(np.flatnonzero(order == k)[0]), m) for k, m in enumerate(labels) if m
    )
    dt, dr = se3.pose_error(match.T, T_true)
    assert dt < 0.003 and np.degrees(dr) < 0.05, (dt, np.degrees(dr))
    assert match.rms_m < 0.004


def test_match_fails_clearly():
    rng = np.random.default_rng(5)
    markers = _known_markers(rng)
    two = np.array([markers["M0"], markers["M1"]])
    m = match_markers(two, [0.002, 0.002], markers)
    assert m.status == "failed" and "2 blob(s) found, at least 3 needed" in m.reason
    far = rng.uniform(-50, 50, (5, 3))  # nothing like the markers' triangles
    m = match_markers(far, np.full(5, 0.002), markers, MatchParams(tolerance_m=0.005))
    assert m.status == "failed" and m.T is None


def _noisy(X, rng, sigma_m, sigma_deg):
    dR = Rotation.from_rotvec(rng.normal(0, np.radians(sigma_deg), 3)).as_matrix()
    return se3.make(X[:3, :3] @ dR, X[:3, 3] + rng.normal(0, sigma_m, 3))


def test_average_is_proper_and_rejects_outlier_scan():
    rng = np.random.default_rng(6)
    X = sim_tracking.default_T_scan_sensor()
    X_i = {f"scan{k:03d}": _noisy(X, rng, 0.002, 0.02) for k in range(8)}
    X_i["scan003"] = _noisy(X, rng, 0.0, 0.0) @ se3.make(np.eye(3), [0.05, 0.0, 0.0])  # a wrong match, 5 cm off
    X_mean, used, rejected = average_offsets(X_i)
    R = X_mean[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(R) - 1) < 1e-12
    assert list(rejected) == ["scan003"] and "mm" in rejected["scan003"]
    assert len(used) == 7
    dt, dr = se3.pose_error(X_mean, X)
    assert dt < 0.003 and np.degrees(dr) < 0.03, (dt, np.degrees(dr))
    # the same without the rejection would be pulled by ~6 mm
    X_all = average_offsets(X_i, CalibrationParams(reject_min_m=1.0, reject_min_deg=90.0))[0]
    assert se3.pose_error(X_all, X)[0] > 0.004


def test_robust_sensor_pose_drops_jumps():
    rng = np.random.default_rng(7)
    T = sim_tracking.default_T_track_site()
    samples = np.stack([_noisy(T, rng, 0.0005, 0.01) for _ in range(200)])
    for k in range(0, 200, 20):  # 10 multipath jumps of 5 cm
        samples[k, :3, 3] += [0.05, -0.03, 0.02]
    M, info = robust_sensor_pose(samples)
    assert info["samples"] == 200 and 185 <= info["samples_used"] <= 190
    assert se3.pose_error(M, T)[0] < 0.0003


def test_schemas_match_the_defaults():
    from scanflow.markers import DetectParams as D
    from scanflow.tracking_calibration import CalibrationParams as C

    for name, classes in (("markers", [D]), ("tracking", [MatchParams, C])):
        props = yaml.safe_load((REPO / "config" / "schema" / f"{name}.schema.yaml").read_text())["properties"]
        defaults = {k: v for cls in classes for k, v in vars(cls()).items()}
        assert set(props) == set(defaults), name
        for k, v in defaults.items():
            assert props[k]["default"] == v and props[k]["description"], (name, k)


# -- the stages on the demo -------------------------------------------------------------------------
DEMO_SCANS = [f"scan{k:03d}" for k in range(7)]


def test_stages_on_demo(tmp_path):
    needed = [DEMO / "import" / f"{s}.ply" for s in DEMO_SCANS] + [DEMO / "truth" / "tracking.json"]
    if not all(p.exists() for p in needed):
        pytest.skip("demo data absent: run `make demo` (or the simulate and import rules) first")
    markers = []
    for s in DEMO_SCANS:
        out = tmp_path / "markers" / f"{s}.json"
        args = [str(REPO / "stages" / "markers.py"), str(DEMO / "import" / f"{s}.ply"), "--out-markers", str(out)]
        r = subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=REPO)
        assert r.returncode == 0, r.stderr
        markers.append(str(out))
    cal, poses = tmp_path / "calibration.json", tmp_path / "tracking.json"
    logs = [f"{d}={DEMO / 'import' / 'logs' / d}" for d in ("day1", "day2")]
    r = subprocess.run(
        [sys.executable, str(REPO / "stages" / "tracking.py"), *markers, "--logs", *logs,
         "--prior", str(DEMO / "poses" / "prior.json"), "--out-poses", str(poses), "--out-calibration", str(cal)],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    c = json.loads(cal.read_text())
    truth = json.loads((DEMO / "truth" / "tracking.json").read_text())
    dt, dr = se3.pose_error(np.array(c["X"]), se3.inverse(np.array(truth["T_scan_sensor"])))
    assert dt < 0.005 and np.degrees(dr) < 0.1, (dt, np.degrees(dr))
    assert len(c["scans_used"]) >= 3 and c["residual_m"]["max"] < 0.02
    assert set(c["scans_rejected"]) == set(DEMO_SCANS) - set(c["scans_used"])
    p = json.loads(poses.read_text())
    assert sorted(p) == DEMO_SCANS  # every scan the tracking system saw, matched or not
    assert np.allclose(p["scan000"], json.loads((DEMO / "poses" / "prior.json").read_text())["scan000"])
    true_poses = json.loads((DEMO / "truth" / "poses.json").read_text())
    for s in DEMO_SCANS:
        E = se3.relative_to(np.array(p["scan000"]), np.array(p[s]))
        E_true = se3.relative_to(np.array(true_poses["scan000"]), np.array(true_poses[s]))
        t_err, r_err = se3.pose_error(E, E_true)
        assert t_err < 0.01 and np.degrees(r_err) < 0.1, (s, t_err, np.degrees(r_err))


# -- bad input ----------------------------------------------------------------------------------------
def _write_logs(folder: Path, stops: dict, samples_in: set, markers: dict, T_sensor: dict):
    folder.mkdir(parents=True, exist_ok=True)
    ids = list(stops)
    csv_log.write_log(
        folder / "stops.csv", scan_stops.TAG, scan_stops.FORMATS,
        {"scan_id": ids, "t_start_s": [stops[s][0] for s in ids], "t_end_s": [stops[s][1] for s in ids]},
    )  # fmt: skip
    poses = {s: T_sensor[s] for s in ids}
    log = sim_tracking.tracking_log(
        poses, {s: stops[s] for s in ids if s in samples_in}, np.eye(4), np.eye(4), [], [],
        sim_tracking.TrackingParams(), np.random.default_rng(0),
    )  # fmt: skip
    sim_tracking.write_tracking(folder / "tracking.csv", log)
    sim_tracking.write_markers(folder / "markers.csv", sim_tracking.markers_file(markers, np.eye(4), noise_m=0.0))


def _case(tmp_path, n_blobs=2, samples_in=None):
    rng = np.random.default_rng(8)
    markers = _known_markers(rng)
    stops = {"scan000": (10.0, 20.0), "scan001": (30.0, 40.0)}
    T_sensor = {s: se3.make(np.eye(3), [k, 0.0, 0.0]) for k, s in enumerate(stops)}
    _write_logs(tmp_path / "day1", stops, set(stops) if samples_in is None else samples_in, markers, T_sensor)
    files = []
    for s in stops:
        blobs = [{"centre": list(markers[f"M{k}"] - T_sensor[s][:3, 3]), "sigma_m": 0.002} for k in range(n_blobs)]
        path = tmp_path / f"{s}.json"
        path.write_text(json.dumps({"scan_id": s, "blobs": blobs}))
        files.append(str(path))
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps({"scan000": se3.to_rows(np.eye(4))}))
    return files, {"day1": str(tmp_path / "day1")}, str(prior)


def test_fewer_than_three_markers_everywhere(tmp_path):
    files, logs, prior = _case(tmp_path, n_blobs=2)
    with pytest.raises(ScanflowError) as e:
        tracking_stage.calibrate_tracking(files, logs, prior, str(tmp_path / "p.json"), str(tmp_path / "c.json"))
    msg = e.value.one_line()
    assert "no scan had at least 3 markers matched" in msg
    assert "scan000: 2 blob(s) found, at least 3 needed" in msg and "scan001" in msg
    assert not (tmp_path / "p.json").exists()


def test_good_case_places_both_scans(tmp_path):
    files, logs, prior = _case(tmp_path, n_blobs=5)
    tracking_stage.calibrate_tracking(files, logs, prior, str(tmp_path / "p.json"), str(tmp_path / "c.json"))
    c = json.loads((tmp_path / "c.json").read_text())
    assert np.allclose(c["X"], np.eye(4), atol=2e-3), c["X"]  # blobs were made with X = identity
    p = json.loads((tmp_path / "p.json").read_text())
    assert np.allclose(np.array(p["scan001"])[:3, 3], [1, 0, 0], atol=3e-3)


def test_stop_without_tracking_samples(tmp_path):
    files, logs, prior = _case(tmp_path, n_blobs=5, samples_in={"scan000"})
    with pytest.raises(ScanflowError) as e:
        tracking_stage.calibrate_tracking(files, logs, prior, str(tmp_path / "p.json"), str(tmp_path / "c.json"))
    msg = e.value.one_line()
    assert (
        msg.startswith(str(Path(logs["day1"]) / "tracking.csv")) and "scan001" in msg and "no tracking samples" in msg
    )
    # and from the command line: exit code 2, one line naming the file, no output left behind
    r = subprocess.run(
        [sys.executable, str(REPO / "stages" / "tracking.py"), *files, "--logs", f"day1={logs['day1']}",
         "--prior", prior, "--out-poses", str(tmp_path / "p.json"), "--out-calibration", str(tmp_path / "c.json")],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert r.returncode == 2 and "tracking.csv" in r.stderr and "scan001" in r.stderr, r.stderr
    assert not (tmp_path / "c.json").exists()


def test_markers_stage_refuses_unknown_parameter(tmp_path):
    r = subprocess.run(
        [sys.executable, str(REPO / "stages" / "markers.py"), str(tmp_path / "x.ply"), "--out-markers",
         str(tmp_path / "m.json"), "--params", '{"treshold": 0.9}'],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert r.returncode == 2 and "stages.markers" in r.stderr and "treshold" in r.stderr, r.stderr
