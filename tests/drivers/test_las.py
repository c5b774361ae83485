"""LAS/LAZ driver: PDAL's samples, a LAS 1.4 point format 7 round trip, truncated files."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import read_scan_file
from scanflow.errors import DriverError

PDAL = "pdal_las_laz_ptx_samples"


def test_las_with_color(shared_data):
    scan = read_scan_file(shared_data(PDAL) / "1.2-with-color.las", "las")
    assert len(scan) == 1065
    assert scan.meta["las_version"] == "1.2" and scan.meta["point_format"] == 3
    assert scan.meta["source_format"] == "las" and scan.meta["reflectance_range"] == [0, 65535]
    assert (scan.reflectance.min(), scan.reflectance.max()) == (0, 254)
    # colours are stored as 8-bit values in the 16-bit fields: kept as they are
    assert scan.meta["rgb_source_bits"] == 8
    assert scan.rgb.min(axis=0).tolist() == [39, 57, 56] and scan.rgb.max(axis=0).tolist() == [249, 239, 249]
    assert scan.meta["point_source_ids"] == list(range(7326, 7335))
    assert "crs_wkt" not in scan.meta  # the file has no CRS VLR
    assert scan.time is not None and scan.meta["gps_time_type"] == "week_seconds"
    assert scan.time.min() == pytest.approx(245370.417, abs=1e-3)
    # scaled coordinates (scale 0.01), no axis swap
    assert scan.xyz[:, 0].min() == pytest.approx(635619.85) and scan.xyz[:, 0].max() == pytest.approx(638982.55)
    assert scan.xyz[0].tolist() == pytest.approx([637012.24, 849028.31, 431.66])
    assert scan.pose is None


def test_autzen_laz(shared_data):
    scan = read_scan_file(shared_data(PDAL) / "autzen_trim.laz", "las")
    assert len(scan) == 110_000
    assert (scan.reflectance.min(), scan.reflectance.max()) == (0, 254)
    assert scan.rgb is not None and scan.meta["rgb_source_bits"] == 8
    assert scan.rgb.max(axis=0).tolist() == [236, 228, 219]
    assert scan.meta["point_source_ids"] == [7326]
    assert scan.meta["crs_wkt"].startswith('PROJCRS["NAD_1983_HARN_Lambert_Conformal_Conic"')
    assert scan.meta["crs_linear_unit"] == "foot"  # US state-plane feet, not metres
    assert scan.xyz[:, 0].min() == pytest.approx(636001.76) and scan.xyz[:, 0].max() == pytest.approx(637179.22)


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las14_pf7_round_trip(tmp_path, suffix):
    import laspy
    import pyproj

    n = 500
    rng = np.random.default_rng(14)
    header = laspy.LasHeader(point_format=7, version="1.4")
    header.scales = [0.001, 0.001, 0.001]
    header.offsets = [500000.0, 5700000.0, 0.0]
    header.add_crs(pyproj.CRS.from_epsg(25832))
    las = laspy.LasData(header)
    xyz = np.column_stack([500000 + rng.uniform(0, 50, n), 5700000 + rng.uniform(0, 50, n), rng.uniform(90, 110, n)])
    xyz = np.round(xyz, 3)  # exactly representable on the 1 mm grid
    las.x, las.y, las.z = xyz.T
    las.intensity = rng.integers(0, 65536, n, dtype=np.uint16)
    rgb16 = rng.integers(0, 65536, (n, 3), dtype=np.uint16)
    rgb16[0] = [65535, 256, 255]  # 16-bit colour: must be shifted, not clipped
    las.red, las.green, las.blue = rgb16.T
    las.gps_time = 1.3e9 + np.arange(n) * 1e-3
    las.point_source_id = np.arange(n) % 3 + 11
    path = tmp_path / f"pf7{suffix}"
    las.write(path)

    scan = read_scan_file(path, "las")
    assert len(scan) == n
    assert scan.meta["las_version"] == "1.4" and scan.meta["point_format"] == 7
    np.testing.assert_allclose(scan.xyz, xyz, atol=1e-6)
    np.testing.assert_array_equal(scan.reflectance, np.asarray(las.intensity, dtype=np.float32))
    assert scan.meta["rgb_source_bits"] == 16
    np.testing.assert_array_equal(scan.rgb, (rgb16 >> 8).astype(np.uint8))
    assert scan.rgb[0].tolist() == [255, 1, 0]
    np.testing.assert_allclose(scan.time, 1.3e9 + np.arange(n) * 1e-3, rtol=0, atol=1e-6)
    assert scan.meta["point_source_ids"] == [11, 12, 13]
    assert pyproj.CRS.from_wkt(scan.meta["crs_wkt"]).to_epsg() == 25832
    assert scan.meta["crs_linear_unit"] == "metre"


def test_las10_and_many_point_source_ids(tmp_path):
    import laspy

    las = laspy.LasData(laspy.LasHeader(point_format=1, version="1.2"))
    las.x = las.y = las.z = np.arange(100.0)
    las.gps_time = np.arange(100.0) + 0.5
    las.point_source_id = np.arange(100)
    path = tmp_path / "v10.las"
    las.write(path)
    raw = bytearray(path.read_bytes())
    raw[25] = 0  # version minor byte: laspy reads LAS 1.0 but will not write it; 1.0 and 1.2 PF1 share a layout
    path.write_bytes(bytes(raw))
    scan = read_scan_file(path, "las")
    assert scan.meta["las_version"] == "1.0" and scan.meta["point_format"] == 1
    assert len(scan) == 100 and "point_source_ids" not in scan.meta  # 100 distinct ids > 64
    assert scan.rgb is None
    assert scan.xyz[:, 2].tolist() == pytest.approx(np.arange(100.0).tolist())
    assert scan.time.tolist() == pytest.approx((np.arange(100.0) + 0.5).tolist())


@pytest.mark.parametrize("name, keep", [("1.2-with-color.las", 20_000), ("autzen_trim.laz", 300_000), ("1.2-with-color.las", 100)])
def test_truncated(shared_data, tmp_path, name, keep):
    src = shared_data(PDAL) / name
    bad = tmp_path / f"cut_{name}"
    bad.write_bytes(src.read_bytes()[:keep])
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "las")
    msg = str(info.value)
    assert str(bad) in msg and "\n" not in msg
    if name.endswith(".las") and keep == 20_000:
        # 227-byte header + 34-byte PF3 records: 581 whole points fit in 20,000 bytes
        assert info.value.where == "byte 20000" and "1065 points" in msg and "581 whole points" in msg


def test_not_las(tmp_path):
    bad = tmp_path / "noise.las"
    bad.write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(DriverError, match="signature") as info:
        read_scan_file(bad, "las")
    assert info.value.where == "header" and str(bad) in str(info.value)
