"""PCD driver: the real PJLab lidar sweep (ASCII), binary files written here, organised clouds,
packed colour, and damaged files (truncated, bad headers)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import pcd
from scanflow.errors import DriverError


def header(
    fields="x y z intensity",
    size="4 4 4 4",
    type_="F F F F",
    count="1 1 1 1",
    width=2,
    height=1,
    data="ascii",
    points=None,
    version="0.7",
) -> str:
    lines = ["# .PCD v0.7 - Point Cloud Data file format"]
    if version is not None:
        lines.append(f"VERSION {version}")
    lines += [f"FIELDS {fields}", f"SIZE {size}", f"TYPE {type_}", f"COUNT {count}", f"WIDTH {width}", f"HEIGHT {height}",
              "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {points if points is not None else width * height}", f"DATA {data}"]  # fmt: skip
    return "\n".join(lines) + "\n"


def write(tmp_path, name: str, head: str, body: bytes | str = b"") -> str:
    path = tmp_path / name
    path.write_bytes(head.encode("ascii") + (body.encode("ascii") if isinstance(body, str) else body))
    return path


def test_pjlab_sweep(shared_data):
    path = shared_data("pjlab_lidar_camera_pair") / "0.pcd"
    scan = pcd.read(path)
    assert len(scan) == 78238 and scan.fields == ["x", "y", "z", "reflectance"]
    assert scan.xyz.dtype == np.float64 and scan.reflectance.dtype == np.float32
    assert scan.xyz[0].tolist() == [21.647913, 0.19822195, -1.8524752]
    assert (scan.reflectance.min(), scan.reflectance.max()) == (0.0, 254.0)  # SOURCE.txt: intensity 0..254
    assert scan.row is None and scan.rgb is None
    assert scan.meta == {
        "source_format": "pcd", "pcd_version": "0.7", "fields": ["x", "y", "z", "intensity"], "data": "ascii",
        "width": 78238, "height": 1, "viewpoint": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], "invalid_returns": 0,
        "reflectance_field": "intensity", "reflectance_range": [0.0, 255.0], "ignored_fields": [],
    }  # fmt: skip
    assert scan.validated(str(path)) is scan


def test_pjlab_sweep_as_binary_reads_the_same(shared_data, tmp_path):
    ascii_scan = pcd.read(shared_data("pjlab_lidar_camera_pair") / "0.pcd")
    n = len(ascii_scan)
    records = np.empty(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    for k, c in enumerate("xyz"):
        records[c] = ascii_scan.xyz[:, k]
    records["intensity"] = ascii_scan.reflectance
    path = write(tmp_path, "0.pcd", header(width=n, data="binary"), records.tobytes())
    scan = pcd.read(path)
    assert scan.meta["data"] == "binary"
    assert np.array_equal(scan.xyz.astype(np.float32), ascii_scan.xyz.astype(np.float32))
    assert np.array_equal(scan.reflectance, ascii_scan.reflectance)


def test_binary_organised_with_colour_time_and_holes(tmp_path):
    # 2 x 3 organised cloud: rgb packed in a float (PCL's way), intensity as uint8, a normal ignored,
    # time in seconds, and one cell without a return (NaN).
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4"), ("intensity", "u1"),
                   ("normal", "<f4", (3,)), ("time", "<f8")])  # fmt: skip
    rec = np.zeros(6, dtype=dt)
    rec["x"], rec["y"], rec["z"] = np.arange(6), np.arange(6) * 2, 1.5
    rec["x"][4] = np.nan
    packed = np.array(
        [
            (r << 16) | (g << 8) | b
            for r, g, b in [(255, 0, 0), (0, 255, 0), (0, 0, 255), (1, 2, 3), (9, 9, 9), (200, 100, 50)]
        ],
        dtype=np.uint32,
    )
    rec["rgb"] = packed.view(np.float32)
    rec["intensity"] = [10, 20, 30, 40, 50, 60]
    rec["time"] = np.arange(6) * 0.25
    head = header(
        "x y z rgb intensity normal time",
        "4 4 4 4 1 4 8",
        "F F F F U F F",
        "1 1 1 1 1 3 1",
        width=3,
        height=2,
        data="binary",
    )
    scan = pcd.read(write(tmp_path, "org.pcd", head, rec.tobytes()))
    assert len(scan) == 5 and scan.meta["invalid_returns"] == 1 and scan.meta["grid"] == [2, 3]
    assert scan.row.tolist() == [0, 0, 0, 1, 1] and scan.column.tolist() == [0, 1, 2, 0, 2]
    assert scan.rgb.tolist() == [[255, 0, 0], [0, 255, 0], [0, 0, 255], [1, 2, 3], [200, 100, 50]]
    assert scan.reflectance.tolist() == [10, 20, 30, 40, 60] and scan.time.tolist() == [0.0, 0.25, 0.5, 0.75, 1.25]
    assert scan.meta["reflectance_range"] == [0, 255]  # the U 1 field's own span
    assert scan.xyz[:, 0].tolist() == [0, 1, 2, 3, 5] and scan.meta["ignored_fields"] == ["normal"]
    assert scan.fields == ["x", "y", "z", "reflectance", "row", "column", "rgb", "time"]
    assert scan.validated("org.pcd") is scan


def test_ascii_with_count_and_integer_rgb(tmp_path):
    head = header("x y z rgb extra", "4 4 4 4 2", "F F F U I", "1 1 1 1 2", width=2)
    body = f"1 2 3 {(10 << 16) | (20 << 8) | 30} 7 8\n4 5 6 {255 << 16} -1 -2\n"
    scan = pcd.read(write(tmp_path, "a.pcd", head, body))
    assert scan.xyz.tolist() == [[1, 2, 3], [4, 5, 6]] and scan.rgb.tolist() == [[10, 20, 30], [255, 0, 0]]
    assert scan.reflectance is None and scan.meta["ignored_fields"] == ["extra"]


def test_truncated_binary_names_the_byte(tmp_path):
    head = header(width=10, data="binary")
    body = np.zeros((10, 4), dtype="<f4").tobytes()[:100]  # 6.25 of 10 points
    path = write(tmp_path, "t.pcd", head, body)
    with pytest.raises(DriverError) as err:
        pcd.read(path)
    start = len(head.encode())
    assert (
        err.value.where == f"byte {start + 96}" and "truncated" in str(err.value) and "6 whole points" in str(err.value)
    )


def test_extra_bytes_after_binary_data(tmp_path):
    head = header(width=2, data="binary")
    path = write(tmp_path, "x.pcd", head, np.zeros(8, dtype="<f4").tobytes() + b"\x01\x02\x03\x04")
    with pytest.raises(DriverError, match="4 bytes after the last of the 2 points") as err:
        pcd.read(path)
    assert err.value.where == f"byte {len(head) + 32}"
    ok = write(tmp_path, "ok.pcd", head, np.zeros(8, dtype="<f4").tobytes() + b"\n")
    assert len(pcd.read(ok)) == 2


@pytest.mark.parametrize(
    "body, where, text",
    [
        ("1 2 3 4\n5 6 7\n", "line 13", "expected 4 values, found 3"),
        ("1 2 3 4\n5 6 x 8\n", "line 13", "value 3 'x' is not a number"),
        ("1 2 3 4\n", "line 13", "truncated: 1 point lines, POINTS declares 2"),
        ("1 2 3 4\n5 6 7 8\n9 9 9 9\n", "line 14", "more point lines than POINTS 2"),
        ("1 2 3 4\n5 6 7 8", "line 13", "the last line is cut"),
    ],
)
def test_bad_ascii_data_names_the_line(tmp_path, body, where, text):
    path = write(tmp_path, "b.pcd", header(width=2), body)  # 1 comment + 10 header lines: data from line 12
    with pytest.raises(DriverError) as err:
        pcd.read(path)
    assert err.value.where == where and text in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize(
    "head, where, text",
    [
        (header(version="0.5"), "line 2", "PCD version '0.5'"),
        (header(fields="x y intensity", size="4 4 4", type_="F F F", count="1 1 1"), "line 3", "lacks z"),
        (header(size="4 4 4"), "line 4", "SIZE has 3 values for 4 FIELDS"),
        (header(type_="F F F Q"), "line 5", "TYPE Q with SIZE 4 is not a PCD type"),
        (header(size="4 4 4 3"), "line 5", "TYPE F with SIZE 3"),
        (header(points=5), "line 10", "POINTS 5 is not WIDTH x HEIGHT"),
        (header(width=0), "line 10", "no points"),
        (header(data="binary_compressed"), "line 11", "binary_compressed (LZF) is not supported"),
        (header(data="zip"), "line 11", "expected ascii, binary or binary_compressed"),
        (header().replace("WIDTH 2", "WIDTH two"), "line 7", "WIDTH 'two' is not a whole number"),
        (header().replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0"), "line 9", "VIEWPOINT needs 7 numbers"),
        (header().replace("COUNT", "COLOUR"), "line 6", "unknown header entry 'COLOUR'"),
        (header().replace("HEIGHT 1\n", ""), "line 10", "no HEIGHT entry"),
        (header().replace("FIELDS", "FIELDS x"), "line 3", "named twice"),
    ],
)
def test_bad_header_names_the_line(tmp_path, head, where, text):
    path = write(tmp_path, "h.pcd", head, "1 2 3 4\n5 6 7 8\n")
    with pytest.raises(DriverError) as err:
        pcd.read(path)
    assert err.value.where == where and text in str(err.value), str(err.value)


def test_header_cut_before_data(tmp_path):
    path = write(tmp_path, "cut.pcd", header().split("POINTS")[0])
    with pytest.raises(DriverError, match="the header ends before its DATA line") as err:
        pcd.read(path)
    assert err.value.where == "line 10"


def test_not_a_pcd_file(tmp_path):
    path = tmp_path / "image.pcd"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe")
    with pytest.raises(DriverError, match="not ASCII text|unknown header entry"):
        pcd.read(path)
    with pytest.raises(DriverError, match="file not found"):
        pcd.read(tmp_path / "missing.pcd")


def test_unorganised_cloud_with_nan_is_refused(tmp_path):
    path = write(tmp_path, "n.pcd", header(width=2), "1 2 3 4\nnan 1 1 5\n")
    with pytest.raises(DriverError, match="NaN or infinite coordinates") as err:
        pcd.read(path)
    assert err.value.where == "point 1"


def test_organised_cloud_of_nothing_is_refused(tmp_path):
    path = write(tmp_path, "e.pcd", header(width=1, height=2), "nan nan nan 0\nnan nan nan 0\n")
    with pytest.raises(DriverError, match="every point of the organised cloud is NaN"):
        pcd.read(path)


@pytest.mark.parametrize(("kind", "size", "values", "declared"), [
    ("U", 2, [0, 7, 900], [0, 65535]),
    ("I", 1, [-3, 0, 5], [-128, 127]),
    ("F", 4, [0.0, 0.25, 1.0], [0.0, 1.0]),  # normalised
    ("F", 4, [0.0, 11.0, 254.0], [0.0, 255.0]),  # Velodyne-like, the PJLab sweep
    ("F", 4, [3.0, 1000.0], [0.0, 65535.0]),
    ("F", 4, [-1.0, 3.0], None),  # no usual scale holds it: the exports use the data's span
])  # fmt: skip
def test_declared_intensity_range_from_the_field_type(tmp_path, kind, size, values, declared):
    head = header("x y z intensity", f"4 4 4 {size}", f"F F F {kind}", "1 1 1 1", width=len(values))
    body = "".join(f"{k} 0 1 {v:g}\n" for k, v in enumerate(values))
    scan = pcd.read(write(tmp_path, "i.pcd", head, body))
    assert scan.reflectance.tolist() == values and scan.meta["reflectance_range"] == declared
