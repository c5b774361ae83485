"""scanflow.change_map on a synthetic room: the walls it finds, what it reports of them, the PNG, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scanflow.change_map import draw_change_map

STEP = 0.05  # core point spacing (m)
LX, LY, H = 6.0, 4.0, 3.0  # the room: x in [0, 6], y in [0, 4], z in [0, 3]


def _grid(a_len, b_len):
    a = np.arange(STEP / 2, a_len, STEP)  # cell centres: no point on an edge, so no point in two walls
    b = np.arange(STEP / 2, b_len, STEP)
    return np.meshgrid(a, b, indexing="ij")


def _room(seed=0):
    """Core points of 4 walls + floor, normals inward; a +20 mm bulge (significant) on the wall y = 4 in
    x 2..3 m, z 1..2 m; a gone patch on the wall x = 0; a not comparable patch on the wall x = 6; a new box
    face (too small for a wall) in the room and new points on the floor."""
    rng = np.random.default_rng(seed)
    parts = []  # (xyz, normal, name)
    y, z = _grid(LY, H)
    parts.append((np.column_stack([np.zeros(y.size), y.ravel(), z.ravel()]), (1, 0, 0), "x0"))
    parts.append((np.column_stack([np.full(y.size, LX), y.ravel(), z.ravel()]), (-1, 0, 0), "x6"))
    x, z = _grid(LX, H)
    parts.append((np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()]), (0, 1, 0), "y0"))
    parts.append((np.column_stack([x.ravel(), np.full(x.size, LY), z.ravel()]), (0, -1, 0), "y4"))
    x, y = _grid(LX, LY)
    parts.append((np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]), (0, 0, 1), "floor"))
    a, b = _grid(0.5, 0.5)  # a new cabinet front at y = 2 facing +y: 100 points, below wall_min_points
    parts.append((np.column_stack([1.0 + a.ravel(), np.full(a.size, 2.0), 0.2 + b.ravel()]), (0, 1, 0), "box"))

    xyz = np.concatenate([p for p, _, _ in parts])
    n0 = np.concatenate([np.tile(np.array(n, float), (len(p), 1)) for p, n, _ in parts])
    name = np.concatenate([[s] * len(p) for p, _, s in parts])
    xyz = xyz + n0 * rng.normal(0.0, 0.002, (len(xyz), 1))  # range noise along the normal
    normals = n0 + rng.normal(0.0, 0.03, n0.shape)  # estimated normals scatter ~2 degrees
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)

    n = len(xyz)
    distance = rng.normal(0.0, 0.001, n)
    lod = np.full(n, 0.004)
    significant = np.zeros(n, np.uint8)
    kind = np.zeros(n, np.uint8)
    square = (name == "y4") & (xyz[:, 0] > 2) & (xyz[:, 0] < 3) & (xyz[:, 2] > 1) & (xyz[:, 2] < 2)
    distance[square] = 0.02
    significant[square] = 1
    gone = (name == "x0") & (xyz[:, 1] > 1) & (xyz[:, 1] < 1.3) & (xyz[:, 2] > 2) & (xyz[:, 2] < 2.3)
    not_comparable = (name == "x6") & (xyz[:, 2] > 2.5)
    new = (name == "box") | ((name == "floor") & (np.hypot(xyz[:, 0] - 4, xyz[:, 1] - 2) < 0.3))
    kind[gone], kind[new], kind[not_comparable] = 1, 2, 3
    significant[gone | new] = 1  # flagged by the comparison, but no distance: not counted as significant
    distance[gone | new | not_comparable] = np.nan
    lod[gone | new | not_comparable] = np.nan
    return dict(xyz=xyz, normals=normals, distance_m=distance, lod_m=lod, significant=significant, kind=kind,
                name=name, square=square, gone=gone)  # fmt: skip


ARRAYS = ("xyz", "normals", "distance_m", "lod_m", "significant", "kind")
# name -> (azimuth of the normal, offset along it: cos(az) x + sin(az) y = offset)
TRUE_WALLS = {"x0": (0.0, 0.0), "x6": (180.0, -LX), "y0": (90.0, 0.0), "y4": (270.0, -LY)}


@pytest.fixture(scope="module")
def room():
    return _room()


@pytest.fixture(scope="module")
def drawn(room, tmp_path_factory):
    path = tmp_path_factory.mktemp("change_map") / "sub" / "change.png"  # parent made by the function
    walls = draw_change_map(str(path), *(room[k] for k in ARRAYS), limit_m=0.02, title="synthetic room",
                            scan_positions=[[1.5, 2.0], [4.5, 2.0]])  # fmt: skip
    return path, walls


def _ang(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _match(walls):
    """Each returned wall -> the name of the true wall with that azimuth (within 1 degree)."""
    out = {}
    for w in walls:
        names = [s for s, (az, _) in TRUE_WALLS.items() if _ang(w["azimuth_deg"], az) < 1.0]
        assert len(names) == 1, w
        out[names[0]] = w
    return out


def test_finds_the_four_walls_not_the_floor(room, drawn):
    _, walls = drawn
    assert len(walls) == 4
    by_name = _match(walls)
    assert set(by_name) == set(TRUE_WALLS)
    assert [w["index"] for w in walls] == [1, 2, 3, 4]
    for name, (az, offset) in TRUE_WALLS.items():
        w = by_name[name]
        assert _ang(w["azimuth_deg"], az) < 1.0
        assert abs(w["offset_m"] - offset) < 0.01
        assert w["points"] == int(np.count_nonzero(room["name"] == name))  # 4800 or 7200: all, nothing else
    assert [w["points"] for w in walls] == [7200, 7200, 4800, 4800]  # largest first
    assert _ang(walls[0]["azimuth_deg"], 90) < 1 and _ang(walls[1]["azimuth_deg"], 270) < 1  # tie: by azimuth


def test_significant_fraction_and_ranges(room, drawn):
    _, walls = drawn
    by_name = _match(walls)
    n_square = int(np.count_nonzero(room["square"]))
    assert n_square == 400
    assert abs(by_name["y4"]["significant_fraction"] - n_square / 7200) < 1e-9
    for name in ("x0", "x6", "y0"):  # x0 has gone points flagged significant: they have no distance
        assert by_name[name]["significant_fraction"] == 0.0
    # Seen from the room, the wall y = 4 (facing -y) runs with +x to the right, the wall y = 0 with -x.
    lo, hi = by_name["y4"]["u_range_m"]
    assert abs(lo - STEP / 2) < 0.01 and abs(hi - (LX - STEP / 2)) < 0.01
    lo, hi = by_name["y0"]["u_range_m"]
    assert abs(lo + LX - STEP / 2) < 0.01 and abs(hi + STEP / 2) < 0.01
    lo, hi = by_name["x0"]["u_range_m"]  # facing +x: u = y
    assert abs(lo - STEP / 2) < 0.01 and abs(hi - (LY - STEP / 2)) < 0.01
    for w in walls:
        lo, hi = w["z_range_m"]
        assert abs(lo - STEP / 2) < 0.01 and abs(hi - (H - STEP / 2)) < 0.01


def test_png_and_json(drawn):
    import matplotlib.image

    path, walls = drawn
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in path.parent.iterdir() if p.name != path.name]  # no temporary left behind
    image = matplotlib.image.imread(path)
    assert image.shape[0] >= 800 and image.shape[1] >= 1500 and image.shape[2] in (3, 4)
    rgb = image[..., :3].reshape(-1, 3)
    assert rgb.std(axis=0).max() > 0.05
    red = (rgb[:, 0] > 0.5) & (rgb[:, 1] < 0.3) & (rgb[:, 2] < 0.3)  # the +20 mm bulge, drawn dark red
    assert red.sum() > 200
    json.dumps(walls)  # plain Python values
    for w in walls:
        assert type(w["index"]) is int and type(w["points"]) is int
        assert all(type(v) is float for v in [w["azimuth_deg"], w["offset_m"], w["significant_fraction"],
                                              *w["u_range_m"], *w["z_range_m"]])  # fmt: skip


def test_deterministic(room, drawn, tmp_path):
    _, walls = drawn
    again = draw_change_map(str(tmp_path / "again.png"), *(room[k] for k in ARRAYS), limit_m=0.02,
                            title="synthetic room", scan_positions=[[1.5, 2.0], [4.5, 2.0]])  # fmt: skip
    assert again == walls


def test_max_walls_and_min_points(room, tmp_path):
    arrays = [room[k] for k in ARRAYS]
    two = draw_change_map(str(tmp_path / "two.png"), *arrays, limit_m=0.02, title="t", max_walls=2)
    assert [w["points"] for w in two] == [7200, 7200]
    # With 100 points enough, the new cabinet front (100 points at y = 2, facing +y) becomes a wall too.
    low = draw_change_map(str(tmp_path / "low.png"), *arrays, limit_m=0.02, title="t", max_walls=6, wall_min_points=100)
    assert len(low) == 5
    box = low[-1]
    assert box["points"] == 100 and _ang(box["azimuth_deg"], 90) < 1 and abs(box["offset_m"] - 2.0) < 0.01


@pytest.mark.parametrize("bad", ARRAYS)
def test_mismatched_lengths_name_the_array(room, tmp_path, bad):
    arrays = {k: room[k] for k in ARRAYS}
    arrays[bad] = arrays[bad][:-1]
    with pytest.raises(ValueError, match=bad):
        draw_change_map(str(tmp_path / "bad.png"), **arrays, limit_m=0.02, title="bad")
    assert not (tmp_path / "bad.png").exists()


def test_no_core_points(tmp_path):
    import matplotlib.image

    path = tmp_path / "empty.png"
    e3, e1 = np.zeros((0, 3)), np.zeros(0)
    walls = draw_change_map(str(path), e3, e3, e1, e1, np.zeros(0, np.uint8), np.zeros(0, np.uint8),
                            limit_m=0.01, title="empty")  # fmt: skip
    assert walls == []
    assert matplotlib.image.imread(path).shape[0] > 100


def test_no_walls_only_a_floor(tmp_path):
    x, y = _grid(2.0, 2.0)
    xyz = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    n = len(xyz)
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    walls = draw_change_map(str(tmp_path / "floor.png"), xyz, normals, np.zeros(n), np.full(n, 0.004),
                            np.zeros(n, np.uint8), np.zeros(n, np.uint8), limit_m=0.01, title="floor")  # fmt: skip
    assert walls == []
    assert (tmp_path / "floor.png").stat().st_size > 1000
