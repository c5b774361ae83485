"""The colour stage: occlusion-aware colouring checked against the simulator's truth, the two
visibility methods against each other and against brute force, exposure gains, the real PJLab
lidar + photo pair, the PJLab calibration readers and bad inputs."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from scanflow import se3
from scanflow import visibility as vis
from scanflow.camera import Camera
from scanflow.errors import DriverError, ScanflowError
from scanflow.scanfile import read_scan, write_scan

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "colour.py"
_spec = importlib.util.spec_from_file_location("scanflow_stage_colour", SCRIPT)  # stages/ is not a package
colour = sys.modules["scanflow_stage_colour"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(colour)
colour_scan, load_camera, load_extrinsic = colour.colour_scan, colour.load_camera, colour.load_extrinsic
load_photo_list, uncoloured_mask = colour.load_photo_list, colour.uncoloured_mask
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))


# -- the simulated site: the demo if the lead's run made it, else tiny (generated if needed) ---------


def _complete(results: Path) -> bool:
    return (results / "report" / "metrics.json").is_file() and (results / "truth" / "colour").is_dir()


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    for name in ("demo", "tiny"):
        results = REPO / "results" / name
        if _complete(results):
            break
    else:
        work = tmp_path_factory.mktemp("tiny")
        cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(work), "--configfile",
               str(REPO / "config" / "sites" / "tiny.yaml"), "--cores", "2", "-q"]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
        results = work / "results" / "tiny"
    scenario = json.loads((results / "truth" / "scenario.json").read_text())
    # The scan with the most occlusion: the demo's atrium (columns, chandelier, tripod), or the tiny
    # room's second position (column and tripod between it and the walls).
    scan_id = {"demo": "scan000", "tiny": "scan001"}[results.name]
    day = next(d for d, scans in scenario["days"].items() if scan_id in scans)
    photos, angles = load_photo_list(results / "import" / "photos" / f"{scan_id}.json", photo_dir=results / "raw")
    truth = np.load(results / "truth" / "colour" / f"{scan_id}.npz")
    return SimpleNamespace(
        results=results, scan_id=scan_id, day=day, scan=results / "import" / f"{scan_id}.ply",
        photos=photos, angles=angles,
        camera=load_camera(results / "truth" / "cameras.json", day),
        T0=load_extrinsic(results / "truth" / "cameras.json", day),
        visible=np.unpackbits(truth["visible"], axis=1)[:, : len(photos)].astype(bool),
        rgb=truth["rgb"],
    )  # fmt: skip


def _run(site, out: Path, **kw) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary = colour_scan(str(site.scan), site.photos, site.angles, site.camera, site.T0,
                          str(out / "s.ply"), str(out / "s.npz"), str(out / "s.json"), **kw)  # fmt: skip
    choice = np.load(out / "s.npz")
    return {"summary": summary, "choice": choice, "scan": read_scan(out / "s.ply"), "out": out}


@pytest.fixture(scope="module")
def runs(site, tmp_path_factory):
    base = tmp_path_factory.mktemp("colour")
    return {m: _run(site, base / m, method=m, threads=2) for m in ("kdtree", "embree")}


def _wrong_fraction(photo: np.ndarray, visible: np.ndarray) -> float:
    """Coloured points whose photo cannot see them by the truth."""
    c = photo >= 0
    return float((~visible[np.flatnonzero(c), photo[c].astype(np.int64)]).mean())


@pytest.mark.parametrize("method", ["kdtree", "embree"])
def test_colours_only_from_photos_that_see_the_point(site, runs, method):
    r = runs[method]
    with_test = _wrong_fraction(r["choice"]["photo"], site.visible)
    without_test = _wrong_fraction(r["choice"]["photo_without_test"], site.visible)
    seen = site.visible.any(axis=1)
    coverage = float(((r["choice"]["photo"] >= 0) & seen).sum() / seen.sum())
    print(f"{site.results.name}/{site.scan_id} {method}: wrong colour {100 * with_test:.3f} % with the test, "
          f"{100 * without_test:.3f} % without; coverage of visible {100 * coverage:.2f} %; "
          f"{r['summary']['tests']} tests, {r['summary']['tests_per_second']:.3g}/s")  # fmt: skip
    assert with_test <= 0.005
    assert coverage >= 0.95
    assert without_test > 2 * with_test and without_test > 0.0005


def test_the_two_methods_agree(site, runs):
    a, b = runs["kdtree"]["choice"], runs["embree"]["choice"]
    cand = np.unpackbits(a["candidates"], axis=1).astype(bool)
    assert np.array_equal(cand, np.unpackbits(b["candidates"], axis=1).astype(bool))
    va, vb = (np.unpackbits(x["visible"], axis=1).astype(bool) for x in (a, b))
    agree = float((va == vb)[cand].mean())
    hidden_a, hidden_b = cand & ~va, cand & ~vb
    jaccard = (hidden_a & hidden_b).sum() / max((hidden_a | hidden_b).sum(), 1)
    rate = {m: runs[m]["summary"]["tests_per_second"] for m in runs}
    print(
        f"agreement {100 * agree:.2f} % of {cand.sum()} pairs in view; hidden sets overlap {100 * jaccard:.0f} %; tests/s {rate}"
    )
    assert agree >= 0.98
    assert float((a["photo"] == b["photo"]).mean()) >= 0.98


def test_outputs_mark_the_uncoloured_points(site, runs):
    r = runs["kdtree"]
    s, summary, photo = r["scan"], r["summary"], r["choice"]["photo"]
    original = read_scan(site.scan)
    assert np.array_equal(s.xyz, original.xyz) and np.array_equal(s.row, original.row)
    assert s.fields == original.fields + ["rgb"]
    none = photo < 0
    assert np.array_equal(uncoloured_mask(s), none)
    assert (s.rgb[none] == 0).all() and s.meta["colour"]["uncoloured_points"] == int(none.sum())
    assert photo.dtype == np.int16 and r["choice"]["photo_without_test"].dtype == np.int16
    assert summary["points"] == len(s) == summary["coloured"] + summary["seen_by_no_photo"]
    assert summary["seen_by_no_photo"] == summary["hidden"] + summary["outside_photos"]
    assert summary["hidden_pairs"] >= summary["hidden"] > 0
    assert summary["coloured_from_photo"] == np.bincount(photo[~none], minlength=len(site.photos)).tolist()
    for key in (
        "points",
        "coloured",
        "hidden",
        "seen_by_no_photo",
        "stage_seconds",
        "tests_per_second",
        "photos",
        "method",
        "gains",
    ):
        assert key in summary
    assert json.loads((r["out"] / "s.json").read_text()) == summary
    # The colours are the surfaces' (the photos shade the albedo by 0.55 + 0.45 cos(incidence)).
    c = ~none
    got, albedo = s.rgb[c].astype(float), site.rgb[c].astype(float)
    ratio = np.median((got.sum(axis=1) + 1) / (albedo.sum(axis=1) + 1))
    assert 0.7 < ratio < 1.05
    assert min(np.corrcoef(got[:, i], albedo[:, i])[0, 1] for i in range(3)) > 0.85


def test_exposure_differences_are_compensated(site, runs, tmp_path):
    import cv2

    factors = [1.0, 0.8, 1.15, 0.9, 1.0, 0.75][: len(site.photos)] + [1.0] * max(0, len(site.photos) - 6)
    photos = []
    for k, (path, f) in enumerate(zip(site.photos, factors)):
        image = cv2.imread(path).astype(np.float32) * f
        photos.append(str(tmp_path / f"p{k}.png"))  # lossless, so the only change is the exposure
        cv2.imwrite(photos[-1], np.clip(np.rint(image), 0, 255).astype(np.uint8))
    out = tmp_path / "out"
    summary = colour_scan(str(site.scan), photos, site.angles, site.camera, site.T0,
                          str(out / "s.ply"), str(out / "s.npz"), str(out / "s.json"), method="kdtree")  # fmt: skip
    base = np.array(runs["kdtree"]["summary"]["gains"])  # the photos' own small differences
    gains = np.array(summary["gains"]) / base
    print("applied", factors, "estimated", gains.mean(axis=1).round(3).tolist())
    assert np.allclose(gains, np.array(factors)[:, None], rtol=0.03)
    got = read_scan(out / "s.ply").rgb.astype(float)
    ref = runs["kdtree"]["scan"].rgb.astype(float)
    both = (np.load(out / "s.npz")["photo"] >= 0) & (runs["kdtree"]["choice"]["photo"] >= 0)
    unsaturated = (ref[both] < 180).all(axis=1)  # 1.15 x brighter clips above 222
    assert np.median(np.abs(got[both][unsaturated] - ref[both][unsaturated])) <= 2.0


def test_without_the_test_every_framed_point_is_coloured(site, runs, tmp_path):
    r = _run(site, tmp_path / "none", use_test=False)
    assert r["summary"]["hidden"] == 0 and r["summary"]["tests_per_second"] is None
    assert np.array_equal(r["choice"]["photo"], r["choice"]["photo_without_test"])
    assert np.array_equal(r["choice"]["photo_without_test"], runs["kdtree"]["choice"]["photo_without_test"])


def test_command_line_runs_the_stage(site, tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, str(SCRIPT), str(site.scan), "--photo-list", str(site.results / "import" / "photos" / f"{site.scan_id}.json"),
           "--photo-dir", str(site.results / "raw"), "--camera", str(site.results / "truth" / "cameras.json"),
           "--extrinsic", str(site.results / "truth" / "cameras.json"), "--day", site.day, "--method", "kdtree",
           "--out-scan", str(out / "s.ply"), "--out-choice", str(out / "s.npz"), "--out-summary", str(out / "s.json")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "s.json").read_text())
    assert summary["method"] == "kdtree" and summary["photos"] == len(site.photos) and summary["coloured"] > 0
    assert "coloured" in proc.stderr


def test_snakemake_route_reads_the_undistort_stage_files(site, tmp_path):
    # The undistort stage's list: {camera: PINHOLE, photos: [{file, source, head_angle_rad}]} beside a folder of JPEGs.
    folder = tmp_path / "undistorted"
    folder.mkdir()
    entries = []
    for k, (path, angle) in enumerate(zip(site.photos, site.angles)):
        name = f"{site.scan_id}_u{k}.jpg"
        (folder / name).write_bytes(Path(path).read_bytes())
        entries.append({"file": name, "source": Path(path).name, "head_angle_rad": angle})
    pinhole = _pinhole(site)
    (tmp_path / "undistort.json").write_text(json.dumps({"camera": pinhole, "photos": entries}))
    (tmp_path / "ext.json").write_text(json.dumps({"T_scan_camera": site.T0}))
    smk = SimpleNamespace(
        input=SimpleNamespace(scan=str(site.scan), photos=[str(folder)], camera=str(tmp_path / "undistort.json"), extrinsic=str(tmp_path / "ext.json")),
        params=SimpleNamespace(method="embree", t_factor=1.0, margin_m=0.05),
        output=SimpleNamespace(scan="o.ply", choice="o.npz", summary="o.json"),
        threads=2,
    )  # fmt: skip
    kw = colour._from_snakemake(smk)
    assert kw["photos"] == [str(folder / e["file"]) for e in entries] and kw["head_angles"] == site.angles
    assert kw["camera"] == pinhole and kw["threads"] == 2 and kw["method"] == "embree"
    assert np.allclose(kw["T_scan_camera0"], site.T0)
    # Files given one by one, in another order: matched by name.
    smk.input.photos = [str(folder / e["file"]) for e in reversed(entries)]
    assert colour._from_snakemake(smk)["photos"] == kw["photos"]
    assert colour.camera_from_dict(pinhole).dist == [0.0] * 5


def _pinhole(site) -> dict:
    """The site camera's pinhole part, as the undistort stage writes it."""
    cam = Camera.from_dict(site.camera)
    return {"model": "PINHOLE", "width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}


@pytest.mark.parametrize(
    "change, field",
    [
        ({"fx": -1297.3}, "fx"),
        ({"fy": 0.0}, "fy"),
        ({"width": 0}, "width"),
        ({"cx": float("nan")}, "cx"),
        ({"model": "FISHEYE"}, "model"),
        ({"dist": [0.1, 0.0]}, "dist"),
    ],
)
def test_bad_camera_names_the_field(site, tmp_path, change, field):
    d = _pinhole(site)
    d.update(change)
    with pytest.raises(ScanflowError) as err:
        colour_scan(
            str(site.scan),
            site.photos,
            site.angles,
            d,
            site.T0,
            str(tmp_path / "s.ply"),
            str(tmp_path / "s.npz"),
            str(tmp_path / "s.json"),
        )
    assert err.value.where == field and field in str(err.value)
    assert not list(tmp_path.iterdir())


def test_bad_camera_on_the_command_line_is_one_line_and_no_output(site, tmp_path):
    cam = dict(site.camera)
    cam["params"] = [-abs(cam["params"][0])] + cam["params"][1:]
    cam["fx"] = cam["params"][0]
    (tmp_path / "cam.json").write_text(json.dumps({"camera": cam}))
    out = tmp_path / "out"
    cmd = [sys.executable, str(SCRIPT), str(site.scan), "--photo-list", str(site.results / "import" / "photos" / f"{site.scan_id}.json"),
           "--photo-dir", str(site.results / "raw"), "--camera", str(tmp_path / "cam.json"),
           "--extrinsic", str(site.results / "truth" / "cameras.json"), "--day", site.day,
           "--out-scan", str(out / "s.ply"), "--out-choice", str(out / "s.npz"), "--out-summary", str(out / "s.json")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "cam.json" in errors[0] and "fx" in errors[0] and "positive" in errors[0]
    assert "Traceback" not in proc.stderr and not out.exists()


def test_other_bad_inputs(site, tmp_path):
    outs = [str(tmp_path / n) for n in ("s.ply", "s.npz", "s.json")]
    with pytest.raises(ScanflowError, match="T_scan_camera"):
        colour_scan(str(site.scan), site.photos, site.angles, site.camera, np.eye(4)[:2].tolist(), *outs)
    with pytest.raises(ScanflowError, match="one angle per photo"):
        colour_scan(str(site.scan), site.photos, site.angles[:-1], site.camera, site.T0, *outs)
    with pytest.raises(ScanflowError, match="unknown visibility method"):
        colour_scan(str(site.scan), site.photos, site.angles, site.camera, site.T0, *outs, method="zbuffer")
    with pytest.raises(DriverError, match="photo not found"):
        colour_scan(
            str(site.scan), [str(tmp_path / "nope.jpg")] + site.photos[1:], site.angles, site.camera, site.T0, *outs
        )
    small = tmp_path / "small.png"
    import cv2

    cv2.imwrite(str(small), np.zeros((10, 20, 3), np.uint8))
    with pytest.raises(ScanflowError, match="the photo is 20 x 10 px"):
        colour_scan(str(site.scan), [str(small)] + site.photos[1:], site.angles, site.camera, site.T0, *outs)
    two_days = tmp_path / "cameras.json"
    two_days.write_text(json.dumps({"day1": {"intrinsics": site.camera}, "day2": {"intrinsics": site.camera}}))
    with pytest.raises(ScanflowError, match="several days"):
        load_camera(two_days)
    assert load_camera(two_days, "day2") == site.camera


# -- the visibility tests themselves ----------------------------------------------------------------


def test_point_test_equals_brute_force():
    rng = np.random.default_rng(1)
    wall = np.column_stack([rng.uniform(-2, 2, 3000), rng.uniform(-1.5, 1.5, 3000), 5 + rng.normal(0, 0.01, 3000)])
    clutter = np.column_stack([rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500), rng.uniform(0.5, 4.5, 500)])
    v = np.concatenate([wall, clutter])
    margins = rng.uniform(0.02, 0.1, len(v))
    rho = np.linalg.norm(v, axis=1)
    f = (v / rho[:, None]) @ v.T  # foot of every O on the ray to every P
    perp2 = (rho**2)[None, :] - f**2  # |P-O|^2 - ((P-O).(P-C))^2 / |P-C|^2 with C at the origin
    for alpha in (0.005, 0.02, 0.1):
        brute = ((f > 0) & (f < (rho - margins)[:, None]) & (perp2 < (alpha * f) ** 2)).any(axis=1)
        got = vis.hidden_by_points(v, np.arange(len(v)), margins, alpha)
        assert np.array_equal(got, brute) and 0 < brute.sum() < len(v)


def test_both_methods_on_a_wall_behind_a_post():
    # A scanner grid over a wall 4 m away with a post 1.5 m in front of it; a camera 0.3 m to the side.
    step = np.radians(0.3)
    el, az = np.meshgrid(np.arange(-20, 21) * step, np.arange(-40, 41) * step, indexing="ij")
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    row, col = np.meshgrid(np.arange(41), np.arange(81), indexing="ij")
    r = 4.0 / dirs[:, 0]
    post = np.abs(col.ravel() - 40) <= 4  # 9 columns: +-1.2 deg
    r[post] = 1.5 / dirs[post, 0]
    xyz = dirs * r[:, None]
    surf = vis.ScanSurface(xyz, row.ravel(), col.ravel())
    assert abs(surf.spacing - step) < 1e-9 and not surf.wrap
    C = np.array([0.0, 0.3, 0.0])
    normals = surf.normals(np.arange(len(xyz)))
    assert np.allclose(normals[~post][:, 0], -1.0, atol=1e-6)
    margins = vis.along_ray_margins(xyz, normals, C, surf.spacing, 0.05)
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera looking along +x
    a = vis.hidden_by_points((xyz - C) @ R, np.arange(len(xyz)), margins, surf.spacing)
    vertices, triangles = surf.mesh()
    b = vis.SurfaceScene(vertices, triangles, threads=1).hidden(C, xyz, margins)
    # Truth: the wall points whose ray from C crosses the post's plane x = 1.5 within its width.
    t = (1.5 - C[0]) / (xyz[:, 0] - C[0])
    y_at_post = C[1] + t * (xyz[:, 1] - C[1])
    half_width = 1.5 * np.tan(np.radians(1.35))  # the post's edge: half way to the next return
    truth = ~post & (np.abs(y_at_post) < half_width)
    for got in (a, b):
        assert not got[post].any()  # the post hides nothing of itself
        assert got[truth].mean() > 0.95 and got[~truth & ~post].mean() < 0.05
    assert (a == b).mean() > 0.98


# -- the real PJLab lidar + camera pair ------------------------------------------------------------------


@pytest.fixture
def pjlab(shared_data, tmp_path):
    from drivers import pcd, pjlab_calib

    folder = shared_data("pjlab_lidar_camera_pair")
    scan = tmp_path / "0.ply"
    write_scan(scan, pcd.read(folder / "0.pcd"))
    camera = pjlab_calib.read_intrinsics(folder / "center_camera-intrinsic.json", photo=folder / "0.png")
    extrinsic = pjlab_calib.read_extrinsic(folder / "top_center_lidar-to-center_camera-extrinsic.json")
    return SimpleNamespace(folder=folder, scan=scan, camera=camera, extrinsic=extrinsic)


@pytest.mark.parametrize("method", ["kdtree", "embree"])
def test_pjlab_cloud_coloured_from_its_photo(pjlab, tmp_path, method):
    out = tmp_path / method
    summary = colour_scan(str(pjlab.scan), [str(pjlab.folder / "0.png")], [0.0], pjlab.camera, pjlab.extrinsic["T_scan_camera"],
                          str(out / "s.ply"), str(out / "s.npz"), str(out / "s.json"), method=method)  # fmt: skip
    # Points in the field of view, counted independently: in front, projecting inside the 1920 x 1200 image.
    cloud = read_scan(pjlab.scan)
    _, inside = Camera.from_dict(pjlab.camera).project(
        se3.transform_points(np.array(pjlab.extrinsic["T_camera_lidar"]), cloud.xyz)
    )
    assert summary["tests"] == int(inside.sum()) and 9000 < inside.sum() < 11000
    share = summary["coloured"] / inside.sum()
    print(
        f"pjlab {method}: {summary['coloured']} of {inside.sum()} points in view coloured ({100 * share:.1f} %), {summary['hidden']} hidden"
    )
    assert share >= 0.90
    rgb = read_scan(out / "s.ply").rgb
    photo = np.load(out / "s.npz")["photo"]
    assert ((photo >= 0) <= inside).all() and rgb[photo >= 0].mean() > 40


def test_pjlab_intrinsics(pjlab):
    from drivers import pjlab_calib

    cam = pjlab.camera
    assert (cam["width"], cam["height"]) == (1920, 1200)  # the PNG's size; the JSON says 1080
    assert cam["source"] == {"file": "center_camera-intrinsic.json", "size_from": "0.png", "json_size": [1920, 1080]}
    assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"]) == (2109.75, 2071.72, 949.828, 576.237)
    assert np.allclose(
        cam["dist"], [-0.10814499855041504, 0.1386680006980896, -0.0037975700106471777, -0.004841269925236702, 0.0]
    )
    assert Camera.from_dict(cam).to_dict()["params"] == cam["params"]
    from_json = pjlab_calib.read_intrinsics(pjlab.folder / "center_camera-intrinsic.json")
    assert (from_json["width"], from_json["height"]) == (1920, 1080) and from_json["source"]["size_from"] == "json"


def test_pjlab_extrinsic(pjlab):
    T = np.array(pjlab.extrinsic["T_camera_lidar"])
    assert np.allclose(T[:3, 3], [-0.0322306, -0.352079, -0.574468]) and se3.is_rigid(T, tol=1e-9)
    assert np.allclose(
        T[:3, :3],
        [[0.0125908, -0.999895, -0.00713773], [0.0119283, 0.00728786, -0.999902], [0.99985, 0.0125045, 0.0120187]],
        atol=2e-5,
    )
    assert np.allclose(np.array(pjlab.extrinsic["T_scan_camera"]) @ T, np.eye(4), atol=1e-12)
    # The camera looks along the lidar's +x (forward), its centre about 0.58 m ahead and 0.35 m below.
    T_scan_camera = np.array(pjlab.extrinsic["T_scan_camera"])
    assert T_scan_camera[0, 2] > 0.999 and np.allclose(T_scan_camera[:3, 3], [0.579, -0.022, -0.345], atol=2e-3)


def test_pjlab_readers_refuse_damaged_files(tmp_path, shared_data):
    from drivers import pjlab_calib

    folder = shared_data("pjlab_lidar_camera_pair")
    data = json.loads((folder / "center_camera-intrinsic.json").read_text())
    data["center_camera-intrinsic"]["param"]["cam_K"]["data"][0][0] = -5.0
    bad = tmp_path / "intrinsic.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(DriverError, match="fx must be positive") as err:
        pjlab_calib.read_intrinsics(bad)
    assert "cam_K" in err.value.where
    data = json.loads((folder / "top_center_lidar-to-center_camera-extrinsic.json").read_text())
    data["top_center_lidar-to-center_camera-extrinsic"]["param"]["sensor_calib"]["data"][0][0] = 0.5
    bad.write_text(json.dumps(data))
    with pytest.raises(DriverError, match="not a rotation") as err:
        pjlab_calib.read_extrinsic(bad)
    assert "sensor_calib" in err.value.where
    bad.write_text(json.dumps({"something": {}}))
    with pytest.raises(DriverError, match="-extrinsic"):
        pjlab_calib.read_extrinsic(bad)


def test_kitti_style_calibration_colours_like_a_plain_projection(pjlab, tmp_path):
    """The PJLab pair's calibration written as a KITTI calib file (P2 = K [I | 0], R0_rect = I,
    Tr_velo_to_cam = T_camera_lidar; KITTI's rectified camera has no distortion), read by the KITTI
    drivers: every point the stage colours gets the photo's colour where the devkit's own formula
    x = P2 R0_rect Tr X puts it (bilinear, as OpenCV's remap samples), to within rounding. The colour stage
    sees the camera and T_scan_camera only through the drivers' output."""
    from drivers import camera_calib

    cam = pjlab.camera
    P2 = np.array([[cam["fx"], 0, cam["cx"], 0], [0, cam["fy"], cam["cy"], 0], [0, 0, 1, 0]])
    Tr = np.array(pjlab.extrinsic["T_camera_lidar"])[:3]
    calib = tmp_path / "000000.txt"
    calib.write_text("".join(f"{k}: {' '.join(f'{v:.12e}' for v in np.ravel(m))}\n"
                             for k, m in (("P2", P2), ("R0_rect", np.eye(3)), ("Tr_velo_to_cam", Tr))))  # fmt: skip
    photo = pjlab.folder / "0.png"
    camera = camera_calib.read_kitti_intrinsics(calib, photo)
    T_scan_camera = camera_calib.read_kitti_extrinsic(calib)["T_scan_camera"]
    out = tmp_path / "kitti"
    summary = colour_scan(str(pjlab.scan), [str(photo)], [0.0], camera, T_scan_camera, str(out / "s.ply"),
                          str(out / "s.npz"), str(out / "s.json"), method="embree")  # fmt: skip
    kept = np.load(out / "s.npz")["photo"] >= 0
    assert summary["coloured"] == int(kept.sum()) > 8000
    xyz = read_scan(pjlab.scan).xyz[kept]
    x = P2 @ np.eye(4) @ np.vstack([Tr, [0, 0, 0, 1]]) @ np.column_stack([xyz, np.ones(len(xyz))]).T
    u, v = (x[0] / x[2]).astype(np.float32), (x[1] / x[2]).astype(np.float32)
    image = cv2.cvtColor(cv2.imread(str(photo)), cv2.COLOR_BGR2RGB)
    # the image's last half pixel beyond the outer pixel centres takes the edge pixel (clamped), as in the stage
    plain = cv2.remap(image.astype(np.float32), u[:, None], v[:, None], cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE)[:, 0]  # fmt: skip
    got = read_scan(out / "s.ply").rgb[kept].astype(np.float32)
    assert summary["gains"] == [[1.0, 1.0, 1.0]]  # one photo: nothing to compensate
    assert np.abs(got - plain).max() <= 1.0  # the stage rounds its float colours to 8 bits
