"""The undistort stage on OpenCV's chessboard photos (calibrated by the intrinsics stage) and on the
tiny site's simulated photos (with the true camera): geometry, straight lines, bad input, determinism."""

import importlib.util
import json
import math
import subprocess
import sys
from types import SimpleNamespace
from pathlib import Path

import cv2
import numpy as np
import pytest

from scanflow.camera import Camera
from scanflow.chessboard import detect_corners, object_points
from scanflow.errors import ScanflowError

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "undistort.py"


def _load_stage(name: str):
    spec = importlib.util.spec_from_file_location(f"stage_{name}", REPO / "stages" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


intrinsics_stage, undistort = _load_stage("intrinsics"), _load_stage("undistort")
_CACHE: dict = {}


@pytest.fixture
def left(shared_data, tmp_path_factory):
    """OpenCV's 13 left photos, calibrated by the intrinsics stage and undistorted (alpha 0), once:
    (photos, intrinsics path, calibrated Camera, output folder, summary)."""
    folder = shared_data("opencv_chessboard_stereo")
    if "left" not in _CACHE:
        photos = sorted(folder.glob("left*.jpg"))
        assert len(photos) == 13, photos
        base = tmp_path_factory.mktemp("undistort_left")
        intr = base / "intrinsics.json"
        intrinsics_stage.calibrate_intrinsics(
            [str(p) for p in photos], [p.name for p in photos], 9, 6, 0.025, str(intr)
        )
        camera = Camera.from_dict(json.loads(intr.read_text()))
        summary = run(photos, intr, base / "out")
        _CACHE["left"] = (photos, intr, camera, base / "out" / "photos", summary)
    return _CACHE["left"]


def run(photos, intrinsics, out, alpha=0.0, angles=None) -> dict:
    angles = angles if angles is not None else [0.1 * k for k in range(len(photos))]
    undistort.undistort_photos(
        [str(p) for p in photos], [f"raw/{Path(p).name}" for p in photos], angles, str(intrinsics), "pos1",
        str(out / "photos"), str(out / "summary.json"), alpha=alpha,
    )  # fmt: skip
    return json.loads((out / "summary.json").read_text())


def pinhole_project(cam: dict, points: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame points through the summary's pinhole camera (OpenCV pixels)."""
    return np.column_stack(
        [cam["fx"] * points[:, 0] / points[:, 2] + cam["cx"], cam["fy"] * points[:, 1] / points[:, 2] + cam["cy"]]
    )


def gray(path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def match_order(found: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """``found`` corners in the order of ``expected`` (a detector may start from the other corner)."""
    forward = np.linalg.norm(found - expected, axis=1).mean()
    return found if forward < np.linalg.norm(found[::-1] - expected, axis=1).mean() else found[::-1]


def row_residuals(corners: np.ndarray, cols=9, rows=6) -> np.ndarray:
    """RMS distance of each row's corners from the straight line fitted to them (total least squares)."""
    out = []
    for row in corners.reshape(rows, cols, 2):
        centred = row - row.mean(axis=0)
        normal = np.linalg.svd(centred)[2][1]
        out.append(math.sqrt(np.mean((centred @ normal) ** 2)))
    return np.array(out)


def test_summary_lists_the_photos_and_the_pinhole_camera(left):
    photos, intr, camera, out_dir, summary = left
    assert summary["id"] == "pos1" and summary["alpha"] == 0.0 and summary["count"] == 13
    assert [p["file"] for p in summary["photos"]] == [f"{p.stem}.jpg" for p in photos]
    assert [p["source"] for p in summary["photos"]] == [f"raw/{p.name}" for p in photos]
    assert [p["head_angle_rad"] for p in summary["photos"]] == [0.1 * k for k in range(13)]
    cam = summary["camera"]
    assert cam["model"] == "PINHOLE" and (cam["width"], cam["height"]) == (640, 480)
    assert cam["params"] == [cam["fx"], cam["fy"], cam["cx"] + 0.5, cam["cy"] + 0.5]
    assert sorted(p.name for p in out_dir.iterdir()) == [f"{p.stem}.jpg" for p in photos]
    for p in photos:
        image = cv2.imread(str(out_dir / f"{p.stem}.jpg"))
        assert image.shape == (480, 640, 3)
    # alpha 0 keeps only valid pixels: barrel distortion -> the pinhole zooms in (focal above the camera's)
    assert cam["fx"] > 0.85 * camera.fx and summary["black_px"] < 0.001 * 640 * 480, summary


def test_points_project_to_the_same_place_before_and_after_undistortion_real_photos(left):
    """(a) on the real photos: the board's corners, placed in 3D by PnP on the original photo through
    the calibrated (distorted) model, project through the pinhole camera onto the corners found in the
    undistorted photo."""
    photos, intr, camera, out_dir, summary = left
    obj = object_points(9, 6, 0.025)
    lines, seen = [], []
    for p in photos:
        original = detect_corners(gray(p), 9, 6)
        ok, rvec, tvec = cv2.solvePnP(obj, original, camera.K, np.asarray(camera.dist))
        assert ok, p
        points = obj @ cv2.Rodrigues(rvec)[0].T + tvec.ravel()
        distorted, valid = camera.project(points)
        pinhole = pinhole_project(summary["camera"], points)
        found = detect_corners(gray(out_dir / f"{p.stem}.jpg"), 9, 6)
        assert found is not None, f"board not found in the undistorted {p.name}"
        found = match_order(found, pinhole)
        before = math.sqrt(np.mean(np.sum((original - distorted) ** 2, axis=1)))
        after = math.sqrt(np.mean(np.sum((found - pinhole) ** 2, axis=1)))
        lines.append(f"{p.name}: distorted model {before:.3f} px, pinhole {after:.3f} px")
        seen.append(pinhole)
        assert valid.all(), p
        assert after <= 0.5 and abs(after - before) <= 0.15, "\n".join(lines)
    seen = np.concatenate(seen)
    print("\n".join(lines))
    print(
        f"corners checked: u {seen[:, 0].min():.0f}..{seen[:, 0].max():.0f}, v {seen[:, 1].min():.0f}..{seen[:, 1].max():.0f} px"
    )
    # the boards reach out to most of the image (the synthetic test below covers the rest)
    assert np.ptp(seen[:, 0]) > 0.6 * 640 and np.ptp(seen[:, 1]) > 0.6 * 480


def dot_photo(path: Path, camera: Camera, pixels: np.ndarray, sigma: float = 1.2) -> None:
    """A photo of small bright dots at sub-pixel positions ``pixels`` (as the camera sees them)."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(float)
    image = np.full((camera.height, camera.width), 20.0)
    for pu, pv in pixels:
        r0, c0 = int(round(pv)), int(round(pu))
        sl = np.s_[max(r0 - 8, 0) : r0 + 9, max(c0 - 8, 0) : c0 + 9]
        image[sl] += 220.0 * np.exp(-((u[sl] - pu) ** 2 + (v[sl] - pv) ** 2) / (2 * sigma**2))
    cv2.imwrite(str(path), np.clip(np.round(image), 0, 255).astype(np.uint8))  # PNG: no compression noise


def centroid(image: np.ndarray, at: np.ndarray, radius: int = 5) -> np.ndarray:
    r0, c0 = int(round(at[1])), int(round(at[0]))
    patch = image[r0 - radius : r0 + radius + 1, c0 - radius : c0 + radius + 1].astype(float)
    weight = np.clip(patch - 20.0 - 0.2 * (patch.max() - 20.0), 0, None)
    v, u = np.mgrid[r0 - radius : r0 + radius + 1, c0 - radius : c0 + radius + 1]
    return np.array([(weight * u).sum() / weight.sum(), (weight * v).sum() / weight.sum()])


def test_points_project_to_the_same_place_before_and_after_undistortion_whole_image(left, tmp_path):
    """(a) all over the image: 3D points on rays through a grid that reaches 8 px from every edge of the
    undistorted image, at depths from 0.5 to 20 m, are drawn as dots where the calibrated (distorted)
    model projects them; after undistortion each dot sits where the pinhole camera projects its point."""
    _, intr, camera, _, summary = left
    cam = summary["camera"]
    rng = np.random.default_rng(7)
    gu, gv = np.meshgrid(np.linspace(8, cam["width"] - 9, 14), np.linspace(8, cam["height"] - 9, 10))
    rays = np.column_stack(
        [(gu.ravel() - cam["cx"]) / cam["fx"], (gv.ravel() - cam["cy"]) / cam["fy"], np.ones(gu.size)]
    )
    points = rays * rng.uniform(0.5, 20.0, (gu.size, 1))
    distorted, valid = camera.project(points)
    assert valid.all()
    photo = tmp_path / "dots.png"
    dot_photo(photo, camera, distorted)
    result = run([photo], intr, tmp_path / "out")
    assert result["camera"] == cam  # one camera for every photo of these intrinsics
    undistorted = gray(tmp_path / "out" / "photos" / "dots.jpg")
    expected = pinhole_project(cam, points)
    found = np.array([centroid(undistorted, e) for e in expected])
    err = np.hypot(*(found - expected).T)
    # the control: the same centroid on the original photo finds the dots where the model put them
    control = np.hypot(*(np.array([centroid(gray(photo), d) for d in distorted]) - distorted).T)
    r = np.hypot(distorted[:, 0] - camera.cx, distorted[:, 1] - camera.cy)
    shift = np.hypot(*(distorted - expected).T)
    print(
        f"{len(err)} points, distorted radius up to {r.max():.0f} px, moved by undistortion up to {shift.max():.1f} px: "
        f"round trip error median {np.median(err):.3f} px, max {err.max():.3f} px (centroid on the original: max {control.max():.3f} px)"
    )
    assert shift.max() > 10, "the test points must be where the distortion matters"
    assert control.max() <= 0.1
    assert err.max() <= 0.5, f"max {err.max():.3f} px at {expected[np.argmax(err)]}"


def test_chessboard_rows_are_straight_after_undistortion(left):
    """(b) a straight line fitted to each row of 9 corners: under 0.5 px RMS in every undistorted photo,
    while the original photos' edge rows bend by more than 1 px (so the test can fail)."""
    photos, _, _, out_dir, _ = left
    before, after = {}, {}
    for p in photos:
        before[p.name] = row_residuals(detect_corners(gray(p), 9, 6))
        after[p.name] = row_residuals(detect_corners(gray(out_dir / f"{p.stem}.jpg"), 9, 6))
    worst_before = max(before, key=lambda n: before[n][[0, -1]].max())
    table = "\n".join(
        f"{n}: rows before {np.round(before[n], 2).tolist()} after {np.round(after[n], 3).tolist()}" for n in before
    )
    print(table)
    print(
        f"max row residual: before {max(v.max() for v in before.values()):.2f} px ({worst_before}), after {max(v.max() for v in after.values()):.3f} px"
    )
    assert before[worst_before][[0, -1]].max() > 1.0, table
    assert all(v.max() <= 0.5 for v in after.values()), table


def write_intrinsics(path: Path, camera: Camera, **changes) -> Path:
    data = camera.to_dict()
    data.pop("params")  # the FULL_OPENCV params repeat fx..dist; edited separately below
    for key, value in changes.items():
        if value is KeyError:
            data.pop(key)
        else:
            data[key] = value
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"fx": KeyError}, "fx: missing"),
        ({"fy": 0.0}, "fy: the focal length must be positive"),
        ({"fx": -531.0}, "fx: the focal length must be positive"),
        ({"cx": float("nan")}, "cx: expected a finite number"),
        ({"cy": "233.1"}, "cy: expected a finite number"),
        ({"cy": 900.0}, "cy: the principal point"),
        ({"width": 800}, "width/height: the intrinsics are for 800 x 480 px, but photo"),
        ({"height": 0}, "height: expected a whole number"),
        ({"width": 640.5}, "width: expected a whole number"),
        ({"dist": [-0.3, 0.1, 0.0, 0.0]}, "dist: expected OpenCV's 5 distortion terms"),
        ({"dist": [-0.3, float("inf"), 0.0, 0.0, 0.0]}, "dist.k2: expected a finite number"),
        ({"dist": [2.0, -40.0, 0.0, 0.0, 0.0]}, "dist: distortion .* is not monotonic"),
        ({"params": [531.0, 531.0, 342.5, 233.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}, "params: camera dict: fx="),
    ],
)
def test_bad_intrinsics_are_named_by_file_and_field(left, tmp_path, changes, field):
    """(c) every field is checked before OpenCV sees it; nothing is written."""
    photos, _, camera, _, _ = left
    bad = write_intrinsics(tmp_path / "bad.json", camera, **changes)
    with pytest.raises(ScanflowError, match=f"bad.json: {field}"):
        run(photos[:2], bad, tmp_path / "out")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_bad_input_through_the_command_line(left, tmp_path):
    photos, _, camera, _, _ = left
    bad = write_intrinsics(tmp_path / "bad.json", camera, fy=-1.0)
    out_dir, out_summary = tmp_path / "out" / "photos", tmp_path / "out" / "summary.json"
    cmd = [sys.executable, str(SCRIPT), *map(str, photos[:2]), "--intrinsics", str(bad), "--id", "pos1",
           "--head-angles", "0", "0.5", "--out-dir", str(out_dir), "--out-summary", str(out_summary)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    errors = [line for line in proc.stderr.splitlines() if "ERROR" in line]
    assert proc.returncode == 2 and len(errors) == 1 and "bad.json: fy:" in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr and not out_dir.exists() and not out_summary.exists()
    # other mistakes the stage refuses
    with pytest.raises(ScanflowError, match="2 photos, 2 names, 1 head angles"):
        run(photos[:2], _CACHE["left"][1], tmp_path / "o2", angles=[0.0])
    with pytest.raises(ScanflowError, match="head_angles"):
        run(photos[:2], _CACHE["left"][1], tmp_path / "o3", angles=[0.0, float("nan")])
    with pytest.raises(ScanflowError, match="alpha"):
        run(photos[:2], _CACHE["left"][1], tmp_path / "o4", alpha=1.5)
    notes = tmp_path / "notes.jpg"
    notes.write_text("not a photo")
    with pytest.raises(ScanflowError, match="notes.jpg"):
        run([photos[0], notes], _CACHE["left"][1], tmp_path / "o5")
    assert not (tmp_path / "o5" / "photos").exists()


def test_command_line_and_determinism(left, tmp_path):
    """(d) the same bytes twice, from the function and from the command line."""
    photos, intr, _, out_dir, summary = left
    a, b = tmp_path / "a", tmp_path / "b"
    cmd = [sys.executable, str(SCRIPT), *map(str, photos), "--intrinsics", str(intr), "--id", "pos1",
           "--head-angles", *[str(0.1 * k) for k in range(13)]]  # fmt: skip
    for out in (a, b):
        proc = subprocess.run(
            [*cmd, "--out-dir", str(out / "photos"), "--out-summary", str(out / "summary.json")],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 0, proc.stderr
    assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes()
    for p in photos:
        name = f"{p.stem}.jpg"
        assert (a / "photos" / name).read_bytes() == (b / "photos" / name).read_bytes(), name
        assert (a / "photos" / name).read_bytes() == (out_dir / name).read_bytes(), name  # = the function's
    cli = json.loads((a / "summary.json").read_text())
    assert cli["camera"] == summary["camera"]
    assert [p["source"] for p in cli["photos"]] == [p.name for p in photos]
    # a rerun replaces the folder: nothing stale survives
    (a / "photos" / "stale.jpg").write_bytes(b"x")
    proc = subprocess.run([*cmd[:3], "--intrinsics", str(intr), "--id", "pos1", "--head-angles", "0",
                           "--out-dir", str(a / "photos"), "--out-summary", str(a / "summary.json")], capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (a / "photos").iterdir()) == [f"{photos[0].stem}.jpg"]


def test_snakemake_route(left, tmp_path):
    """What the rule passes (input.photos / intrinsics, params.names / head_angles / position_id,
    output.photos (a directory) / summary) reaches the function."""
    photos, intr, _, out_dir, summary = left
    names = [f"raw/{p.name}" for p in photos]
    # The head angles come from the import_photos summary of the position.
    photo_summary = tmp_path / "import_photos.json"
    photo_summary.write_text(json.dumps({"photos": [{"file": n, "head_angle_rad": 0.1 * k} for k, n in enumerate(names)]}))
    smk = SimpleNamespace(
        input=SimpleNamespace(photos=[str(p) for p in photos], intrinsics=str(intr), photo_summary=str(photo_summary)),
        params=SimpleNamespace(names=names, position_id="pos1"),
        output=SimpleNamespace(photos=str(tmp_path / "photos"), summary=str(tmp_path / "summary.json")),
    )
    undistort.undistort_photos(**undistort._from_snakemake(smk))
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert (tmp_path / "photos" / "left01.jpg").read_bytes() == (out_dir / "left01.jpg").read_bytes()


def test_alpha_one_keeps_every_pixel(left, tmp_path):
    photos, intr, camera, _, summary = left
    wide = run(photos[:1], intr, tmp_path / "wide", alpha=1.0)
    assert wide["alpha"] == 1.0
    assert wide["camera"]["fx"] < summary["camera"]["fx"] and wide["black_px"] > 1000
    image = gray(tmp_path / "wide" / "photos" / f"{photos[0].stem}.jpg")
    assert image[0, 0] <= 5 and image[-1, -1] <= 5  # the corners of the wider view lie outside the photo


def simulated(tiny: Path):
    """The tiny site's intrinsic board photos, its true camera and the boards' true poses."""
    photos = sorted((tiny / "raw" / "calibration" / "intrinsics").glob("*.jpg"))
    truth = tiny / "truth"
    camera = Camera.from_dict(json.loads((truth / "cameras.json").read_text())["day1"]["intrinsics"])
    boards = json.loads((truth / "calibration.json").read_text())["intrinsics"]
    assert photos, f"no intrinsic photos in {tiny / 'raw/calibration/intrinsics'}"
    return photos, camera, boards


def test_simulated_photos_with_the_true_camera(tmp_path, tiny_imported):
    """The simulated board photos undistorted with the true camera: the true corners (3D, from the
    simulator's board poses) land on the corners found in the undistorted photos, rows are straight.
    (The boards are small and near the centre: their rows bend by less than the detector's noise
    before undistortion too, so here the corners' positions are the test that can fail.)"""
    photos, camera, boards = simulated(tiny_imported)
    intr = tmp_path / "true.json"
    intr.write_text(json.dumps(camera.to_dict()))
    summary = run(photos, intr, tmp_path / "out")
    obj_h = np.column_stack([object_points(9, 6, 0.08), np.ones(54)])
    lines, worst_before, worst_after, worst_rms, worst_shift = [], 0.0, 0.0, 0.0, 0.0
    for p in photos:
        T = np.array(boards[p.name]["T_camera_board"])
        points = (obj_h @ T.T)[:, :3]
        expected = pinhole_project(summary["camera"], points)
        worst_shift = max(worst_shift, np.hypot(*(camera.project(points)[0] - expected).T).max())
        found = detect_corners(gray(tmp_path / "out" / "photos" / f"{p.stem}.jpg"), 9, 6)
        assert found is not None, p
        # the detector may number the corners from another corner of the board: match by position
        nearest = np.argmin(np.linalg.norm(found[:, None] - expected[None], axis=2), axis=0)
        assert len(set(nearest)) == 54, p
        rms = math.sqrt(np.mean(np.sum((found[nearest] - expected) ** 2, axis=1)))
        before, after = row_residuals(detect_corners(gray(p), 9, 6)), row_residuals(found)
        worst_before, worst_after, worst_rms = (
            max(worst_before, before.max()),
            max(worst_after, after.max()),
            max(worst_rms, rms),
        )
        lines.append(
            f"{p.name}: true corners vs found {rms:.3f} px RMS; rows before {before.max():.2f} after {after.max():.3f} px"
        )
    print("\n".join(lines))
    print(
        f"simulated: worst RMS {worst_rms:.3f} px (undistortion moves corners up to {worst_shift:.1f} px), rows before {worst_before:.2f} px, after {worst_after:.3f} px"
    )
    assert worst_rms <= 0.5 and worst_after <= 0.5, "\n".join(lines)
    assert worst_shift > 2.0, "the corners must move under undistortion for the test to mean anything"
