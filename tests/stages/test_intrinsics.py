"""The intrinsics stage on OpenCV's own chessboard photos (with its reference calibration) and on the
simulated calibration photos of the tiny site (with the true camera)."""

import importlib.util
import json
import subprocess
import sys
from types import SimpleNamespace
from pathlib import Path

import cv2
import numpy as np
import pytest

from scanflow.camera import Camera
from scanflow.chessboard import object_points
from scanflow.errors import ScanflowError

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "intrinsics.py"
TINY = REPO / "results" / "tiny"
BOARD = {"cols": 9, "rows": 6, "square_m": 0.025}  # OpenCV's left01..left14 (left_intrinsics.yml)


def _load_stage(name: str):
    spec = importlib.util.spec_from_file_location(f"stage_{name}", REPO / "stages" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


intrinsics = _load_stage("intrinsics")
_CACHE: dict = {}


def left_photos(folder: Path) -> list[Path]:
    photos = sorted(folder.glob("left*.jpg"))
    assert len(photos) == 13, f"expected OpenCV's 13 left photos in {folder}, found {len(photos)}"
    return photos


def calibrate(photos, out, names=None, board=BOARD, plot=None) -> dict:
    names = names or [Path(p).name for p in photos]
    intrinsics.calibrate_intrinsics([str(p) for p in photos], names, **board, out_intrinsics=str(out), out_plot=plot)
    return json.loads(Path(out).read_text())


@pytest.fixture
def left(shared_data, tmp_path_factory):
    """(photos, intrinsics JSON, its path, plot path) of OpenCV's 13 left photos, calibrated once."""
    folder = shared_data("opencv_chessboard_stereo")
    if "left" not in _CACHE:
        out = tmp_path_factory.mktemp("left") / "intrinsics.json"
        plot = out.with_suffix(".png")
        _CACHE["left"] = (left_photos(folder), calibrate(left_photos(folder), out, plot=str(plot)), out, plot)
    return _CACHE["left"]


def reference(folder: Path) -> dict:
    fs = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    ref = {
        "fx": K[0, 0],
        "fy": K[1, 1],
        "cx": K[0, 2],
        "cy": K[1, 2],
        "rms": fs.getNode("avg_reprojection_error").real(),
    }
    ref["dist"] = fs.getNode("distortion_coefficients").mat().ravel()
    ref["per_view"] = fs.getNode("per_view_reprojection_errors").mat().ravel()
    fs.release()
    return ref


def classic_reference(photos, skip=None) -> dict:
    """OpenCV's procedure for left_intrinsics.yml: findChessboardCorners, cornerSubPix 11 x 11, fixed aspect."""
    obj, img = [], []
    for p in photos:
        if p.name == skip:
            continue
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(
            gray, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        assert found, p
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)
        img.append(cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria))
        obj.append(object_points(9, 6, 0.025).astype(np.float32))
    _, K, _, _, _ = cv2.calibrateCamera(obj, img, (640, 480), np.eye(3), None, flags=cv2.CALIB_FIX_ASPECT_RATIO)
    return {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}


def test_calibrates_opencv_left_photos_like_opencv_reference(left, shared_data):
    photos, data, out, plot = left
    ref = reference(shared_data("opencv_chessboard_stereo"))
    table = "  ".join(
        f"{k} {data[k]:.2f} (ref {ref[k]:.2f}, {100 * (data[k] / ref[k] - 1):+.2f} %)" for k in ("fx", "fy", "cx", "cy")
    )
    msg = f"rms {data['rms_px']:.3f} px (ref {ref['rms']:.3f}); {table}"
    assert data["source"] == "chessboard" and data["model"] == "FULL_OPENCV"
    assert data["used"] == 13 and data["not_found"] == [], msg
    assert [im["file"] for im in data["images"]] == [p.name for p in photos]
    assert all(im["found"] and 0 < im["error_px"] < 0.5 for im in data["images"]), data["images"]
    assert data["rms_px"] <= 0.5, msg
    assert data["board"] == BOARD and (data["width"], data["height"]) == (640, 480)
    for key in ("fx", "fy", "cx"):
        assert abs(data[key] / ref[key] - 1) <= 0.01, msg
    # cy: the reference is 2.4 px (1.04 %) higher, and it is not the truth. OpenCV made it with the
    # classic detector and an 11 px cornerSubPix window, which puts the first corner column of left02
    # 5-7.6 px off (its per-view error in the yml is 6x the others'); the same procedure without left02
    # gives cy 233.7 px, as ours does (233.1 +- 0.7 px). So cy is held to 1.5 % of the yml and to 1 %
    # of that procedure run on the 12 photos it detects well.
    assert ref["per_view"][1] > 5 * np.median(ref["per_view"]), "the reference's left02 is not the outlier it was"
    classic_13, classic_12 = classic_reference(photos), classic_reference(photos, skip="left02.jpg")
    assert classic_13["cy"] == pytest.approx(ref["cy"], abs=0.1), "the reference procedure is not reproduced"
    msg += f"; reference procedure without left02: cy {classic_12['cy']:.2f}, fx {classic_12['fx']:.2f}"
    print(msg)
    assert abs(data["cy"] / ref["cy"] - 1) <= 0.015, msg
    assert abs(data["cy"] / classic_12["cy"] - 1) <= 0.01, msg
    cam = Camera.from_dict(data)  # the file is a valid camera in Camera's own form
    assert np.allclose(cam.dist, data["dist"]) and cam.fx == data["fx"]
    for key in ("fx", "fy", "cx", "cy"):
        assert 0 < data["std_px"][key] < 2, data["std_px"]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plot.stat().st_size > 10_000


def test_cli_calibrates_and_writes_the_json(left, tmp_path):
    photos, data, _, _ = left
    out, plot = tmp_path / "cli" / "intrinsics.json", tmp_path / "cli" / "intrinsics.png"
    cmd = [sys.executable, str(SCRIPT), *map(str, photos), "--board", "9", "6", "0.025",
           "--out-intrinsics", str(out), "--out-plot", str(plot)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "13 of 13 photos used" in proc.stderr
    cli = json.loads(out.read_text())
    assert cli == data  # the same function, the same numbers
    assert plot.read_bytes() == left[3].read_bytes()  # and the same plot, byte for byte


def test_snakemake_route(left, tmp_path):
    """What the rule passes (input.photos, params.names / board, output.intrinsics / plot) reaches the function."""
    photos, data, _, _ = left
    out = tmp_path / "smk" / "intrinsics.json"
    smk = SimpleNamespace(
        input=SimpleNamespace(photos=[str(p) for p in photos]),
        params=SimpleNamespace(names=[p.name for p in photos], board=dict(BOARD)),
        output=SimpleNamespace(intrinsics=str(out), plot=str(out.with_suffix(".png"))),
    )
    intrinsics._stage(**intrinsics._from_snakemake(smk))
    assert json.loads(out.read_text()) == data and out.with_suffix(".png").exists()
    # a site whose config gives the intrinsics: params.camera (Camera.to_dict form)
    smk.params = SimpleNamespace(camera=Camera.from_dict(data).to_dict(), camera_file="config/cam.yml")
    intrinsics._stage(**intrinsics._from_snakemake(smk))
    given = json.loads(out.read_text())
    assert given["source"] == "given" and given["fx"] == data["fx"] and given["given_file"] == "config/cam.yml"


def test_a_file_that_is_not_a_photo_is_named(left, tmp_path):
    photos = left[0]
    notes = tmp_path / "notes.jpg"
    notes.write_text("board 9 x 6, squares of 25 mm\n")
    with pytest.raises(ScanflowError, match="notes.jpg"):
        calibrate([*photos[:5], notes, *photos[5:]], tmp_path / "out.json")
    assert not (tmp_path / "out.json").exists()
    # through the command line: exit code 2, one line naming the file, nothing written
    out = tmp_path / "cli" / "i.json"
    cmd = [sys.executable, str(SCRIPT), *map(str, photos[:3]), str(notes), "--board", "9", "6", "0.025",
           "--out-intrinsics", str(out), "--out-plot", str(out.with_suffix(".png"))]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    errors = [line for line in proc.stderr.splitlines() if "ERROR" in line]
    assert proc.returncode == 2 and len(errors) == 1 and "notes.jpg" in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists() and not out.with_suffix(".png").exists()


def blank_photo(path: Path, size=(640, 480)) -> Path:
    """A photo of a textured wall: no chessboard in it."""
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur(rng.integers(60, 200, (size[1], size[0]), dtype=np.uint8), (0, 0), 3)
    cv2.imwrite(str(path), image)
    return path


def test_photo_without_board_is_listed_and_the_rest_calibrate(left, tmp_path):
    photos, data, _, _ = left
    wall = blank_photo(tmp_path / "wall.jpg")
    result = calibrate([*photos[:4], wall, *photos[4:]], tmp_path / "out.json")
    assert result["not_found"] == ["wall.jpg"] and result["used"] == 13
    assert result["images"][4] == {"file": "wall.jpg", "found": False, "error_px": None}
    assert len(result["images"]) == 14 and sum(im["found"] for im in result["images"]) == 13
    for key in ("fx", "fy", "cx", "cy", "rms_px"):  # the same 13 views: the same calibration
        assert result[key] == pytest.approx(data[key], rel=1e-6), key


def test_fewer_than_three_boards_is_an_error_naming_the_folder(left, tmp_path):
    photos = left[0]
    wall = blank_photo(tmp_path / "wall.jpg")
    with pytest.raises(ScanflowError, match=r"found in 2 of 3 photos.*at least 3.*wall\.jpg") as e:
        calibrate([photos[0], wall, photos[1]], tmp_path / "out.json")
    assert str(photos[0].parent) in str(e.value) and photos[0].name in str(e.value)
    assert not (tmp_path / "out.json").exists()


def test_photo_of_another_size_is_named(left, tmp_path):
    photos = left[0]
    small = tmp_path / "small.jpg"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(photos[3])), (320, 240), interpolation=cv2.INTER_AREA))
    with pytest.raises(ScanflowError, match=r"small\.jpg: size: 320 x 240 px, but left01\.jpg is 640 x 480"):
        calibrate([*photos[:3], small, *photos[3:]], tmp_path / "out.json")


def test_bad_board_is_refused(left, tmp_path):
    with pytest.raises(ScanflowError, match="board.square_m"):
        calibrate(left[0], tmp_path / "out.json", board={"cols": 9, "rows": 6, "square_m": -0.025})
    with pytest.raises(ScanflowError, match="board"):
        calibrate(left[0], tmp_path / "out.json", board={"cols": 9.5, "rows": 6, "square_m": 0.025})


def test_given_intrinsics_are_written_in_the_same_form(shared_data, tmp_path):
    ref = reference(shared_data("opencv_chessboard_stereo"))
    given = {
        "width": 640,
        "height": 480,
        "fx": ref["fx"],
        "fy": ref["fy"],
        "cx": ref["cx"],
        "cy": ref["cy"],
        "dist": ref["dist"].tolist(),
    }
    out = tmp_path / "given.json"
    intrinsics.given_intrinsics(given, str(out), source_file="left_intrinsics.yml")
    data = json.loads(out.read_text())
    assert data["source"] == "given" and data["rms_px"] is None and data["model"] == "FULL_OPENCV"
    assert data["used"] == 0 and data["not_found"] == [] and data["given_file"] == "left_intrinsics.yml"
    cam = Camera.from_dict(data)
    assert (cam.fx, cam.cy, cam.dist) == (ref["fx"], ref["cy"], ref["dist"].tolist())
    # the command line's --given reads the same form back and writes the same file
    cam_file = tmp_path / "camera.json"
    cam_file.write_text(json.dumps(cam.to_dict()))
    out2 = tmp_path / "given2.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--given", str(cam_file), "--out-intrinsics", str(out2)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert {k: v for k, v in json.loads(out2.read_text()).items() if k != "given_file"} == {
        k: v for k, v in data.items() if k != "given_file"
    }
    with pytest.raises(ScanflowError, match="fy"):
        intrinsics.given_intrinsics(
            {k: v for k, v in given.items() if k != "fy"}, str(tmp_path / "bad.json"), source_file="cam.yml"
        )
    with pytest.raises(ScanflowError, match="cam.yml: intrinsics: .*focal lengths must be positive"):
        intrinsics.given_intrinsics(dict(given, fx=-1.0), str(tmp_path / "bad.json"), source_file="cam.yml")


def test_simulated_photos_give_the_true_camera(tmp_path):
    photos = sorted((TINY / "raw" / "calibration" / "intrinsics").glob("*.jpg"))
    truth_file = TINY / "truth" / "cameras.json"
    if not photos or not truth_file.exists():
        pytest.skip(
            f"simulated intrinsic photos not found in {TINY / 'raw/calibration/intrinsics'}: generate them with "
            "`cd /work/main && .venv/bin/snakemake --configfile config/sites/tiny.yaml --cores 2 -q`"
        )
    truth = Camera.from_dict(json.loads(truth_file.read_text())["day1"]["intrinsics"])
    data = calibrate(photos, tmp_path / "out.json", board={"cols": 9, "rows": 6, "square_m": 0.08})
    msg = f"rms {data['rms_px']:.3f} px; " + "  ".join(
        f"{k} {data[k]:.2f} (true {getattr(truth, k):.2f})" for k in ("fx", "fy", "cx", "cy")
    ) + f"; dist {np.round(data['dist'], 4).tolist()} (true {truth.dist})"  # fmt: skip
    print(msg)
    assert data["used"] == len(photos) == 12 and data["not_found"] == [], msg
    assert (data["width"], data["height"]) == (truth.width, truth.height)
    assert data["rms_px"] <= 0.5, msg
    assert abs(data["fx"] / truth.fx - 1) <= 0.01 and abs(data["fy"] / truth.fy - 1) <= 0.01, msg
    # The principal point of 12 small photos is known to about 1 px (the fit's own standard error):
    # held to 3 standard errors, and to 1 % of the image width.
    for key in ("cx", "cy"):
        err = abs(data[key] - getattr(truth, key))
        assert (
            err <= 3 * data["std_px"][key] and err <= 0.01 * truth.width
        ), f"{key}: {err:.2f} px off, std {data['std_px'][key]:.2f} px; {msg}"
