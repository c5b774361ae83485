"""The cocalibrate stage and scanflow.board_fit on the simulated calibration captures (tiny, demo).

The accuracy tests give the stage the TRUE intrinsics (written to a JSON file, the stage reads it as
it reads the intrinsics stage's output): they test this stage alone. A principal point off by p px
turns the camera by p / f rad, and no extrinsic calibration can tell that apart from a real rotation,
so with estimated intrinsics the rotation error is the intrinsics stage's (see the last test). The
truth is otherwise used only for the comparison. tiny is generated up to its imports when missing; the
demo tests run when results/demo exists (make demo).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scanflow import se3
from scanflow.board_fit import fit_board, fit_board_file
from scanflow.camera import Camera
from scanflow.errors import ScanflowError
from scanflow.scanfile import read_scan

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "cocalibrate.py"
RESULTS = REPO / "results"
BOARD = {"cols": 9, "rows": 6, "square_m": 0.08}

_spec = importlib.util.spec_from_file_location("stage_cocalibrate", SCRIPT)
cc = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = cc  # dataclasses look their module up
_spec.loader.exec_module(cc)


# -- the data ---------------------------------------------------------------------------------------


class Site:
    """One simulated site's calibration captures and their truth."""

    def __init__(self, name: str):
        self.name = name
        self.root = RESULTS / name
        self.cameras = json.loads((self.root / "truth" / "cameras.json").read_text())
        self.calibration = json.loads((self.root / "truth" / "calibration.json").read_text())
        self.days = [d for d in json.loads((self.root / "truth" / "scenario.json").read_text())["calibration"]]

    def captures(self, day: str) -> list[dict]:
        out = []
        for cid, truth in self.calibration[day].items():
            summary = json.loads((self.root / "import" / "photos" / f"{cid}.json").read_text())
            out.append(
                {
                    "id": cid,
                    "scan": str(self.root / "import" / "calibration" / f"{cid}.ply"),
                    "photo": str(self.root / "raw" / summary["photos"][0]["file"]),
                    "angle": float(summary["photos"][0]["head_angle_rad"]),
                    "truth": truth,
                }
            )
        return out

    def true_corners_scan(self, truth: dict) -> np.ndarray:
        return se3.transform_points(se3.inverse(np.array(truth["T_site_scan"])), np.array(truth["corners_site"]))

    def T_true(self, day: str) -> np.ndarray:
        return np.array(self.cameras[day]["T_scan_camera"])

    def true_intrinsics(self, folder: Path, day: str) -> Path:
        path = folder / f"{self.name}-{day}-intrinsics.json"
        path.write_text(json.dumps(self.cameras[day]["intrinsics"]))
        return path


def _errors(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(mm, degrees)."""
    t, r = se3.pose_error(T, T_true)
    return t * 1e3, float(np.degrees(r))


@pytest.fixture(scope="module")
def tiny(tiny_imported) -> Site:
    """results/tiny/ up to its imports (tests/conftest.py), generated when missing."""
    return Site("tiny")


@pytest.fixture(scope="module")
def demo() -> Site:
    root = RESULTS / "demo"
    if (
        not (root / "truth" / "calibration.json").exists()
        or not (root / "import" / "calibration").is_dir()
        or not (root / "import" / "photos").is_dir()
    ):
        pytest.skip("results/demo has no imported calibration captures: run `make demo` first")
    return Site("demo")


def _measure(site: Site, folder: Path) -> dict:
    """Every capture of the site measured with the true intrinsics: {day: [(capture, Capture)]}."""
    out = {}
    for day in site.days:
        camera = Camera.from_dict(json.loads(site.true_intrinsics(folder, day).read_text()))
        out[day] = [
            (c, cc.measure_capture(c["scan"], c["photo"], c["angle"], c["id"], camera, BOARD))
            for c in site.captures(day)
        ]
    return out


@pytest.fixture(scope="module")
def demo_measured(demo, tmp_path_factory):
    return _measure(demo, tmp_path_factory.mktemp("demo"))


@pytest.fixture(scope="module")
def tiny_measured(tiny, tmp_path_factory):
    return _measure(tiny, tmp_path_factory.mktemp("tiny"))


def _camera(site: Site, day: str) -> Camera:
    return Camera.from_dict(site.cameras[day]["intrinsics"])


# -- the board's corners ----------------------------------------------------------------------------


def _check_corners(site: Site, measured: dict):
    for day, caps in measured.items():
        for c, m in caps:
            assert m.usable, f"{c['id']}: {m.entry}"
            err = np.linalg.norm(m.corners - site.true_corners_scan(c["truth"]), axis=1)
            px = np.linalg.norm(m.uv - np.array(c["truth"]["corners_px"]), axis=1)
            print(f"{site.name} {c['id']}: scan corners {err.mean() * 1e3:.3f} mm mean, {err.max() * 1e3:.3f} mm max; "
                  f"photo corners {px.mean():.3f} px mean, {px.max():.3f} px max")  # fmt: skip
            # Same order as the truth in both (the canonical order), and close.
            assert err.max() < 0.003
            assert px.max() < 1.0


def test_board_corners_tiny(tiny, tiny_measured):
    _check_corners(tiny, tiny_measured)


def test_board_corners_demo(demo, demo_measured):
    _check_corners(demo, demo_measured)


def test_tilted_scanner_finds_the_board(tiny):
    """The scanner tilted 25 degrees about y (imperial-hall): the floor and the walls become oblique
    planes, the board must still be found, with its corners in the same order (demo if present)."""
    demo_there = (RESULTS / "demo" / "import" / "calibration").is_dir() and (
        RESULTS / "demo" / "truth" / "calibration.json"
    ).exists()
    site = Site("demo") if demo_there else tiny
    R = se3.from_axis_angle([0, 1, 0], np.radians(25.0))
    for c in site.captures(site.days[0])[:2]:
        scan = read_scan(c["scan"])
        fit = fit_board(
            se3.transform_points(R, scan.xyz),
            scan.reflectance,
            9,
            6,
            0.08,
            row=scan.row,
            column=scan.column,
            source=c["scan"],
        )
        err = np.linalg.norm(fit.corners - se3.transform_points(R, site.true_corners_scan(c["truth"])), axis=1)
        print(
            f"tilted {site.name} {c['id']}: corners {err.mean() * 1e3:.3f} mm mean, {err.max() * 1e3:.3f} mm max (RANSAC plane {fit.plane_index})"
        )
        assert err.max() < 0.003


# -- the extrinsic ----------------------------------------------------------------------------------


def test_cli_per_day_tiny(tiny, tmp_path):
    day = tiny.days[0]
    caps = tiny.captures(day)
    out = tmp_path / "out" / f"{day}.json"
    cmd = [sys.executable, str(SCRIPT), "--captures", *[c["scan"] for c in caps], "--photos", *[c["photo"] for c in caps],
           "--head-angles", *[repr(c["angle"]) for c in caps], "--ids", *[c["id"] for c in caps],
           "--intrinsics", str(tiny.true_intrinsics(tmp_path, day)), "--board", "9", "6", "0.08", "--day", day,
           "--out-extrinsic", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    assert set(res) >= {"day", "T_scan_camera", "reprojection_px", "captures_used", "captures", "method"}
    assert res["day"] == day and res["captures_used"] == len(caps)
    for e in res["captures"]:
        assert e["found_in_scan"] and e["found_in_photo"] and e["used"] and e["pnp_inliers"] == 54
        assert set(e["reprojection_px"]) == {"mean", "max"}
    mm, deg = _errors(se3.from_rows(res["T_scan_camera"]), tiny.T_true(day))
    print(f"tiny {day}: extrinsic {mm:.3f} mm, {deg:.4f} deg; reprojection mean {res['reprojection_px']['mean']:.3f} px, "
          f"max {res['reprojection_px']['max']:.3f} px")  # fmt: skip
    assert mm < 2.0 and deg < 0.05


def test_per_day_demo(demo, demo_measured):
    for day, caps in demo_measured.items():
        T, stats, used = cc.solve([m for _, m in caps], _camera(demo, day), day)
        mm, deg = _errors(T, demo.T_true(day))
        print(f"demo {day}: extrinsic {mm:.3f} mm, {deg:.4f} deg; reprojection mean {stats['mean']:.3f} px, max {stats['max']:.3f} px; "
              f"own transforms over all captures: {[round(m.entry['reprojection_px']['mean'], 3) for _, m in caps]} px")  # fmt: skip
        assert len(used) == len(caps)
        assert mm < 2.0 and deg < 0.05
        assert stats["mean"] <= 0.5


def test_single_calibration_is_worse_than_per_day(demo, demo_measured):
    """One calibration for all days against each day's own: the camera is remounted each morning."""
    days = list(demo_measured)
    assert len(days) >= 2
    every = [m for d in days for _, m in demo_measured[d]]
    T_all, stats_all, _ = cc.solve(every, _camera(demo, days[0]), "all", reject_px=1e9)
    for day in days:
        T_day, stats_day, _ = cc.solve([m for _, m in demo_measured[day]], _camera(demo, day), day)
        day_mm, day_deg = _errors(T_day, demo.T_true(day))
        all_mm, all_deg = _errors(T_all, demo.T_true(day))
        print(f"demo {day}: per-day {day_mm:.3f} mm {day_deg:.4f} deg ({stats_day['mean']:.3f} px); "
              f"single {all_mm:.3f} mm {all_deg:.4f} deg ({stats_all['mean']:.3f} px over all days)")  # fmt: skip
        assert all_mm > 3 * day_mm + 1.0 or all_deg > 3 * day_deg + 0.05
    assert stats_all["mean"] > 3 * max(
        cc.solve([m for _, m in demo_measured[d]], _camera(demo, d), d)[1]["mean"] for d in days
    )


def test_capture_without_board_is_listed_not_found(tiny, tmp_path):
    """A survey scan given as a capture: not found in the scan, skipped; the other capture calibrates."""
    day = tiny.days[0]
    caps = tiny.captures(day)
    fake = str(tiny.root / "import" / "scan000.ply")
    out = tmp_path / "e.json"
    cc.cocalibrate(
        [caps[0]["scan"], fake], [caps[0]["photo"], caps[1]["photo"]], [caps[0]["angle"], caps[1]["angle"]],
        [caps[0]["id"], "fake"], str(tiny.true_intrinsics(tmp_path, day)), BOARD, day, str(out),
    )  # fmt: skip
    res = json.loads(out.read_text())
    good, bad = res["captures"]
    assert good["found_in_scan"] and good["used"]
    assert bad["id"] == "fake" and not bad["found_in_scan"] and bad["found_in_photo"] and not bad["used"]
    assert bad["reprojection_px"] is None and "why_skipped" in bad
    assert res["captures_used"] == 1
    mm, deg = _errors(se3.from_rows(res["T_scan_camera"]), tiny.T_true(day))
    print(f"tiny {day} from one capture: {mm:.3f} mm, {deg:.4f} deg")
    with pytest.raises(ScanflowError, match="no 9 x 6 chessboard") as e:
        fit_board_file(fake, 9, 6, 0.08)
    assert "scan000.ply" in str(e.value)


def test_nothing_usable_names_the_day(tiny, tmp_path):
    day = tiny.days[0]
    fake = str(tiny.root / "import" / "scan000.ply")
    summary = json.loads((tiny.root / "import" / "photos" / "scan000.json").read_text())
    photo = str(tiny.root / "raw" / summary["photos"][0]["file"])
    out = tmp_path / "out" / "e.json"
    cmd = [sys.executable, str(SCRIPT), "--captures", fake, "--photos", photo, "--head-angles", "0.0", "--ids", "fake",
           "--intrinsics", str(tiny.true_intrinsics(tmp_path, day)), "--board", "9", "6", "0.08", "--day", day,
           "--out-extrinsic", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if " ERROR " in line]
    assert len(errors) == 1 and f"{day}: no usable calibration capture" in errors[0] and "Traceback" not in proc.stderr
    assert not out.exists()
    with pytest.raises(ScanflowError, match=day):
        cc.cocalibrate([fake], [photo], [0.0], ["fake"], str(tiny.true_intrinsics(tmp_path, day)), BOARD, day, str(out))


def test_with_estimated_intrinsics(demo, demo_measured):
    """With the intrinsics stage's output (when the workflow made it): a sanity bound only, the
    rotation error follows the estimated principal point (see the module's doc)."""
    path = demo.root / "camera" / "intrinsics.json"
    if not path.exists():
        pytest.skip("results/demo/camera/intrinsics.json not made yet")
    camera = Camera.from_dict(json.loads(path.read_text()))
    true = _camera(demo, demo.days[0])
    dc = np.hypot(camera.cx - true.cx, camera.cy - true.cy)
    for day in demo.days:
        caps = [
            cc.measure_capture(c["scan"], c["photo"], c["angle"], c["id"], camera, BOARD, board_fit=m.fit)
            for c, m in demo_measured[day]
        ]
        T, stats, _ = cc.solve(caps, camera, day)
        mm, deg = _errors(T, demo.T_true(day))
        print(f"demo {day} with estimated intrinsics (principal point {dc:.2f} px off = {np.degrees(dc / true.fx):.3f} deg): "
              f"{mm:.3f} mm, {deg:.4f} deg, reprojection mean {stats['mean']:.3f} px")  # fmt: skip
        assert mm < 10.0 and deg < 0.1 + np.degrees(dc / true.fx) * 1.5
