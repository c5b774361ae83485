"""LAS/LAZ, PLY and matrices of the export (scanflow.export) on small clouds; the stage on the demo is
checked in tests/workflow/test_export_acceptance.py."""

import base64
import datetime
import io
import json
import zlib

import laspy
import numpy as np
import pytest

from scanflow import export as ex
from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.scan import Scan


def _scan(n=5000, seed=1):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-20, 20, (n, 3))
    return Scan(xyz=xyz, reflectance=rng.uniform(0, 1, n).astype(np.float32),
                row=rng.integers(0, 400, n).astype(np.int32), column=rng.integers(0, 1440, n).astype(np.int32),
                rgb=rng.integers(0, 256, (n, 3)).astype(np.uint8))


def _las(header, records):
    buf = io.BytesIO()
    with laspy.open(buf, mode="w", header=header, do_compress=True, closefd=False) as w:
        for r in records:
            w.write_points(r)
    buf.seek(0)
    return buf.getvalue(), laspy.read(buf)


def test_laz_round_trip_of_a_registered_scan():
    site = {"id": "x", "crs": None}
    header = ex.las_header(ex.site_crs(site, "s0"), ["s0", "s1"], datetime.date(2026, 5, 4))
    scan = _scan()
    T = se3.make(se3.from_axis_angle([0.2, 0.3, 0.9], 0.7)[:3, :3], [100.0, -50.0, 2.0])
    coloured = np.arange(len(scan.xyz)) % 3 != 0
    rec = ex.registered_points(header, scan, T, 2, ex.gps_standard_seconds("2026-05-04T09:00:00Z"), coloured, "s1")
    data, las = _las(header, [rec])
    assert las.header.version == "1.4" and las.header.point_format.id == 7
    assert las.header.point_count == len(scan.xyz)
    site_xyz = se3.transform_points(T, scan.xyz)
    assert np.abs(np.column_stack([las.x, las.y, las.z]) - site_xyz).max() <= ex.SCALE_M / 2 + 1e-9
    assert np.array_equal(np.asarray(las.red), scan.rgb[:, 0].astype(np.uint16) * 257)
    assert np.array_equal(np.asarray(las.coloured), coloured.astype(np.uint8))
    assert np.all(np.asarray(las.point_source_id) == 2)
    assert np.allclose(las["range"], np.linalg.norm(scan.xyz, axis=1), rtol=1e-6)
    assert np.array_equal(np.asarray(las.scan_column), scan.column)
    assert np.abs(np.asarray(las.intensity) / 65535 - scan.reflectance).max() < 1e-5
    # GPS standard time of 2026-05-04 09:00 UTC: (date - 1980-01-06) + 18 leap seconds - 1e9
    assert las.gps_time[0] == pytest.approx(1461920418.0 - 1e9, abs=1e-3)
    crs = las.header.parse_crs()
    assert crs is not None and "scanflow site frame of x" in crs.to_wkt()
    table = [v for v in las.header.vlrs if v.user_id == "scanflow"][0]
    assert json.loads(table.record_data)["point_source_id"] == {"1": "s0", "2": "s1"}
    assert las.header.creation_date == datetime.date(2026, 5, 4)
    again, _ = _las(ex.las_header(ex.site_crs(site, "s0"), ["s0", "s1"], datetime.date(2026, 5, 4)), [rec])
    assert again == data  # deterministic bytes


def test_crs_from_the_config_and_a_bad_one():
    crs = ex.site_crs({"id": "x", "crs": "EPSG:32633"}, "s0")
    assert crs.to_epsg() == 32633
    with pytest.raises(ScanflowError, match="site.crs"):
        ex.site_crs({"id": "x", "crs": "EPSG:not-a-code"}, "s0")


def test_nan_points_and_out_of_range_coordinates_are_refused():
    header = ex.las_header(ex.site_crs({"id": "x"}, "s0"), ["s0"], None)
    scan = _scan(100)
    scan.xyz[7, 1] = np.nan
    with pytest.raises(ScanflowError, match="vertex 7"):
        ex.registered_points(header, scan, np.eye(4), 1, 0.0, None, "scan.ply")
    far = _scan(10)
    with pytest.raises(ScanflowError, match="more than 214748 m from the LAS offset"):
        ex.registered_points(header, far, se3.make(np.eye(3), [3e5, 0, 0]), 1, 0.0, None, "scan.ply")


def test_site_bounds_from_the_summaries_boxes_hold_every_transformed_point():
    scans = [_scan(2000, seed=s) for s in (1, 2)]
    poses = [se3.make(se3.from_axis_angle([0.1, 0.2, 0.97], 0.8)[:3, :3], [500_000.0, 5_400_000.0, 300.0]),
             se3.make(se3.from_axis_angle([0.0, 0.0, 1.0], -2.0)[:3, :3], [500_040.0, 5_400_025.0, 301.0])]
    boxes = [(s.xyz.min(axis=0), s.xyz.max(axis=0)) for s in scans]
    low, high = ex.site_bounds(boxes, poses)
    site = np.vstack([se3.transform_points(T, s.xyz) for s, T in zip(scans, poses)])
    assert (site >= low - 1e-9).all() and (site <= high + 1e-9).all()
    # a box, not a hull: at most the rotated boxes' corners beyond the points (here < 15 m of a 40 m box)
    assert np.all(site.min(axis=0) - low < 15) and np.all(high - site.max(axis=0) < 15)


def test_offsets_from_the_data_keep_utm_and_state_plane_coordinates_at_0_1_mm():
    """A site in a projected CRS: UTM zone 33N eastings of 500 km and northings of 5400 km, and a state
    plane in feet (autzen's 637 000 / 851 000 ft): written and read back within half a LAS step."""
    for origin in ([500_123.456789, 5_400_321.987654, 312.25], [637_000.1234, 851_000.5678, 400.0]):
        scan = _scan(3000)
        T = se3.make(se3.from_axis_angle([0.0, 0.0, 1.0], 0.4)[:3, :3], origin)
        low, high = ex.site_bounds([(scan.xyz.min(axis=0), scan.xyz.max(axis=0))], [T])
        offset = ex.las_offset(low, high)
        assert np.all(offset % 1000 == 0) and np.abs(offset - np.asarray(origin)).max() <= 520
        header = ex.las_header(ex.site_crs({"id": "utm", "crs": "EPSG:32633"}, "s0"), ["s0"], None, offset=offset)
        _, las = _las(header, [ex.registered_points(header, scan, T, 1, 0.0, None, "s0")])
        assert np.allclose(las.header.offsets, offset)
        back = np.column_stack([las.x, las.y, las.z])
        assert np.abs(back - se3.transform_points(T, scan.xyz)).max() <= ex.SCALE_M / 2 + 1e-9
    # without the offset the same UTM site cannot be written
    header = ex.las_header(ex.site_crs({"id": "utm"}, "s0"), ["s0"], None)
    with pytest.raises(ScanflowError, match="from the LAS offset"):
        ex.registered_points(header, scan, T, 1, 0.0, None, "s0")


def test_a_local_site_keeps_offset_zero_and_a_site_beyond_las_reach_is_refused():
    assert ex.las_offset([-40.0, -25.0, -3.0], [60.0, 30.0, 12.0]).tolist() == [0.0, 0.0, 0.0]
    assert ex.las_offset([199_000.0, 0, 0], [201_000.0, 10, 10]).tolist() == [200_000.0, 0.0, 0.0]
    # 200 km across is fine; 430 km is more than 2 x 214.7 km
    assert ex.las_offset([0.0, 0, 0], [200_000.0, 10, 10]).tolist() == [100_000.0, 0.0, 0.0]
    with pytest.raises(ScanflowError, match="spans 430 km"):
        ex.las_offset([0.0, 0, 0], [430_000.0, 10, 10], where="import/s0.json")
    with pytest.raises(ScanflowError, match="not finite"):
        ex.las_offset([0.0, np.nan, 0], [1.0, 1.0, 1.0])


def test_ply_stream_counts_and_reads_back(tmp_path):
    from plyfile import PlyData

    a, b = _scan(300, 1), _scan(200, 2)
    path = tmp_path / "m.ply"
    with open(path, "wb") as f:
        stream = ex.PlyStream(f, 500, ["test"])
        stream.write(a.xyz, a.rgb, a.reflectance, 1, np.ones(300, bool))
        stream.write(b.xyz, None, b.reflectance, 2, 0)
        stream.close()
    v = PlyData.read(str(path))["vertex"].data
    assert len(v) == 500 and np.array_equal(v["scan_index"], np.r_[np.ones(300), np.full(200, 2)])
    assert np.array_equal(v["red"][:300], a.rgb[:, 0]) and not v["red"][300:].any()
    with open(tmp_path / "short.ply", "wb") as f:
        stream = ex.PlyStream(f, 501, [])
        stream.write(a.xyz, a.rgb, a.reflectance, 1, 1)
        with pytest.raises(ScanflowError, match="header says 501"):
            stream.close()


def test_coloured_mask_decodes_the_colour_stage_header():
    scan = _scan(1000)
    uncoloured = np.zeros(1000, bool)
    uncoloured[::7] = True
    meta = {"uncoloured_mask": {"data": base64.b64encode(zlib.compress(np.packbits(uncoloured).tobytes())).decode()}}
    assert np.array_equal(ex.coloured_mask(scan, meta, "s.ply"), ~uncoloured)
    assert ex.coloured_mask(scan, None, "s.ply") is None
    with pytest.raises(ScanflowError, match="uncoloured_mask"):
        ex.coloured_mask(scan, {"uncoloured_mask": {"data": "not base64 zlib"}}, "s.ply")


def test_matrix_text_round_trips():
    T = se3.make(se3.from_axis_angle([1, 2, 3], 0.4)[:3, :3], [1.5, -2.25, 0.125])
    rows = [line for line in ex.matrix_text("s0", T).splitlines() if not line.startswith("#")]
    assert np.abs(np.array([[float(v) for v in r.split()] for r in rows]) - T).max() < 1e-11


def test_creation_date():
    assert ex.creation_date([{"date": "2026-05-04"}, {"date": "2026-05-06"}], []) == datetime.date(2026, 5, 6)
    assert ex.creation_date([{}], ["2026-05-04T09:00:14Z", None]) == datetime.date(2026, 5, 4)
    assert ex.creation_date([{}], [None]) is None


def test_the_stage_refuses_a_scan_whose_pose_file_places_nothing_and_leaves_nothing(tmp_path):
    """A failed export: the project's one-line error, exit 2, and no output or temporary folder left."""
    import subprocess
    import sys
    from pathlib import Path

    from scanflow.scanfile import write_scan

    root = Path(__file__).resolve().parents[2]
    scan = _scan(200)
    write_scan(tmp_path / "s0.ply", scan)
    (tmp_path / "s0.json").write_text(json.dumps({"scan_id": "s0", "points": 200, "bbox": {"min": [0, 0, 0], "max": [1, 1, 1]}}))
    (tmp_path / "poses.json").write_text(json.dumps({"other": np.eye(4).tolist()}))
    out = tmp_path / "export"
    proc = subprocess.run([sys.executable, str(root / "stages" / "export.py"), "--site-config",
                           str(root / "config" / "sites" / "tiny.yaml"), "--poses", str(tmp_path / "poses.json"),
                           "--scans", str(tmp_path / "s0.ply"), "--summaries", str(tmp_path / "s0.json"),
                           "--out", str(out)], capture_output=True, text=True, cwd=root)
    assert proc.returncode == 2 and "place none of the 1 scans" in proc.stderr, proc.stderr
    assert not out.exists() or not any(out.iterdir())
    # a scan with a NaN point fails after the temporary folders exist: none of them is left
    scan.xyz[5] = np.nan
    write_scan(tmp_path / "s0.ply", scan)
    (tmp_path / "poses.json").write_text(json.dumps({"s0": np.eye(4).tolist()}))
    proc = subprocess.run(proc.args, capture_output=True, text=True, cwd=root)
    assert proc.returncode == 2 and "vertex 5" in proc.stderr and "NaN" in proc.stderr, proc.stderr
    assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())


def test_reflectance_range_is_the_declared_one_widened_or_observed():
    summary = {"reflectance": {"min": 3.0, "max": 250.0, "declared_range": [0, 255]}}
    assert ex.reflectance_range(summary) == (0.0, 255.0, "declared")
    summary["reflectance"]["max"] = 300.0  # values beyond what the source declared: the range holds them
    assert ex.reflectance_range(summary) == (0.0, 300.0, "declared, widened to the data")
    assert ex.reflectance_range({"reflectance": {"min": -12.5, "max": 40.0, "declared_range": None}}) == (
        -12.5, 40.0, "observed")  # 3DTK: the scanner's own values, no limits  # fmt: skip
    assert ex.reflectance_range({"reflectance": {"min": 7.0, "max": 7.0, "declared_range": None}}) == (7.0, 8.0, "observed")
    assert ex.reflectance_range({"points": 10}) == (0.0, 1.0, "none")
    with pytest.raises(ScanflowError, match="reflectance: min nan"):
        ex.reflectance_range({"reflectance": {"min": float("nan"), "max": 1.0}}, "import/s.json")


def test_las_intensity_maps_the_source_range_onto_16_bits_in_order():
    eight_bit = np.array([0, 1, 127, 254, 255], np.float32)
    assert ex.las_intensity(eight_bit, 0, 255).tolist() == [0, 257, 32639, 65278, 65535]
    sixteen = np.array([0, 1, 40000, 65535], np.float32)
    assert ex.las_intensity(sixteen, 0, 65535).tolist() == [0, 1, 40000, 65535]
    signed = np.array([-12.5, 0.0, 40.0])
    out = ex.las_intensity(signed, -12.5, 40.0)
    assert out.tolist()[0] == 0 and out.tolist()[-1] == 65535 and np.all(np.diff(out.astype(int)) > 0)
