"""PTX driver: PDAL's sample (same points as its .las), a synthetic two-scan file, malformed files."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import read_scan_file
from scanflow import se3
from scanflow.errors import DriverError

PDAL = "pdal_las_laz_ptx_samples"


@pytest.fixture
def sample(shared_data):
    return shared_data(PDAL) / "1.2-with-color.ptx"


def test_pdal_sample(sample):
    scan = read_scan_file(sample, "ptx")
    lines = sample.read_text().splitlines()
    points = np.array([ln.split() for ln in lines[10:]], dtype=float)
    zeros = int(np.all(points[:, :3] == 0, axis=1).sum())
    assert zeros == 0  # the sample has no missing returns
    assert len(scan) == 1065 - zeros == 15 * 71
    assert scan.meta["grid"] == [71, 15] and scan.grid_shape() == (71, 15)
    assert scan.meta["invalid_returns"] == 0 and scan.meta["scans_in_file"] == 1
    assert scan.meta["source_format"] == "ptx" and scan.meta["scanner_position"] == [0.0, 0.0, 0.0]
    np.testing.assert_array_equal(scan.pose, np.eye(4))
    # column-major: point k is at row k % 71, column k // 71
    assert (scan.row[[0, 70, 71, 1064]].tolist(), scan.column[[0, 70, 71, 1064]].tolist()) == ([0, 70, 0, 70], [0, 0, 1, 14])
    assert scan.xyz[0].tolist() == [637012.24, 849028.31, 431.66]
    assert scan.reflectance.min() == 0.0 and scan.reflectance.max() == pytest.approx(0.062012)
    assert scan.rgb[0].tolist() == [68, 77, 88]


def test_same_points_as_las(shared_data, sample):
    ptx = read_scan_file(sample, "ptx")
    las = read_scan_file(shared_data(PDAL) / "1.2-with-color.las", "las")
    # same order, point by point (PDAL re-packed its ALS sample): no sorting needed
    assert np.abs(ptx.xyz - las.xyz).max() < 1e-6
    np.testing.assert_array_equal(ptx.rgb, las.rgb)
    # PTX intensity = LAS intensity / 4096, written with 6 decimals
    assert np.abs(ptx.reflectance * 4096 - las.reflectance).max() < 0.01


def _ptx_scan(cols, rows, T, points) -> str:
    """One PTX scan as text; T is our T_site_scan, written transposed (translation in the last row)."""
    head = [str(cols), str(rows), " ".join(map(str, T[:3, 3])), *(" ".join(map(str, r)) for r in T[:3, :3])]
    head += [" ".join(f"{v:.15g}" for v in r) for r in T.T]
    body = [" ".join(f"{v:.6f}" if j < 4 else f"{v:.0f}" for j, v in enumerate(p)) for p in points]
    return "\n".join(head + body) + "\n"


def test_two_scan_file(tmp_path):
    rng = np.random.default_rng(3)
    T0 = np.eye(4)
    T1 = se3.from_axis_angle([0.3, 0.1, 1.0], 1.1, t=[12.5, -4.25, 1.5])
    cols0, rows0, cols1, rows1 = 3, 2, 5, 4
    p0 = np.column_stack([rng.uniform(-5, 5, (6, 3)), rng.random(6), rng.integers(0, 256, (6, 3))])
    p1 = np.column_stack([rng.uniform(-5, 5, (20, 3)), rng.random(20), rng.integers(0, 256, (20, 3))])
    missing = [0, 6, 7, 19]  # missing returns: "0 0 0" with some intensity
    p1[missing, :3] = 0.0
    path = tmp_path / "two.ptx"
    path.write_text(_ptx_scan(cols0, rows0, T0, p0) + _ptx_scan(cols1, rows1, T1, p1))

    scan = read_scan_file(path, "ptx", index=1)
    np.testing.assert_allclose(scan.pose[:3, :3], T1[:3, :3], atol=1e-12)
    np.testing.assert_allclose(scan.pose[:3, 3], [12.5, -4.25, 1.5], atol=1e-12)
    keep = np.setdiff1d(np.arange(20), missing)
    assert len(scan) == 16 and scan.meta["invalid_returns"] == 4
    np.testing.assert_array_equal(scan.row, keep % rows1)
    np.testing.assert_array_equal(scan.column, keep // rows1)
    assert scan.row[:3].tolist() == [1, 2, 3] and scan.column[:3].tolist() == [0, 0, 0]
    assert scan.row[5:7].tolist() == [0, 1] and scan.column[5:7].tolist() == [2, 2]  # points 8, 9 (6, 7 missing)
    np.testing.assert_allclose(scan.xyz, p1[keep, :3], atol=5e-7)  # not transformed by the pose
    np.testing.assert_allclose(scan.reflectance, p1[keep, 3], atol=5e-7)
    np.testing.assert_array_equal(scan.rgb, p1[keep, 4:].astype(np.uint8))
    assert scan.meta["grid"] == [4, 5] and scan.meta["scans_in_file"] == 2
    assert scan.meta["scanner_position"] == pytest.approx([12.5, -4.25, 1.5])

    first = read_scan_file(path, "ptx", index=0)
    assert len(first) == 6 and first.meta["grid"] == [2, 3] and first.meta["invalid_returns"] == 0
    np.testing.assert_array_equal(first.pose, np.eye(4))
    with pytest.raises(DriverError, match=r"index.*2 scan"):
        read_scan_file(path, "ptx", index=2)


def _lines(sample):
    return sample.read_text().splitlines()


def test_truncated(sample, tmp_path):
    bad = tmp_path / "truncated.ptx"
    bad.write_text("\n".join(_lines(sample)[:-10]) + "\n")
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "ptx")
    msg = str(info.value)
    assert str(bad) in msg and "line" in msg
    assert info.value.where == "line 1066" and "needs 1065 point lines" in msg and "found 1055" in msg


def test_header_not_a_number(sample, tmp_path):
    bad = tmp_path / "abc.ptx"
    bad.write_text("\n".join(["abc"] + _lines(sample)[1:]))
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "ptx")
    assert info.value.where == "line 1" and "'abc' is not a number" in str(info.value) and str(bad) in str(info.value)


def test_point_line_with_two_numbers(sample, tmp_path):
    lines = _lines(sample)
    lines[500] = "1.5 2.5"  # file line 501
    bad = tmp_path / "short_line.ptx"
    bad.write_text("\n".join(lines))
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "ptx")
    assert info.value.where == "line 501" and "expected 7 numbers, found 2" in str(info.value)


def test_non_numeric_token(sample, tmp_path):
    lines = _lines(sample)
    lines[20] = "1 2 zz 0.5 1 2 3"
    bad = tmp_path / "token.ptx"
    bad.write_text("\n".join(lines))
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "ptx")
    assert info.value.where == "line 21" and "'zz'" in str(info.value)


def test_index_beyond_scans(sample):
    with pytest.raises(DriverError) as info:
        read_scan_file(sample, "ptx", index=1)
    assert info.value.where == "index" and "holds 1 scan" in str(info.value)


def test_crlf_and_blank_lines_between_scans(sample, tmp_path):
    text = sample.read_text()
    path = tmp_path / "windows.ptx"
    path.write_bytes(((text + "\n\n" + text + "\n\n").replace("\n", "\r\n")).encode())
    scan = read_scan_file(path, "ptx", index=1)
    assert len(scan) == 1065 and scan.meta["scans_in_file"] == 2 and scan.rgb[0].tolist() == [68, 77, 88]
    assert scan.xyz[-1].tolist() == read_scan_file(sample, "ptx").xyz[-1].tolist()


def test_colour_out_of_range(sample, tmp_path):
    lines = _lines(sample)
    lines[30] = "1 2 3 0.5 10 300 20"
    bad = tmp_path / "colour.ptx"
    bad.write_text("\n".join(lines))
    with pytest.raises(DriverError) as info:
        read_scan_file(bad, "ptx")
    assert info.value.where == "line 31" and "outside 0..255" in str(info.value)
