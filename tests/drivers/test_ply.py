"""PLY driver: the real Stanford range images, scanflow's own files, and damaged files."""

from __future__ import annotations

import time

import numpy as np
import pytest
from plyfile import PlyData

from drivers import ply
from scanflow import se3
from scanflow.errors import DriverError
from scanflow.scan import Scan
from scanflow.scanfile import read_scan, write_scan

BUNNY = "stanford_bunny_range_scans"


@pytest.mark.parametrize("name, count", [("bun000", 40256), ("bun045", 40097), ("bun315", 35336)])
def test_bunny_point_counts(shared_data, name, count):
    scan = ply.read(shared_data(BUNNY) / f"{name}.ply")
    assert len(scan) == count
    assert scan.xyz.dtype == np.float64
    assert scan.fields == ["x", "y", "z", "row", "column"]  # a Cyberware scan: no intensity, no colour
    assert scan.meta["grid"] == [400, 512]


@pytest.mark.filterwarnings("ignore:loadtxt")  # plyfile's own reader warns on every empty grid cell
def test_bun000_organised_grid(shared_data):
    path = shared_data(BUNNY) / "bun000.ply"
    start = time.perf_counter()
    scan = ply.read(path)
    seconds = time.perf_counter() - start
    assert seconds < 1.0, f"reading bun000.ply took {seconds:.2f} s"  # plyfile alone takes about 1.4 s

    assert scan.meta["source_format"] == "ply"
    assert scan.meta["obj_info"]["num_cols"] == "512" and scan.meta["obj_info"]["num_rows"] == "400"
    assert scan.meta["grid"] == [400, 512]  # the full range image the header declares
    # The occupied part is smaller: grid_shape() is max index + 1, so (241, 378), not (400, 512).
    assert scan.grid_shape() == (241, 378)
    assert (scan.row.min(), scan.row.max(), scan.column.min(), scan.column.max()) == (27, 240, 65, 377)
    # Every vertex has exactly one grid cell (the reader raises otherwise) and the cells are distinct.
    assert scan.row.shape == scan.column.shape == (40256,)
    cells = scan.row.astype(np.int64) * 512 + scan.column
    assert np.unique(cells).size == 40256

    # Cross-check against plyfile's own (slow) reading of the same file.
    reference = PlyData.read(str(path))
    v = reference["vertex"].data
    assert np.array_equal(scan.xyz, np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64))
    lists = reference["range_grid"].data["vertex_indices"]
    full = np.array([k for k, cell in enumerate(lists) if len(cell) == 1])
    idx = np.concatenate([lists[k] for k in full])
    assert full.size == 40256
    assert np.array_equal(scan.row[idx], full // 512) and np.array_equal(scan.column[idx], full % 512)


def _full_scan(n: int = 257) -> Scan:
    rng = np.random.default_rng(7)
    return Scan(
        xyz=rng.normal(size=(n, 3)) * 10.0,
        reflectance=rng.uniform(0, 1, n).astype(np.float32),
        row=rng.integers(0, 100, n).astype(np.int32),
        column=rng.integers(0, 300, n).astype(np.int32),
        rgb=rng.integers(0, 256, (n, 3)).astype(np.uint8),
        time=rng.uniform(0, 1e9, n),
        pose=se3.from_axis_angle([0.2, -1.0, 0.5], 0.7, t=[12.5, -3.25, 1.0]),
        meta={"scan_id": "s01", "day": "2024-05-02", "sensor": "test rig", "source": "raw/s01.e57"},
    )


def test_round_trip_of_canonical_scan_file(tmp_path):
    scan = _full_scan()
    path = tmp_path / "s01.ply"
    write_scan(path, scan)
    back = ply.read(path)
    for name in ("xyz", "reflectance", "row", "column", "rgb", "time", "pose"):
        want, got = getattr(scan, name), getattr(back, name)
        assert got.dtype == want.dtype, name
        assert np.array_equal(got, want), name
    assert back.meta == {
        **scan.meta,
        "source_format": "ply",
        "reflectance_property": "reflectance",
        "grid": [int(scan.row.max()) + 1, int(scan.column.max()) + 1],
    }
    # The same arrays and pose as the project's own reader of canonical files.
    canonical = read_scan(path)
    assert np.array_equal(back.xyz, canonical.xyz) and np.array_equal(back.pose, canonical.pose)
    assert back.validated(str(path)) is back


def test_canonical_meta_keeps_its_source_format(tmp_path):
    scan = Scan(xyz=np.arange(12, dtype=float).reshape(4, 3), meta={"source_format": "e57", "scan_id": "a"})
    write_scan(tmp_path / "a.ply", scan)
    back = ply.read(tmp_path / "a.ply")
    assert back.meta == {"source_format": "e57", "scan_id": "a"}  # the file's provenance wins over "ply"
    assert back.pose is None and back.fields == ["x", "y", "z"]


def test_ascii_properties_intensity_and_16_bit_colour(tmp_path):
    path = tmp_path / "c.ply"
    path.write_text(
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 2\n"
        "property double x\nproperty double y\nproperty double z\nproperty float scalar_Intensity\n"
        "property ushort red\nproperty ushort green\nproperty ushort blue\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "1.5 -2.25 3.125 0.5 65535 256 255\n"
        "4 5 6 0.25 0 512 32768\n"
        "3 0 1 1\n"
    )
    scan = ply.read(path)
    assert scan.xyz.tolist() == [[1.5, -2.25, 3.125], [4.0, 5.0, 6.0]]
    assert scan.reflectance.tolist() == [0.5, 0.25]
    assert scan.meta["reflectance_property"] == "scalar_Intensity"
    assert scan.rgb.tolist() == [[255, 1, 0], [0, 2, 128]]  # high byte of each 16-bit channel
    assert scan.row is None and "grid" not in scan.meta


def _bunny_copy(shared_data, tmp_path, fraction: float):
    data = (shared_data(BUNNY) / "bun000.ply").read_bytes()
    path = tmp_path / "bun000_cut.ply"
    path.write_bytes(data[: int(len(data) * fraction)])
    return path


def test_truncated_bunny_half(shared_data, tmp_path):
    path = _bunny_copy(shared_data, tmp_path, 0.5)
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert str(path) in str(err.value)
    assert "truncated" in str(err.value) and "element vertex promises 40256 lines" in str(err.value)


def test_truncated_bunny_inside_range_grid(shared_data, tmp_path):
    path = _bunny_copy(shared_data, tmp_path, 0.9)
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert str(path) in str(err.value)
    assert "truncated" in str(err.value) and "range_grid promises 204800 lines" in str(err.value)


def _ascii_ply(tmp_path, header_vertices: int, body: str, props: str = "xyz"):
    path = tmp_path / "small.ply"
    lines = ["ply", "format ascii 1.0", f"element vertex {header_vertices}"]
    lines += [f"property float {p}" for p in props]
    path.write_text("\n".join(lines) + "\nend_header\n" + body)
    return path


def test_header_promises_more_vertices_than_the_file_has(tmp_path):
    path = _ascii_ply(tmp_path, 10, "1 2 3\n4 5 6\n7 8 9\n")
    with pytest.raises(DriverError) as err:
        ply.read(path)
    # 7 header lines + 3 vertex lines: the 4th vertex, line 11, is missing.
    assert err.value.file == str(path) and err.value.where == "line 11"
    assert "promises 10 lines" in str(err.value) and "ends after 3" in str(err.value)


def test_bad_value_names_its_line_and_property(tmp_path):
    path = _ascii_ply(tmp_path, 3, "1 2 3\n4 oops 6\n7 8 9\n")
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert err.value.where == "line 9" and "property y" in str(err.value) and "oops" in str(err.value)


def test_missing_z_and_missing_vertex_element(tmp_path):
    with pytest.raises(DriverError) as err:
        ply.read(_ascii_ply(tmp_path, 2, "1 2\n3 4\n", props="xy"))
    assert err.value.where == "element vertex property z"
    path = tmp_path / "points.ply"
    path.write_text("ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n")
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert err.value.where == "element vertex" and "no vertex element" in str(err.value)


def test_bad_header(tmp_path):
    path = tmp_path / "h.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex many\nend_header\n")
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert err.value.where == "header line 3" and "integer count" in str(err.value)
    path.write_text("not a ply file\n")
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert err.value.where == "header line 1"


GRID_HEADER = "obj_info num_cols 2\nobj_info num_rows 2\n"
GRID_TAIL = "element range_grid 4\nproperty list uchar int vertex_indices"


@pytest.mark.parametrize(
    "cells, where, text",
    [
        ("1 0\n0\n1 2\n1 7\n", "line 18", "names vertex 7, out of range"),
        ("1 0\n0\n1 2\n0\n", "range_grid", "1 vertices have no grid cell (first: vertex 1)"),
        ("1 0\n0\n1 2\n2 1 1\n", "line 18", "expected '0' or '1 <vertex index>'"),
        ("1 0\n0\n1 2\n1 1.5\n", "line 18", "found '1 1.5'"),
    ],
)
def test_bad_range_grid(tmp_path, cells, where, text):
    path = tmp_path / "g.ply"
    body = "1 2 3\n4 5 6\n7 8 9\n" + cells
    header = "ply\nformat ascii 1.0\n" + GRID_HEADER + "element vertex 3\n"
    header += "property float x\nproperty float y\nproperty float z\n" + GRID_TAIL + "\nend_header\n"
    path.write_text(header + body)
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert err.value.where == where and text in str(err.value)
    good = header + "1 2 3\n4 5 6\n7 8 9\n1 0\n0\n1 2\n1 1\n"
    path.write_text(good)
    scan = ply.read(path)
    assert scan.row.tolist() == [0, 1, 1] and scan.column.tolist() == [0, 1, 0] and scan.meta["grid"] == [2, 2]


def test_truncated_binary(tmp_path):
    path = tmp_path / "b.ply"
    write_scan(path, _full_scan(20))
    data = path.read_bytes()
    path.write_bytes(data[:-10])
    with pytest.raises(DriverError) as err:
        ply.read(path)
    assert err.value.file == str(path) and err.value.where.startswith("element vertex row 19")
    assert "truncated" in str(err.value)
