"""Change detection (scanflow.change): M3C2 by py4dgeo with the registration in the level of detection,
gone and new surfaces by the other campaign's free space; on a synthetic room and on the real bunny."""

import sys
from pathlib import Path

import numpy as np
import pytest

from scanflow import change, se3
from scanflow.config import stage_section

sys.path.insert(0, str(Path(__file__).parent))
from _rooms import ROOM, box_faces, pose, sample, scan_of  # noqa: E402

PATCH = {"x": (2.0, 2.8), "z": (1.0, 1.6)}  # on the south wall (y = 0): 8 mm of plaster lost
CUBE_GONE = ((1.5, 2.5, 0.0), (1.9, 2.9, 0.4))  # stands in the earlier epoch only
BOX_NEW = ((4.2, 1.0, 0.0), (4.5, 1.3, 0.6))  # stands in the later epoch only


def plaster_lost(points, normals):
    on = (np.abs(points[:, 1]) < 0.01) & (points[:, 0] > PATCH["x"][0]) & (points[:, 0] < PATCH["x"][1])
    on &= (points[:, 2] > PATCH["z"][0]) & (points[:, 2] < PATCH["z"][1])
    return np.where(on, -0.008, 0.0)


def epochs(rng, spacing=0.015, noise=0.001):
    room = box_faces((0, 0, 0), ROOM, inward=True)
    e_pts, e_n = sample(room + box_faces(*CUBE_GONE, inward=False), spacing, rng, noise)
    l_pts, l_n = sample(room + box_faces(*BOX_NEW, inward=False), spacing, rng, noise, displace=plaster_lost)
    e_poses = {"a": pose(1.0, 1.0, 0), "b": pose(4.8, 3.0, 120)}
    l_poses = {"c": pose(3.0, 3.2, 45), "d": pose(5.0, 2.0, -90), "e": pose(1.2, 1.2, 10)}
    cov = np.diag([1e-8] * 3 + [1e-8] * 3)  # 0.1 mrad, 0.1 mm: the campaigns' own registration
    earlier = change.Epoch({s: scan_of(e_pts, e_n, T, rng, 0.6) for s, T in e_poses.items()}, e_poses, {"b": cov})
    later = change.Epoch({s: scan_of(l_pts, l_n, T, rng, 0.6) for s, T in l_poses.items()}, l_poses, {"d": cov, "e": cov})
    return earlier, later


PARAMS = stage_section("change", {"core_spacing_m": 0.08, "point_spacing_m": 0.0})


@pytest.fixture(scope="module")
def detected():
    earlier, later = epochs(np.random.default_rng(11))
    return change.detect(earlier, later, np.eye(4), np.diag([1e-9] * 3 + [1e-8] * 3), PARAMS)


def _inside(xyz, box, pad):
    lo, hi = np.asarray(box[0]) - pad, np.asarray(box[1]) + pad
    return np.all((xyz > lo) & (xyz < hi), axis=1)


def test_the_lost_plaster_is_measured_and_flagged(detected):
    r = detected
    x, y, z = r.xyz.T
    inner = (np.abs(y) < 0.02) & (x > PATCH["x"][0] + 0.06) & (x < PATCH["x"][1] - 0.06)
    inner &= (z > PATCH["z"][0] + 0.06) & (z < PATCH["z"][1] - 0.06)
    assert np.count_nonzero(inner) >= 20
    assert np.median(r.distance_m[inner]) == pytest.approx(-0.008, abs=0.001)
    assert np.mean((r.significant[inner] == 1) & (r.distance_m[inner] < 0)) >= 0.95
    # The normals point into the room (towards the scanners): the loss is negative.
    assert np.all(r.normal[inner][:, 1] > 0.9)


def test_gone_and_new_surfaces_by_the_other_campaigns_free_space(detected):
    r = detected
    cube = _inside(r.xyz, CUBE_GONE, 0.02) & (r.xyz[:, 2] > 0.05)  # its floor contact is the floor's
    box = _inside(r.xyz, BOX_NEW, 0.02) & (r.xyz[:, 2] > 0.05)
    assert np.count_nonzero(cube) >= 20 and np.count_nonzero(box) >= 20
    assert np.mean(r.kind[cube] == change.GONE) >= 0.9
    assert np.mean(r.kind[box] == change.NEW) >= 0.9
    assert np.all(r.significant[r.kind == change.GONE] == 1) and np.all(np.isnan(r.distance_m[r.kind != change.COMPARED]))


def test_unchanged_surfaces_are_rarely_flagged_and_the_level_of_detection_is_lagues(detected):
    r = detected
    x, y, z = r.xyz.T
    near = (np.abs(y) < 0.2) & (x > PATCH["x"][0] - 0.2) & (x < PATCH["x"][1] + 0.2)
    near |= _inside(r.xyz, CUBE_GONE, 0.2) | _inside(r.xyz, BOX_NEW, 0.2)
    stable = ~near & (r.kind == change.COMPARED)
    assert np.count_nonzero(stable) > 5000
    assert np.mean(r.significant[stable]) <= 0.02
    # LoD = 1.96 (sqrt(s1^2/n1 + s2^2/n2) + sigma_reg), recomputed from the parts it returns
    c = np.flatnonzero(stable)[:50]
    expected = 1.959964 * (np.sqrt((r.spread_m[c] ** 2 / r.samples[c]).sum(axis=1)) + r.registration_sigma_m[c])
    assert np.allclose(r.lod_m[c], expected, rtol=1e-6)
    # 1 mm noise: the interquartile spread of a cylinder is about 1.35 mm
    assert np.median(r.spread_m[stable]) == pytest.approx(0.00135, rel=0.2)
    summary = r.summary()
    assert summary["core_points"] == len(r) and set(summary["kinds"]) == {"compared", "gone", "new", "not comparable"}


def test_normal_sigma_matches_sampled_perturbations():
    rng = np.random.default_rng(3)
    T = pose(2.0, 1.0, 30)
    C = np.diag([2e-7, 1e-7, 3e-7, 4e-8, 1e-8, 2e-8])
    points = rng.uniform(-3, 3, (5, 3)) + [3, 2, 1.5]
    normals = rng.normal(size=(5, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    predicted = change.normal_sigma(points, normals, T, C)
    xi = rng.multivariate_normal(np.zeros(6), C, 20000)
    q = se3.transform_points(se3.inverse(T), points)
    moved = np.stack([se3.transform_points(se3.compose_right(T, np.r_[x[3:], x[:3]]), q) for x in xi[:4000]])  # [rho; phi]
    along = np.einsum("kij,ij->ki", moved - points, normals)
    assert np.allclose(along.std(axis=0), predicted, rtol=0.06)


def test_thin_keeps_one_real_point_per_cube_in_order():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 1, (20000, 3))
    keep = change.thin(xyz, 0.1)
    assert np.all(np.diff(keep) > 0)
    cells = np.floor((xyz[keep] - xyz.min(axis=0)) / 0.1).astype(int)
    assert len(np.unique(cells, axis=0)) == len(keep) <= 1000
    assert np.array_equal(change.thin(xyz, 0.1), keep)
    assert len(change.thin(xyz, 0.0)) == len(xyz)


def test_the_laz_holds_the_core_points_and_their_change(detected, tmp_path):
    path = tmp_path / "change.laz"
    change.write_laz(str(path), detected)
    back = change.read_change_laz(str(path))
    assert np.allclose(back["xyz"], detected.xyz, atol=6e-5)
    assert np.array_equal(back["kind"], detected.kind) and np.array_equal(back["significant"], detected.significant)
    assert np.allclose(back["distance_m"], detected.distance_m, atol=1e-7, equal_nan=True)
    import laspy

    with laspy.open(path) as f:
        assert f.header.are_points_compressed and f.header.point_count == len(detected)
    assert not list(tmp_path.glob(".*part"))


def test_a_damaged_laz_is_named(tmp_path):
    bad = tmp_path / "change.laz"
    bad.write_bytes(b"LASF" + b"\0" * 50)
    with pytest.raises(change.ScanflowError, match="change.laz"):
        change.read_change_laz(str(bad))


def test_real_bunny_views_with_no_change(shared_data):
    """bun000 and bun045 of the Stanford bunny, placed by Stanford's own alignment: the same object,
    nothing changed. M3C2 at a 2 mm spacing, scales for a 15 cm object."""
    from drivers.ply import read as read_ply
    from drivers.stanford_conf import read_conf

    folder = shared_data("stanford_bunny_range_scans")
    poses = read_conf(folder / "bun.conf")
    views = {s: read_ply(folder / f"{s}.ply").xyz for s in ("bun000", "bun045")}
    earlier = change.Epoch({"bun000": views["bun000"]}, {"bun000": poses["bun000"]}, {})
    later = change.Epoch({"bun045": views["bun045"]}, {"bun045": poses["bun045"]}, {})
    params = stage_section("change", {"core_spacing_m": 0.002, "point_spacing_m": 0.0, "normal_radius_m": 0.004,
                                      "cylinder_radius_m": 0.003, "max_distance_m": 0.005,
                                      "free_space_tolerance_m": 0.002})  # fmt: skip
    r = change.detect(earlier, later, np.eye(4), None, params)
    s = r.summary()
    assert s["kinds"]["compared"] > 5000 and s["kinds"]["gone"] == 0 and s["kinds"]["new"] == 0
    assert s["significant_fraction"] <= 0.01, s
    assert s["significant_of_compared"] <= 0.013, s  # the views differ by up to 0.9 mm in places (the scanner)
