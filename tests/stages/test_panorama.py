"""Panoramas: every projection's maps and round trips, the size rule, the files, and bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from scanflow import projections as proj
from scanflow.scan import Scan
from scanflow.scanfile import read_scan, write_scan

REPO = Path(__file__).resolve().parents[2]
DEMO_SCAN = REPO / "results" / "demo" / "import" / "scan000.ply"
NAMES = list(proj.PROJECTIONS)
STAGE = [sys.executable, str(REPO / "stages" / "panorama.py")]


def room_scan(step_deg=1.0, el_lo=-40.0, el_hi=60.0, tilt_deg=0.0, reflectance=True) -> Scan:
    """A scanner at (1, -0.5, 1.2) m in a 8 x 5 x 3 m box: a 360 x (el_lo..el_hi) grid of returns."""
    el = np.radians(np.arange(el_hi, el_lo - 1e-9, -step_deg))
    az = np.radians(np.arange(0.0, 360.0, step_deg))
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    if tilt_deg:  # a tilted scanner: its grid rotated about x, so its own elevations reach further
        t = math.radians(tilt_deg)
        R = np.array([[1, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])
        d = d @ R.T
    origin = np.array([1.0, -0.5, 1.2])
    lo, hi = np.array([-3.0, -2.5, 0.0]), np.array([5.0, 2.5, 3.0])
    with np.errstate(divide="ignore"):
        t_hit = np.where(d > 0, (hi - origin) / d, (lo - origin) / d)
    t_hit = np.where(np.isfinite(t_hit) & (t_hit > 0), t_hit, np.inf).min(axis=1)
    xyz = d * t_hit[:, None]
    p = xyz + origin
    checker = np.floor(p * 2).sum(axis=1) % 2  # 0.5 m squares on every wall
    refl = (0.2 + 0.6 * checker).astype(np.float32)
    rows, cols = np.meshgrid(np.arange(len(el)), np.arange(len(az)), indexing="ij")
    return Scan(
        xyz=xyz,
        reflectance=refl if reflectance else None,
        row=rows.ravel().astype(np.int32),
        column=cols.ravel().astype(np.int32),
        meta={"reflectance_range": [0.0, 1.0], "scan_id": "synthetic"} if reflectance else {"scan_id": "synthetic"},
    )


@pytest.fixture(scope="module")
def synthetic():
    return room_scan()


@pytest.fixture(scope="module")
def demo_reduced():
    if not DEMO_SCAN.exists():
        pytest.skip(f"demo scan {DEMO_SCAN} not found: run `make demo` (or the import stage) first")
    s = read_scan(DEMO_SCAN)
    keep = (s.row % 4 == 0) & (s.column % 4 == 0)  # every 4th row and column of the 401 x 1440 grid
    return Scan(xyz=s.xyz[keep], reflectance=s.reflectance[keep], row=s.row[keep] // 4, column=s.column[keep] // 4)


def panoramas_of(scan: Scan, tiles=3):
    angles = proj.spherical(scan.xyz)
    dom = proj.scan_domain(angles, scan.row, scan.column)
    out = {}
    for name in NAMES:
        p = proj.make_projection(
            name, dom["elevation_range"], pixels_per_radian=1 / dom["step"], tiles=tiles,
            z_range=dom["z_range"], r_ref=dom["r_ref"],
        )  # fmt: skip
        out[name] = proj.build_panorama(p, scan.xyz, scan.reflectance, angles=angles)
    return angles, dom, out


def assert_round_trip(angles, pano, label):
    """pixel -> point (via index) -> pixel: the point projects within 0.5 px of the pixel centre."""
    p = pano.projection
    rows, cols = np.nonzero(pano.index >= 0)
    k = pano.index[rows, cols]
    u, v = p.forward(angles[0][k], angles[1][k], angles[2][k])
    du, dv = p.pixel_offset(u, v, rows, cols)
    assert len(k) > 0.15 * pano.points_in, f"{label}: only {len(k)} filled pixels"
    # 0.5 is reached exactly by a point on a pixel border (floor(u + 0.5) puts it right/below)
    assert np.abs(du).max() <= 0.5 + 1e-9, f"{label}: u off by {np.abs(du).max():.4f} px"
    assert np.abs(dv).max() <= 0.5 + 1e-9, f"{label}: v off by {np.abs(dv).max():.4f} px"
    # and the pixel holds the nearest of the points that fall into it
    shown = p.inside(*angles) & (angles[2] > 0)
    a, e, r = (x[shown] for x in angles)
    rr, cc = p.pixel_of(*p.forward(a, e, r))
    nearest = np.full(p.width * p.height, np.inf)
    np.minimum.at(nearest, rr * p.width + cc, r)
    np.testing.assert_allclose(pano.range_m[rows, cols], nearest[rows * p.width + cols], rtol=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_synthetic(synthetic, name):
    angles, dom, panos = panoramas_of_cached(synthetic, "synthetic")
    assert_round_trip(angles, panos[name], f"synthetic {name}")


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_demo(demo_reduced, name):
    angles, dom, panos = panoramas_of_cached(demo_reduced, "demo")
    assert abs(math.degrees(dom["step"]) - 1.0) < 1e-6, "every 4th column of a 0.25 deg grid"
    assert_round_trip(angles, panos[name], f"demo {name}")
    if name == "equirectangular":  # one demo point per pixel: the grid itself
        assert panos[name].projection.width == 360 and panos[name].projection.height == 101
        assert panos[name].filled.mean() > 0.99


def test_round_trip_tilted_scanner():
    """A scanner tilted by 35 deg: the elevation range comes from the data, not from -40..60."""
    scan = room_scan(step_deg=2.0, tilt_deg=35.0)
    angles, dom, panos = panoramas_of(scan, tiles=4)
    lo, hi = np.degrees(dom["elevation_range"])
    assert lo < -60 and hi > 80
    for name, pano in panos.items():
        assert_round_trip(angles, pano, f"tilted {name}")
        limit = math.degrees(pano.projection.max_abs_elevation)
        shown = pano.points_in + pano.points_outside
        assert pano.points_outside == np.sum(np.abs(np.degrees(angles[1])) > limit) and shown == len(scan)


_CACHE: dict = {}


def panoramas_of_cached(scan, key):
    if key not in _CACHE:
        _CACHE[key] = panoramas_of(scan)
    return _CACHE[key]


@pytest.mark.parametrize("name", NAMES)
def test_inverse_of_forward(name):
    """inverse(forward(az, el)) == (az, el) to 1e-9 rad on a grid inside the domain (tile edges included)."""
    el_range = (math.radians(-40), math.radians(60))
    p = proj.make_projection(
        name, el_range, pixels_per_radian=100, tiles=3, params={"d": 1.0, "standard_parallel": math.radians(30)},
        z_range=(-1.5, 2.5), r_ref=3.0,
    )  # fmt: skip
    az = np.radians(np.linspace(-180, 180, 721))
    el = np.linspace(el_range[0], el_range[1], 201)
    A, E = (g.ravel() for g in np.meshgrid(az, el))
    R = None
    if p.needs_range:  # zaxis: heights inside its z range at ranges 1..12 m
        R = np.linspace(1.0, 12.0, A.size)
        keep = (R * np.sin(E) >= -1.5) & (R * np.sin(E) <= 2.5)
        A, E, R = A[keep], E[keep], R[keep]
    u, v = p.forward(A, E, R)
    assert np.all((u >= -0.5) & (u < p.width - 0.5 + 1e-9) & (v >= -0.5 - 1e-9) & (v <= p.height - 0.5 + 1e-9))
    a2, e2 = p.inverse(u, v, R)
    assert np.isfinite(a2).all() and np.isfinite(e2).all()
    assert np.abs(proj.wrap(a2 - A)).max() < 1e-9
    assert np.abs(e2 - E).max() < 1e-9
    # every pixel centre maps inside the domain or to NaN; the corners of the disk / fan are NaN
    vv, uu = np.mgrid[0 : p.height, 0 : p.width].astype(float)
    rr = np.full(uu.shape, 4.0) if p.needs_range else None
    a4, e4 = p.inverse(uu, vv, rr)
    ok = np.isfinite(e4)
    assert ok.mean() > 0.3 and np.isfinite(a4[ok]).all()
    assert e4[ok].min() >= el_range[0] - 1e-9 and e4[ok].max() <= el_range[1] + 1e-9
    if name in ("conic", "azimuthal"):
        assert not ok[0, 0] and not ok[0, -1]


@pytest.mark.parametrize("name", NAMES)
def test_meta_rebuilds_the_maps(name):
    el_range = (math.radians(-35), math.radians(55))
    p = proj.make_projection(name, el_range, height=300, tiles=4, z_range=(-1.0, 2.0), r_ref=2.5)
    q = proj.projection_from_meta(json.dumps(p.meta()))
    az, el = np.radians([-170.0, -30.0, 0.0, 45.0, 179.0]), np.radians([-30.0, 0.0, 10.0, 50.0, 20.0])
    rng = np.array([1.0, 2.0, 3.0, 2.5, 1.5])
    assert np.array_equal(np.stack(p.forward(az, el, rng)), np.stack(q.forward(az, el, rng)))
    assert (q.width, q.height, q.tiles, q.name) == (p.width, p.height, p.tiles, name)


@pytest.mark.parametrize("name", NAMES)
def test_size_follows_aspect_ratio(name):
    el_range = (math.radians(-40), math.radians(60))
    kw = dict(tiles=3, z_range=(-1.1, 5.9), r_ref=2.6)
    ratio = proj.make_projection(name, el_range, height=500, **kw).aspect()  # plane width / height of one tile
    n = 3 if proj.PROJECTIONS[name].tiled else 1
    for given in ({"height": 500}, {"width": 1800}, {"pixels_per_radian": 229.18}):
        p = proj.make_projection(name, el_range, **given, **kw)
        wt, h = p.width // n, p.height
        assert p.width % n == 0
        if p.periodic:  # W / (H - 1) = 2 pi c / y extent, within a pixel of rounding
            assert abs(wt - (h - 1) * ratio) <= 1.0 + ratio, (given, wt, h, ratio)
        else:  # (W_t - 1) / (H - 1) = x extent / y extent
            assert abs((wt - 1) - (h - 1) * ratio) <= 1.0 + ratio, (given, wt, h, ratio)
        if "height" in given:
            assert h == 500
        if "width" in given:
            assert p.width == 1800
    # 3DTK's equirectangular at 0.25 deg: 1440 x 401 for -40 .. 60 deg
    p = proj.make_projection("equirectangular", el_range, pixels_per_radian=1 / math.radians(0.25))
    assert (p.width, p.height) == (1440, 401)
    # both given: as given (the width a multiple of the tiles)
    p = proj.make_projection(name, el_range, width=1000, height=400, **kw)
    assert (p.width, p.height) == (1000 // n * n, 400)


def test_nearest_point_wins():
    xyz = np.array([[2.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 2.0, 1.0], [0.0, 0.0, 0.0]])
    p = proj.make_projection("equirectangular", (math.radians(-40), math.radians(60)), height=101)
    pano = proj.build_panorama(p, xyz, np.array([0.1, 0.2, 0.3, 0.4, 0.5], np.float32))
    assert pano.points_in == 4 and pano.filled.sum() == 2  # the origin point has no direction
    r, c = np.nonzero(pano.index == 1)
    assert pano.range_m[r, c][0] == pytest.approx(1.0) and pano.reflectance[r, c][0] == pytest.approx(0.2)
    assert c[0] == p.width // 2  # azimuth 0 is the middle column
    assert not np.any(pano.index == 0) and not np.any(pano.index == 2)


# -- the stage --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_ply(tmp_path_factory):
    path = tmp_path_factory.mktemp("pano") / "small.ply"
    write_scan(path, room_scan(step_deg=2.0))
    return path


def run_stage(*args):
    return subprocess.run(STAGE + [str(a) for a in args], capture_output=True, text=True, cwd=REPO, timeout=120)


def test_stage_cli_writes_everything(small_ply, tmp_path):
    out, summary = tmp_path / "panoramas" / "s1", tmp_path / "panoramas" / "s1.json"
    r = run_stage(small_ply, "--scan-id", "s1", "--out-dir", out, "--out-summary", summary, "--tiles", "4")
    assert r.returncode == 0, r.stderr
    data = json.loads(summary.read_text())
    assert sorted(data["projections"]) == sorted(NAMES) and data["reflectance"] is True
    assert data["range_png_scale_m"] == 0.001
    for name in NAMES:
        entry = data["projections"][name]
        f = np.load(out / f"{name}.npz", allow_pickle=False)
        h, w = f["index"].shape
        assert (entry["width"], entry["height"]) == (w, h)
        assert f["reflectance"].dtype == np.float32 and f["range_m"].dtype == np.float32
        assert f["index"].dtype == np.int32
        filled = f["index"] >= 0
        assert entry["filled_fraction"] == pytest.approx(filled.mean(), abs=1e-6)
        assert np.all(f["range_m"][~filled] == 0) and np.all(f["reflectance"][~filled] == 0)
        assert np.all(f["range_m"][filled] > 0) and 0 <= f["reflectance"].min() and f["reflectance"].max() <= 1
        meta = json.loads(str(f["meta"]))
        assert meta["projection"] == name and meta["tiles"] == (4 if proj.PROJECTIONS[name].tiled else 1)
        refl = cv2.imread(str(out / f"{name}_reflectance.png"), cv2.IMREAD_UNCHANGED)
        rng = cv2.imread(str(out / f"{name}_range.png"), cv2.IMREAD_UNCHANGED)
        assert refl.dtype == np.uint16 and rng.dtype == np.uint16 and refl.shape == (h, w)
        assert np.array_equal(refl, np.round(f["reflectance"] * 65535).astype(np.uint16))
        mm = np.clip(np.round(f["range_m"].astype(np.float64) * 1000), 0, 65535).astype(np.uint16)
        assert np.array_equal(rng, mm)
        assert np.abs(rng[filled] / 1000.0 - f["range_m"][filled]).max() <= 0.0005 + 1e-6
    # the index points into the imported scan: its range is that point's range
    scan = read_scan(small_ply)
    f = np.load(out / "mercator.npz")
    idx = f["index"][f["index"] >= 0]
    np.testing.assert_allclose(f["range_m"][f["index"] >= 0], np.linalg.norm(scan.xyz[idx], axis=1), rtol=1e-6)
    arrays, p = proj.load_panorama(out / "pannini.npz")
    assert p.name == "pannini" and p.tiles == 4 and arrays["index"].shape == (p.height, p.width)


def test_scan_without_reflectance_gives_range_only(tmp_path):
    from stages_panorama import make_panoramas

    path = tmp_path / "norefl.ply"
    write_scan(path, room_scan(step_deg=3.0, reflectance=False))
    out, summary = tmp_path / "p", tmp_path / "p.json"
    make_panoramas(str(path), "n1", str(out), str(summary), projections=["equirectangular", "conic"])
    data = json.loads(summary.read_text())
    assert data["reflectance"] is False and "range panoramas only" in data["reflectance_note"]
    f = np.load(out / "conic.npz")
    assert np.all(f["reflectance"] == 0) and (f["index"] >= 0).sum() > 100
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["equirectangular.npz", "equirectangular_range.png", "conic.npz", "conic_range.png"]
    )


def test_bad_input_exits_2_and_leaves_nothing(tmp_path, small_ply):
    empty = tmp_path / "empty.ply"
    write_scan(empty, Scan(xyz=np.zeros((0, 3)), meta={}))
    nan = tmp_path / "nan.ply"
    s = room_scan(step_deg=5.0)
    s.xyz[7, 1] = np.nan
    write_scan(nan, s)
    cases = [
        ([empty], str(empty)),
        ([nan], str(nan)),
        ([small_ply, "--projections", "mercator", "orthographic"], "--projections"),
        ([small_ply, "--projections", "rectilinear", "--tiles", "2"], "--tiles"),
    ]
    for args, named in cases:
        out, summary = tmp_path / "out" / "x", tmp_path / "out" / "x.json"
        r = run_stage(*args, "--scan-id", "x", "--out-dir", out, "--out-summary", summary)
        assert r.returncode == 2, (args, r.stderr)
        assert named in r.stderr, (named, r.stderr)
        assert "Traceback" not in r.stderr
        assert not out.exists() and not summary.exists()
        assert not list((tmp_path / "out").glob(".*part*")) if (tmp_path / "out").exists() else True


@pytest.fixture(autouse=True, scope="module")
def _stage_importable():
    import importlib.util

    spec = importlib.util.spec_from_file_location("stages_panorama", REPO / "stages" / "panorama.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules["stages_panorama"] = module
    yield


def test_a_scan_finer_than_a_tenth_of_a_degree_gets_tenth_degree_panoramas(tmp_path):
    from stages_panorama import make_panoramas
    from scanflow.files import sha256

    path = tmp_path / "fine.ply"
    write_scan(path, room_scan(step_deg=0.05, el_lo=-2.0, el_hi=2.0))  # 81 x 7200 points
    widths = {}
    for label, resolution in (("default", None), ("again", None), ("full", 0.05)):
        out, summary = tmp_path / label, tmp_path / f"{label}.json"
        make_panoramas(str(path), "fine", str(out), str(summary), projections=["equirectangular"],
                       resolution_deg=resolution)  # fmt: skip
        data = json.loads(summary.read_text())
        widths[label] = data["projections"]["equirectangular"]["width"]
        if resolution is None:
            assert data["resolution_deg"] == 0.1
            assert data["resolution_source"] == "grid: 0.0500 deg, coarsened to 0.1"
        else:
            assert data["resolution_deg"] == 0.05 and data["resolution_source"] == "config"
    assert widths == {"default": 3600, "again": 3600, "full": 7200}
    # the npz is byte-for-byte the same for the same scan (fixed member dates)
    assert sha256(tmp_path / "default" / "equirectangular.npz") == sha256(tmp_path / "again" / "equirectangular.npz")
    f = np.load(tmp_path / "default" / "equirectangular.npz")
    scan = read_scan(path)
    idx = f["index"][f["index"] >= 0]
    np.testing.assert_allclose(f["range_m"][f["index"] >= 0], np.linalg.norm(scan.xyz[idx], axis=1), rtol=1e-6)
