"""Every real-data site in config/sites/ runs to its end, as `make run SITE=<id>` does (issue #18): the whole
workflow through the deposit, or the stage its `stop_after` names; a second call has nothing to do.

3dtk-dat and bunny have their own end-to-end tests with registration checks (test_end_to_end.py); the
others are checked here, with what each site is there for: a georeferenced export (autzen), a PTX grid
far from the origin (pdal-ptx), 8-bit intensities kept with their range (pjlab-pair), a camera-only
site (opencv-chessboard). A LAS 1.4 site with 16-bit intensity and 16-bit colour, written here, checks
the intensity range through the exports.
"""

import json
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pyproj
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
SITES = REPO / "config" / "sites"
REAL = sorted(p.stem for p in SITES.glob("*.yaml") if "simulation" not in yaml.safe_load(p.read_text()))
OWN_TESTS = {"3dtk-dat", "bunny"}  # run to the end by test_end_to_end.py
pytestmark = pytest.mark.workflow


def run(workdir: Path, configfile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir), "--configfile", str(configfile),
           "--cores", "2", *args]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)


def needs_data(shared_data, site: str) -> dict:
    cfg = yaml.safe_load((SITES / f"{site}.yaml").read_text())
    shared_data(cfg["raw_dir"].removeprefix("$SCANFLOW_DATA/"))
    return cfg


def test_the_real_sites_are_the_ones_checked():
    """A new real-data site gets into this file (or test_end_to_end.py) by being in config/sites/."""
    assert set(REAL) - OWN_TESTS == {"autzen", "opencv-chessboard", "pdal-ptx", "pjlab-pair", "pump-e57"}


DONE: dict = {}  # site id -> results folder: each site runs once per session


@pytest.fixture
def finished(tmp_path_factory, shared_data):
    """site id -> its results folder after a run to the end."""
    done = DONE

    def get(site: str) -> Path:
        if site not in done:
            cfg = needs_data(shared_data, site)
            work = tmp_path_factory.mktemp(site)
            proc = run(work, SITES / f"{site}.yaml")
            assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
            again = run(work, SITES / f"{site}.yaml", "--dry-run")
            assert "Nothing to be done" in again.stdout + again.stderr, (again.stdout + again.stderr)[-2000:]
            done[site] = work / "results" / cfg["site"]["id"]
        return done[site]

    return get


@pytest.mark.parametrize("site", sorted(set(REAL) - OWN_TESTS - {"opencv-chessboard"}))
def test_site_runs_through_the_deposit(finished, site):
    results = finished(site)
    metrics = json.loads((results / "report" / "metrics.json").read_text())
    exported = json.loads((results / "export" / "export.json").read_text())
    assert metrics["import"]["scans"] == exported["scans"] >= 1 and exported["left_out"] == []
    assert (results / "report" / "index.html").stat().st_size > 1000
    assert (results / "deposit" / "bagit.txt").is_file()
    for suffix in (".laz", ".copc.laz", ".e57", ".ply"):
        assert (results / "export" / f"{results.name}{suffix}").stat().st_size > 1000
    assert (results / "deposit" / "data" / "model" / f"{results.name}.copc.laz").is_file()


def test_camera_only_site_stops_after_its_intrinsics(finished):
    results = finished("opencv-chessboard")
    intrinsics = json.loads((results / "camera" / "intrinsics.json").read_text())
    assert intrinsics["used"] == 13 and intrinsics["not_found"] == [] and intrinsics["rms_px"] < 0.3
    # it stopped there: nothing of the scan chain, no half-made report or deposit
    assert sorted(p.name for p in results.iterdir()) == ["benchmarks", "camera", "logs"]


def test_autzen_exports_in_its_crs_with_the_input_coordinates(finished, shared_data, copc_matches_laz):
    """Oregon GIC Lambert feet, 637 000 / 849 000 from the origin: the LAS offsets come from the data."""
    source = laspy.read(shared_data("pdal_las_laz_ptx_samples") / "autzen_trim.laz")
    results = finished("autzen")
    out = laspy.read(results / "export" / "autzen.laz")
    assert out.header.point_count == source.header.point_count == 110_000
    assert np.all(out.header.offsets[:2] % 1000 == 0) and np.all(np.abs(out.header.offsets[:2]) > 600_000)
    xyz_in = np.column_stack([source.x, source.y, source.z])
    xyz_out = np.column_stack([out.x, out.y, out.z])
    assert np.abs(xyz_out - xyz_in).max() <= 1e-4  # the input's own order; LAS step 1e-4 of the CRS unit
    assert out.header.parse_crs().equals(pyproj.CRS.from_epsg(2994))
    exported = json.loads((results / "export" / "export.json").read_text())
    assert pyproj.CRS.from_wkt(exported["crs_wkt"]).equals(pyproj.CRS.from_epsg(2994))
    # LAS intensity from the source's declared 16-bit range: the same numbers
    assert exported["las"]["intensity_from_reflectance"]["autzen-laz"] == {"range": [0.0, 65535.0], "how": "declared"}
    assert np.array_equal(np.asarray(out.intensity), np.asarray(source.intensity))
    # the COPC: the same points, CRS and VLRs, by bounds and by level
    found = copc_matches_laz(results / "export" / "autzen.copc.laz", results / "export" / "autzen.laz")
    assert found["nodes"] >= 1 and exported["copc"]["points"] == 110_000


def test_pjlab_intensities_keep_their_8_bit_range(finished, shared_data):
    """The PCD's float intensities 0..254 are declared 0..255: E57 keeps values and limits, LAS scales."""
    import pye57

    results = finished("pjlab-pair")
    e57 = pye57.E57(str(results / "export" / "pjlab-pair.e57"))
    limits = e57.get_header(0).node["intensityLimits"]
    assert (limits["intensityMinimum"].value(), limits["intensityMaximum"].value()) == (0.0, 255.0)
    raw = e57.read_scan_raw(0, ignore_unsupported_fields=True)["intensity"]
    assert 200 < raw.max() <= 255 and raw.min() >= 0
    las = laspy.read(results / "export" / "pjlab-pair.laz")
    assert np.array_equal(np.asarray(las.intensity), np.round(np.asarray(las.reflectance, float) / 255 * 65535))
    assert np.allclose(np.sort(raw), np.sort(np.asarray(las.reflectance)))


def write_las14_pf7(path: Path, n: int = 20_000, seed: int = 3) -> laspy.LasData:
    """A terrestrial-looking LAS 1.4 point format 7 scan with 16-bit intensity and 16-bit RGB."""
    rng = np.random.default_rng(seed)
    header = laspy.LasHeader(point_format=7, version="1.4")
    header.scales, header.offsets = np.array([1e-4] * 3), np.zeros(3)
    las = laspy.LasData(header)
    azimuth, elevation = rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.8, 0.8, n)
    r = rng.uniform(2.0, 9.0, n)
    las.x, las.y, las.z = r * np.cos(elevation) * np.cos(azimuth), r * np.cos(elevation) * np.sin(azimuth), r * np.sin(elevation)
    las.intensity = rng.integers(0, 65536, n, dtype=np.uint16)
    for channel in ("red", "green", "blue"):
        setattr(las, channel, rng.integers(0, 65536, n, dtype=np.uint16))
    las.write(path)
    return laspy.read(path)


def test_a_16_bit_intensity_las_14_site_keeps_order_and_range(tmp_path, copc_matches_laz):
    raw = tmp_path / "raw"
    raw.mkdir()
    source = write_las14_pf7(raw / "station1.las")
    cfg = yaml.safe_load((SITES / "autzen.yaml").read_text())
    cfg["site"].update(id="las14-site", crs=None, description="LAS 1.4 PF7, 16-bit intensity and RGB")
    cfg["raw_dir"] = str(raw)
    cfg["days"][0]["scans"] = [{"id": "station1", "scan": {"file": "station1.las", "driver": "las"}}]
    site = tmp_path / "las14-site.yaml"
    site.write_text(yaml.safe_dump(cfg, sort_keys=False))
    proc = run(tmp_path / "work", site)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    export = tmp_path / "work" / "results" / "las14-site" / "export"
    out = laspy.read(export / "las14-site.laz")
    assert np.array_equal(np.asarray(out.intensity), np.asarray(source.intensity))  # 0..65535 kept as it is
    vlr = [v for v in out.header.vlrs if v.user_id == "scanflow" and v.record_id == 2][0]
    assert json.loads(vlr.record_data)["intensity_from_reflectance"]["station1"]["range"] == [0.0, 65535.0]
    copc_matches_laz(export / "las14-site.copc.laz", export / "las14-site.laz")  # the same records, so intensities
    # colour: the 16-bit source read as its top 8 bits, written back as 16 bits (x 257)
    assert np.array_equal(np.asarray(out.red), (np.asarray(source.red) >> 8) * 257)
    import pye57

    e57 = pye57.E57(str(export / "las14-site.e57"))
    limits = e57.get_header(0).node["intensityLimits"]
    assert (limits["intensityMinimum"].value(), limits["intensityMaximum"].value()) == (0.0, 65535.0)
    values = e57.read_scan_raw(0, ignore_unsupported_fields=True)["intensity"]
    assert np.array_equal(values, np.asarray(source.intensity, np.float32))  # same order, same numbers
