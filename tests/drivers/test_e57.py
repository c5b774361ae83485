"""E57 driver: the libE57 pump sample, a two-scan round trip through pye57, and broken files."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from drivers import e57, read_scan_file
from scanflow import se3
from scanflow.errors import DriverError

PUMP = "pumpAVisualReferenceImage.e57"


@pytest.fixture
def pump(shared_data):
    return shared_data("e57_pump_libe57") / PUMP


def test_pump_sample(pump):
    scan = read_scan_file(pump, "e57")
    assert len(scan) == 155_201
    # SOURCE.txt: rowIndex 0..1073, columnIndex 0..344
    assert (scan.row.min(), scan.row.max(), scan.column.min(), scan.column.max()) == (0, 1073, 0, 344)
    assert scan.grid_shape() == (1074, 345)
    # every grid cell holds at most one point (the grid is 41.9 % filled, not 99.99 % as SOURCE.txt says)
    assert np.bincount(scan.row * 345 + scan.column).max() == 1
    assert scan.reflectance.min() == pytest.approx(0.384, abs=1e-3)
    assert scan.reflectance.max() == pytest.approx(0.698, abs=1e-3)
    assert scan.meta["reflectance_range"] == [0.0, 1.0]  # the header's intensityLimits
    np.testing.assert_array_equal(scan.pose, np.eye(4))
    r = np.linalg.norm(scan.xyz, axis=1)
    assert r.min() == pytest.approx(1.98, abs=0.01) and r.max() == pytest.approx(5.43, abs=0.01)
    assert scan.rgb.dtype == np.uint8 and scan.rgb.shape == (155_201, 3)
    assert scan.rgb.max() == 255 and scan.rgb[:, 1].min() == 2
    assert scan.meta["source_format"] == "e57"
    assert scan.meta["scan_name"] == "pumpA"
    assert scan.meta["scan_guid"] == "{116B6772-AC46-41B3-B70C-0C63CC671447}"
    assert scan.meta["scans_in_file"] == 1 and scan.meta["invalid_returns"] == 0
    assert "acquired" not in scan.meta and "sensor" not in scan.meta  # the sample has neither
    assert e57.count_scans(pump) == 1


def _write_two_scans(path):
    """Two scans with known poses and fields; returns what was written, per scan."""
    import pye57
    from pye57 import libe57

    rng = np.random.default_rng(57)
    written = []
    with pye57.E57(str(path), mode="w") as f:
        for i in range(2):
            rows, cols = 7 + i, 5
            n = rows * cols
            k = np.arange(n)
            data = {
                "cartesianX": rng.uniform(-10, 10, n),
                "cartesianY": rng.uniform(-10, 10, n),
                "cartesianZ": rng.uniform(-2, 5, n),
                "intensity": rng.uniform(0.1, 0.9, n).astype(np.float32),
                "colorRed": rng.integers(0, 256, n).astype(np.uint8),
                "colorGreen": rng.integers(0, 256, n).astype(np.uint8),
                "colorBlue": rng.integers(0, 256, n).astype(np.uint8),
                "rowIndex": (k % rows).astype(np.uint16),
                "columnIndex": (k // rows).astype(np.uint16),
                "cartesianInvalidState": np.where(k % 11 == 3, 2, 0).astype(np.int8),
            }
            pose = se3.from_axis_angle([0.2, -0.5, 1.0], 0.4 + i, t=[10.0 * (i + 1), -3.5, 1.25])
            q = se3.to_quaternion_wxyz(pose)
            header = SimpleNamespace(  # pye57 takes bounds and times from a header-like object
                name=f"station {i}", rotation=q, translation=pose[:3, 3],
                xMinimum=-10, xMaximum=10, yMinimum=-10, yMaximum=10, zMinimum=-2, zMaximum=5,
                acquisitionStart_dateTimeValue=1e9 + i * 3600.0,
            )
            f.write_scan_raw(data, scan_header=header)
            f.data3d[i].set("sensorVendor", libe57.StringNode(f.image_file, "Acme"))
            f.data3d[i].set("sensorSerialNumber", libe57.StringNode(f.image_file, f"SN-{i}"))
            written.append((data, pose))
    return written


def test_two_scan_round_trip(tmp_path):
    path = tmp_path / "two.e57"
    written = _write_two_scans(path)
    assert e57.count_scans(path) == 2
    for i, (data, pose) in enumerate(written):
        scan = read_scan_file(path, "e57", index=i)
        keep = data["cartesianInvalidState"] == 0
        assert len(scan) == keep.sum() and scan.meta["invalid_returns"] == (~keep).sum() > 0
        xyz = np.column_stack([data[f"cartesian{a}"] for a in "XYZ"])[keep]
        # pye57 stores coordinates as float32: points come back in the local frame, not transformed
        np.testing.assert_array_equal(scan.xyz, xyz.astype(np.float32).astype(np.float64))
        np.testing.assert_allclose(scan.pose, pose, atol=1e-9)
        np.testing.assert_array_equal(scan.reflectance, data["intensity"][keep])
        rgb = np.column_stack([data[f"color{c}"] for c in ("Red", "Green", "Blue")])[keep]
        np.testing.assert_array_equal(scan.rgb, rgb)
        np.testing.assert_array_equal(scan.row, data["rowIndex"][keep])
        np.testing.assert_array_equal(scan.column, data["columnIndex"][keep])
        assert scan.grid_shape() == (7 + i, 5)
        assert scan.meta["scan_name"] == f"station {i}"
        assert scan.meta["scans_in_file"] == 2
        assert scan.meta["sensor"] == {"sensorVendor": "Acme", "sensorSerialNumber": f"SN-{i}"}
        # GPS second 1e9 is 2011-09-14 01:46:40 GPS = 01:46:25 UTC (15 leap seconds then)
        assert scan.meta["acquired"] == ["2011-09-14T01:46:25Z", "2011-09-14T02:46:25Z"][i]
        lo, hi = scan.meta["reflectance_range"]
        assert lo == pytest.approx(data["intensity"].min()) and hi == pytest.approx(data["intensity"].max())
    with pytest.raises(DriverError, match=r"index.*2 scan"):
        read_scan_file(path, "e57", index=2)


def test_truncated_file(pump, tmp_path):
    bad = tmp_path / "pump_truncated.e57"
    bad.write_bytes(pump.read_bytes()[:100_000])
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "e57")
    msg = str(info.value)
    assert str(bad) in msg and "4110336" in msg and "100000" in msg and "\n" not in msg


def test_random_bytes(tmp_path):
    bad = tmp_path / "noise.e57"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 50_000, dtype=np.uint8).tobytes())
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "e57")
    assert str(bad) in str(info.value) and "checksum" in str(info.value)
    assert info.value.where == "byte 0"  # libE57 names the first bad 1024-byte page


def test_corrupt_page_names_byte_offset(pump, tmp_path):
    data = bytearray(pump.read_bytes())
    data[2_000_000:2_000_010] = b"x" * 10
    bad = tmp_path / "flipped.e57"
    bad.write_bytes(bytes(data))
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "e57")
    assert info.value.where == "byte 1999872"  # page 1953 of 1024 bytes holds byte 2,000,000


def test_index_out_of_range(pump):
    with pytest.raises(DriverError) as info:
        read_scan_file(pump, "e57", index=5)
    assert info.value.where == "index" and "holds 1 scan" in str(info.value) and str(pump) in str(info.value)


def test_spherical_only_scan_without_pose(tmp_path):
    """A scan stored as range/azimuth/elevation, 10-bit colour and no pose, written through libE57 directly."""
    import pye57
    from pye57 import libe57

    rng = np.random.default_rng(5)
    n = 50
    r, az, el = rng.uniform(1, 20, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.2, 1.2, n)
    state = np.where(np.arange(n) % 7 == 0, 1, 0).astype(np.int8)  # 1 = direction only: no usable range
    red = rng.integers(0, 1024, n).astype(np.uint16)
    path = tmp_path / "spherical.e57"
    with pye57.E57(str(path), mode="w") as f:
        imf = f.image_file
        node = libe57.StructureNode(imf)
        node.set("guid", libe57.StringNode(imf, "{spherical-test}"))
        limits = libe57.StructureNode(imf)
        for ch in ("Red", "Green", "Blue"):
            limits.set(f"color{ch}Minimum", libe57.IntegerNode(imf, 0))
            limits.set(f"color{ch}Maximum", libe57.IntegerNode(imf, 1023))
        node.set("colorLimits", limits)
        proto = libe57.StructureNode(imf)
        double = libe57.E57_DOUBLE
        proto.set("sphericalRange", libe57.FloatNode(imf, 0.0, double, 0.0, 100.0))
        proto.set("sphericalAzimuth", libe57.FloatNode(imf, 0.0, double, -np.pi, np.pi))
        proto.set("sphericalElevation", libe57.FloatNode(imf, 0.0, double, -np.pi / 2, np.pi / 2))
        for ch in ("Red", "Green", "Blue"):
            proto.set(f"color{ch}", libe57.IntegerNode(imf, 0, 0, 1023))
        proto.set("sphericalInvalidState", libe57.IntegerNode(imf, 0, 0, 2))
        points = libe57.CompressedVectorNode(imf, proto, libe57.VectorNode(imf, True))
        node.set("points", points)
        f.data3d.append(node)
        columns = {"sphericalRange": r, "sphericalAzimuth": az, "sphericalElevation": el,
                   "colorRed": red, "colorGreen": red, "colorBlue": red, "sphericalInvalidState": state}
        buffers = libe57.VectorSourceDestBuffer()  # own buffers: pye57's are uint8 for colour
        for name, values in columns.items():
            buffers.append(libe57.SourceDestBuffer(imf, name, np.ascontiguousarray(values), n, True, True))
        writer = points.writer(buffers)
        writer.write(n)
        writer.close()

    scan = read_scan_file(path, "e57")
    keep = state == 0
    assert len(scan) == keep.sum() and scan.meta["invalid_returns"] == (~keep).sum() == 8
    expect = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])[keep]
    np.testing.assert_allclose(scan.xyz, expect, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(scan.xyz, axis=1), r[keep], rtol=1e-12)
    np.testing.assert_array_equal(scan.rgb[:, 0], np.round(red[keep] * 255.0 / 1023).astype(np.uint8))
    np.testing.assert_array_equal(scan.pose, np.eye(4))  # no pose node: the file's own frame
    assert scan.reflectance is None and scan.row is None and scan.meta["scan_guid"] == "{spherical-test}"
