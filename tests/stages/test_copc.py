"""The merged model as COPC (scanflow.copc): the octree, the level of detail, the file read back by
laspy's COPC reader and by copclib, on synthetic scans in a projected CRS; the stage's COPC on the demo
is checked in tests/workflow/test_export_acceptance.py, and on the real sites in test_real_sites.py."""

import datetime
import struct

import laspy
import numpy as np
import pyproj
import pytest

from scanflow import copc
from scanflow import export as ex
from scanflow.errors import ScanflowError

UTM = (500_000.0, 5_000_000.0, 100.0)  # UTM 33N: the cube is far from the origin


def _scans(header, n=40_000, count=3, seed=0):
    """Rooms of a house: floors and walls (surfaces, as scans are), one record per scan."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        u = rng.uniform(0, 1, (n, 3))
        xyz = np.asarray(UTM) + np.column_stack([-30 + 60 * u[:, 0], -12 + 24 * u[:, 1], np.zeros(n)])
        wall = rng.random(n) < 0.5
        xyz[wall, 1] = UTM[1] + rng.choice([-12.0, 0.0, 12.0], wall.sum())
        xyz[:, 2] += np.where(wall, 3 * u[:, 2], rng.choice([0.0, 3.0], n))
        points = laspy.ScaleAwarePointRecord.zeros(n, header=header)
        points.x, points.y, points.z = xyz.T
        points.point_source_id = np.full(n, k + 1, np.uint16)
        points.gps_time = np.full(n, 1e6 + k)
        points.intensity = rng.integers(0, 65536, n, dtype=np.uint16)
        points["reflectance"] = rng.random(n).astype(np.float32)
        out.append(points)
    return out


def _header():
    return ex.las_header(pyproj.CRS.from_epsg(32633), ["a", "b", "c"], datetime.date(2026, 5, 4),
                         offset=UTM, reflectance_ranges={"a": (0.0, 1.0, "declared")})  # fmt: skip


def _write(tmp_path, name, scans, header, **kw):
    xyz = np.vstack([np.column_stack([s.x, s.y, s.z]) for s in scans])
    writer = copc.CopcWriter(tmp_path / f"{name}.copc.laz", header, xyz.min(0), xyz.max(0),
                             sum(len(s) for s in scans), tmp_path / f"{name}.spill", **kw)  # fmt: skip
    for s in scans:
        writer.add(s)
    summary = writer.close()
    with laspy.open(tmp_path / f"{name}.laz", mode="w", header=header, do_compress=True) as w:
        for s in scans:
            w.write_points(s)
    return tmp_path / f"{name}.copc.laz", tmp_path / f"{name}.laz", summary


@pytest.mark.parametrize("buckets", [False, True], ids=["in-one-bucket", "in-buckets"])
def test_copc_holds_the_laz_points_and_answers_by_bounds_and_level(tmp_path, copc_matches_laz, buckets):
    header = _header()
    scans = _scans(header)
    kw = dict(leaf_points=5_000, bucket_points=30_000) if buckets else dict(leaf_points=5_000)
    path, laz, summary = _write(tmp_path, "site", scans, header, **kw)
    assert summary["points"] == 120_000 and summary["bucket_level"] == (2 if buckets else 0)
    found = copc_matches_laz(path, laz)
    assert found["nodes"] == summary["nodes"] > 8 and found["levels"][0] > 0
    assert not list((tmp_path / "site.spill").iterdir())  # the buckets are consumed


def test_the_header_starts_with_the_copc_info_vlr_and_carries_the_crs(tmp_path):
    header = _header()
    path, _, _ = _write(tmp_path, "site", _scans(header, n=5_000), header)
    raw = path.read_bytes()
    assert raw[:4] == b"LASF" and raw[24:26] == b"\x01\x04" and raw[104] == 0x80 | 7  # LAS 1.4, compressed PF7
    assert raw[375 + 2:375 + 6] == b"copc" and struct.unpack("<H", raw[375 + 18:375 + 20])[0] == 1
    with laspy.CopcReader.open(str(path)) as reader:
        assert reader.header.parse_crs().equals(pyproj.CRS.from_epsg(32633))
        assert reader.header.global_encoding.wkt
        info = reader.copc_info
        assert np.all(np.abs(info.center - np.asarray(UTM)) < 40) and 30 < info.halfsize < 31
        assert info.spacing == pytest.approx(2 * info.halfsize / copc.GRID)
        assert (info.gps_min, info.gps_max) == (1e6, 1e6 + 2)


def test_the_octree_does_not_depend_on_the_order_of_the_scans(tmp_path):
    header = _header()
    scans = _scans(header, n=20_000)
    a, _, _ = _write(tmp_path, "forward", scans, header, leaf_points=4_000, bucket_points=15_000)
    b, _, _ = _write(tmp_path, "backward", scans[::-1], header, leaf_points=4_000, bucket_points=15_000)
    import copclib

    def nodes(path):
        reader = copclib.FileReader(str(path))
        out = {}
        for n in reader.GetAllNodes():
            p = reader.GetPoints(n)
            out[(n.key.d, n.key.x, n.key.y, n.key.z)] = sorted(zip(p.x, p.y, p.z, p.point_source_id))
        return out

    assert nodes(a) == nodes(b)


def test_each_level_keeps_the_point_of_least_priority_per_cell():
    rng = np.random.default_rng(4)
    cells = rng.integers(0, 128 << 3, (50_000, 3))
    cells[:, 2] = 17  # a plane
    prio = rng.integers(0, 2**63, 50_000).astype(np.uint64)
    order, level, code = copc.octree_nodes(cells, prio, 0, 3, leaf_points=1_000)
    assert np.array_equal(copc.unmorton(code), cells[order])
    root = order[level == 0]
    root_cells = cells[root] >> 3
    assert len(np.unique(root_cells, axis=0)) == len(root)  # one per level-0 cell (1/128 of the cube)
    for c in np.unique(root_cells, axis=0)[:50]:
        here = np.flatnonzero(np.all(cells >> 3 == c, axis=1))
        assert prio[root[np.all(root_cells == c, axis=1)]][0] == prio[here].min()
    assert (level >= 0).all() and np.bincount(level).sum() == 50_000


def test_a_point_outside_the_site_bounds_is_refused(tmp_path):
    header = _header()
    scans = _scans(header, n=1_000, count=1)
    writer = copc.CopcWriter(tmp_path / "x.copc.laz", header, np.asarray(UTM) - 1, np.asarray(UTM) + 1, 1_000,
                             tmp_path / "spill")  # fmt: skip
    with pytest.raises(ScanflowError, match="outside the octree cube"):
        writer.add(scans[0])
