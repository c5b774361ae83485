"""The simulated scene: ranges against analytic planes, openings, wall thickness, materials, the
calibration chessboard, free space and speed."""

from __future__ import annotations

import pickle
import time

import numpy as np
import pytest

from simulator.scene import MAT, build_scene, chessboard_corners
from scanflow import se3

ROOM = {"id": "r", "x": [0.0, 6.0], "y": [0.0, 4.0], "height_m": 3.0}


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_dirs(n, seed=0):
    return unit(np.random.default_rng(seed).normal(size=(n, 3)))


@pytest.fixture(scope="module")
def two_rooms():
    """A (0..6 x 0..4) and B (6.3..10 x 0..4) share the wall x 6..6.3, with a door at y 2; a column in B."""
    spec = {
        "wall_thickness_m": 0.3,
        "rooms": [
            {"id": "A", "x": [0, 6], "y": [0, 4], "height_m": 3.0, "floor": "mosaic", "walls": "fresco"},
            {"id": "B", "x": [6.3, 10], "y": [0, 4], "height_m": 3.0, "columns": [[8.0, 1.0]]},
        ],
        "doors": [{"at": [6.15, 2.0], "width_m": 1.0, "height_m": 2.2}],
    }
    return build_scene(spec, seed=3)


def test_ranges_match_analytic_planes():
    scene = build_scene({"rooms": [ROOM]}, seed=1)
    o = np.array([2.0, 1.5, 1.2])
    d = random_dirs(40000)
    eps = 1e-3  # stay off the edges, where the nearer plane is ambiguous
    with np.errstate(divide="ignore"):
        cases = (  # plane, analytic range, box the hit must fall in, normal
            ("floor", 1.2 / -d[:, 2], ([eps, eps, -1], [6 - eps, 4 - eps, 1]), [0, 0, 1]),
            ("ceiling", 1.8 / d[:, 2], ([eps, eps, 2], [6 - eps, 4 - eps, 4]), [0, 0, -1]),
            ("wall x=6", 4.0 / d[:, 0], ([5, eps, eps], [7, 4 - eps, 3 - eps]), [-1, 0, 0]),
        )
    for name, t, (lo, hi), normal in cases:
        with np.errstate(invalid="ignore"):
            p = o + t[:, None] * d
            sel = np.flatnonzero((t > 0) & np.all((p > lo) & (p < hi), axis=1))
        assert len(sel) > 1000, name
        hits = scene.cast(np.tile(o, (len(sel), 1)), d[sel])
        err = np.abs(hits.t - t[sel])
        assert err.max() < 1e-5, (name, err.max())
        assert np.abs(hits.normal - normal).max() < 1e-9, name
        assert np.abs(hits.point - p[sel]).max() < 1e-5, name
        assert hits.t.dtype == np.float64 and hits.prim.dtype == np.int64 and hits.normal.dtype == np.float64


def test_every_ray_from_inside_hits_and_normals_face_the_ray():
    scene = build_scene({"rooms": [dict(ROOM, ceiling="vault", pilasters=True, niches=2)]}, seed=2)
    d = random_dirs(20000, 1)
    hits = scene.cast(np.tile([3.0, 2.0, 1.5], (len(d), 1)), d)
    assert hits.hit.all()  # a closed room: no leaks at seams
    assert np.all(np.einsum("ij,ij->i", hits.normal, d) < 0)
    assert np.allclose(np.linalg.norm(hits.normal, axis=1), 1.0)


def test_vault_crown_and_open_sky():
    spec = {
        "rooms": [
            dict(ROOM, ceiling="vault"),
            {"id": "court", "x": [0, 6], "y": [4.3, 10], "outdoor": True, "margin_m": 5},
        ]
    }
    scene = build_scene(spec, seed=1)
    up = np.array([[0.0, 0.0, 1.0]])
    crown = scene.cast(np.array([[3.0, 2.0, 1.0]]), up)  # barrel along x: rise 2 m over 4 m span
    assert abs(crown.t[0] - (3.0 + 2.0 - 1.0)) < 1e-9
    assert scene.materials[scene.material[crown.prim[0]]] == "ceiling"
    sky = scene.cast(np.array([[3.0, 7.0, 1.0]]), up)
    assert np.isinf(sky.t[0]) and sky.prim[0] == -1
    ground = scene.cast(np.array([[-4.0, 7.0, 1.0]]), -up)  # inside the 5 m margin
    assert abs(ground.t[0] - 1.0) < 1e-9
    assert scene.materials[scene.material[ground.prim[0]]] == "gravel"
    beyond = scene.cast(np.array([[-6.0, 7.0, 1.0]]), -up)
    assert np.isinf(beyond.t[0])


def test_door_passes_and_frame_blocks(two_rooms):
    scene = two_rooms
    o = np.array([[3.0, 2.0, 1.0], [3.0, 2.0 + 0.5 + 0.1, 1.0], [3.0, 2.0, 2.5], [3.0, 2.0 - 0.6, 1.0]])
    hits = scene.cast(o, np.tile([1.0, 0.0, 0.0], (4, 1)))
    assert abs(hits.t[0] - 7.0) < 1e-9  # through the door to B's far wall x = 10
    assert abs(hits.t[1] - 3.0) < 1e-9  # 0.1 m beside the jamb: the wall
    assert abs(hits.t[2] - 3.0) < 1e-9  # above the door: the lintel
    assert abs(hits.t[3] - 3.0) < 1e-9
    door = scene.doors[0]
    assert door["rooms"] == ["A", "B"] and door["at"] == [6.15, 2.0] and door["normal"] == [1.0, 0.0]


def test_wall_thickness_by_rays():
    spec = {
        "wall_thickness_m": 0.3,
        "rooms": [
            {"id": "A", "x": [0, 6], "y": [0, 4], "height_m": 3.0},
            {"id": "B", "x": [6.3, 10], "y": [0, 4], "height_m": 3.0},
            {"id": "C", "x": [12, 15], "y": [0, 4], "height_m": 3.0, "wall_thickness_m": 0.22},
        ],
    }
    scene = build_scene(spec, seed=0)
    assert scene.thinnest_wall_m == 0.22
    for start, d, expected in (
        ([3.0, 1.0, 1.5], [1.0, 0, 0], 0.3),  # the wall A and B share
        ([8.0, 1.0, 1.5], [0, -1.0, 0], 0.3),  # B's south wall
        ([13.0, 1.0, 1.5], [-1.0, 0, 0], 0.22),
    ):  # C's west wall
        d = np.array([d])
        enter = scene.cast(np.array([start]), d)
        exit_ = scene.cast(enter.point + 1e-4 * d, d)
        thickness = np.linalg.norm(exit_.point - enter.point)
        assert abs(thickness - expected) < 1e-6, (start, thickness)
        assert np.allclose(exit_.normal, -d)  # the slab's far face, seen from inside it
        beyond = scene.cast(exit_.point + 1e-4 * d, d)
        if expected == 0.3 and d[0, 0] > 0:
            assert abs(beyond.t[0] + 1e-4 - 3.7) < 1e-6  # then B's interior up to its east wall


def test_materials_are_pure_functions_of_point_and_seed(two_rooms):
    scene = two_rooms
    d = random_dirs(50000, 5)
    hits = scene.cast(np.tile([3.0, 2.0, 1.5], (len(d), 1)), d)
    r1, c1 = scene.surface(hits.point, hits.prim)
    r2, c2 = scene.surface(hits.point[::-1], hits.prim[::-1])  # other order, other grouping
    assert np.array_equal(r1, r2[::-1]) and np.array_equal(c1, c2[::-1])
    assert r1.dtype == np.float32 and c1.dtype == np.uint8 and c1.shape == (len(d), 3)
    assert r1.min() >= 0 and r1.max() <= 0.85
    again = build_scene(
        {
            "rooms": [
                {"id": "A", "x": [0, 6], "y": [0, 4], "height_m": 3.0, "floor": "mosaic", "walls": "fresco"},
                {"id": "B", "x": [6.3, 10], "y": [0, 4], "height_m": 3.0, "columns": [[8.0, 1.0]]},
            ],
            "doors": [{"at": [6.15, 2.0], "width_m": 1.0, "height_m": 2.2}],
        },
        seed=3,
    )
    h2 = again.cast(np.tile([3.0, 2.0, 1.5], (len(d), 1)), d)
    assert np.array_equal(h2.prim, hits.prim)
    r3, c3 = again.surface(h2.point, h2.prim)
    assert np.array_equal(r1, r3) and np.array_equal(c1, c3)
    # fresco walls: 0.3-0.7 with structure
    fresco = scene.material[hits.prim] == MAT["fresco"]
    assert fresco.sum() > 10000
    assert r1[fresco].min() >= 0.3 - 1e-6 and r1[fresco].max() <= 0.7 + 1e-6 and r1[fresco].std() > 0.04
    assert len(np.unique(c1[fresco] // 32, axis=0)) > 20  # many hues, not one wash


def floor_patch(scene, x0, y0, size=4.0, step=0.01):
    xs = x0 + np.arange(0, size, step)
    ys = y0 + np.arange(0, size, step)
    X, Y = np.meshgrid(xs, ys)
    o = np.stack([X.ravel(), Y.ravel(), np.full(X.size, 1.0)], 1)
    hits = scene.cast(o, np.tile([0.0, 0.0, -1.0], (X.size, 1)))
    assert np.all(scene.material[hits.prim] == MAT["mosaic"])
    refl, rgb = scene.surface(hits.point, hits.prim)
    return refl.reshape(X.shape), rgb.reshape(X.shape + (3,))


@pytest.mark.parametrize("seed", [0, 7])
def test_mosaic_is_strong_and_not_periodic(seed):
    spec = {"rooms": [{"id": "hall", "x": [0, 8], "y": [0, 7], "height_m": 4.0, "floor": "mosaic"}]}
    scene = build_scene(spec, seed=seed)
    refl, rgb = floor_patch(scene, 2.0, 1.5)
    assert refl.std() > 0.1
    assert np.percentile(refl, 2) < 0.15 and np.percentile(refl, 98) > 0.7
    # colour follows reflectance (dark tesserae are dark)
    lum = rgb.astype(float) @ [0.3, 0.59, 0.11]
    assert np.corrcoef(lum.ravel(), refl.ravel())[0, 1] > 0.8
    # normalised autocorrelation (zero-padded FFT, divided by the overlap): no peak beyond 10 cm
    a = refl - refl.mean()
    n = a.shape[0]
    spec_ = np.fft.rfft2(a, s=(2 * n, 2 * n))
    ac = np.fft.irfft2(np.abs(spec_) ** 2, s=(2 * n, 2 * n))
    overlap = np.fft.irfft2(np.abs(np.fft.rfft2(np.ones_like(a), s=(2 * n, 2 * n))) ** 2, s=(2 * n, 2 * n))
    ac = np.fft.fftshift(ac / np.maximum(overlap, 1) / a.var())
    overlap = np.fft.fftshift(overlap)
    dy, dx = np.mgrid[-n:n, -n:n]
    far = (np.hypot(dx, dy) > 10) & (overlap > 0.25 * overlap.max())  # shifts up to 2 m
    assert abs(ac[n, n] - 1) < 1e-6
    print(f"seed {seed}: max autocorrelation beyond 10 cm = {ac[far].max():.3f}")
    assert ac[far].max() < 0.5


def test_different_seed_changes_the_mosaic():
    spec = {"rooms": [{"id": "hall", "x": [0, 8], "y": [0, 7], "height_m": 4.0, "floor": "mosaic"}]}
    a, _ = floor_patch(build_scene(spec, seed=1), 2.0, 1.5, size=1.0)
    b, _ = floor_patch(build_scene(spec, seed=2), 2.0, 1.5, size=1.0)
    assert np.mean(a != b) > 0.5
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.2


def test_marker_outshines_everything_else():
    spec = {
        "rooms": [
            {
                "id": "r",
                "x": [0, 8],
                "y": [0, 6],
                "height_m": 4.0,
                "floor": "mosaic",
                "walls": "fresco",
                "columns": [[2, 2]],
                "pilasters": True,
            }
        ],
        "occluders": [{"type": "chandelier", "at": [4.0, 3.0, 3.2]}, {"type": "statue", "at": [6, 5]}],
        "markers": [
            {"id": "M1", "at": [0.0, 3.0, 2.0], "normal": [1, 0, 0], "radius_m": 0.05},
            {"id": "M2", "at": [8.0, 2.0, 1.5], "normal": [-1, 0, 0]},
        ],
    }
    scene = build_scene(spec, seed=4)
    assert [m["id"] for m in scene.markers] == ["M1", "M2"]
    assert np.allclose(scene.markers[0]["centre"], [0.002, 3.0, 2.0])
    # a scanner-like grid: 0.1 deg in azimuth and elevation from the room's middle
    az, el = np.meshgrid(np.radians(np.arange(-180, 180, 0.1)), np.radians(np.arange(-40, 60, 0.1)))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    hits = scene.cast(np.tile([4.0, 3.2, 1.5], (len(d), 1)), d)
    refl, _ = scene.surface(hits.point, hits.prim)
    marker = scene.material[hits.prim] == MAT["marker"]
    assert marker.sum() > 20
    assert np.all(refl[marker] == np.float32(0.99))
    others = refl[hits.hit & ~marker]
    assert np.percentile(others, 99.9) < 0.99 and others.max() <= 0.85


def board_pose():
    """A board 2 m in front of (3, 2, 1.2) along +x, facing back at it, y down, tilted a little."""
    z = unit([-1.0, 0.15, 0.1])
    x = unit(np.cross([0, 0, -1.0], z))
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = [5.0, 2.3, 1.5]
    return T


def test_chessboard_corners_and_squares():
    base = build_scene({"rooms": [ROOM]}, seed=1)
    board = {
        "type": "chessboard",
        "T_site_board": board_pose().tolist(),
        "cols": 9,
        "rows": 6,
        "square_m": 0.08,
        "margin_m": 0.06,
        "thickness_m": 0.02,
    }
    scene = base.with_objects([board], seed=5)
    assert len(scene.triangles) > len(base.triangles) and scene.seed == base.seed
    corners = chessboard_corners(board)
    assert np.array_equal(scene.chessboard_corners(board), corners)
    assert np.array_equal(chessboard_corners(scene.objects[0]), corners)
    assert corners.shape == (54, 3)
    T = board_pose()
    assert np.allclose(corners[0], T[:3, 3]) and np.allclose(corners[1] - corners[0], 0.08 * T[:3, 0])
    assert np.allclose(corners[9] - corners[0], 0.08 * T[:3, 1])  # row-major, i fastest along x
    cam = np.array([3.0, 2.0, 1.2])
    d = unit(corners - cam)
    hits = scene.cast(np.tile(cam, (len(d), 1)), d)
    assert np.abs(hits.t - np.linalg.norm(corners - cam, axis=1)).max() < 1e-6
    assert np.all(scene.material[hits.prim] == MAT["chessboard"])
    # square (a, b) spans x in [(a-1) s, a s]: (0, 0) lies before the first inner corner, black
    a, b = np.meshgrid(np.arange(10), np.arange(7))
    centres = (
        np.stack([(a.ravel() - 0.5) * 0.08, (b.ravel() - 0.5) * 0.08, np.zeros(a.size)], 1) @ T[:3, :3].T + T[:3, 3]
    )
    margin = np.array([[-0.08 - 0.03, 0.2, 0.0], [0.3, 6 * 0.08 + 0.03, 0.0]]) @ T[:3, :3].T + T[:3, 3]
    pts = np.vstack([centres, margin])
    hits = scene.cast(np.tile(cam, (len(pts), 1)), unit(pts - cam))
    refl, rgb = scene.surface(hits.point, hits.prim)
    black = ((a + b).ravel() % 2) == 0
    assert black[0]
    assert np.all(refl[:70][black] == np.float32(0.05)) and np.all(rgb[:70][black] == 20)
    assert np.all(refl[:70][~black] == np.float32(0.85)) and np.all(rgb[:70][~black] == 235)
    assert np.all(refl[70:] == np.float32(0.85))
    # the board stands on a tripod whose legs reach the floor under it
    board_owner = scene.owner[hits.prim[0]]
    mount = scene.vertices[scene.triangles[scene.owner == board_owner]].reshape(-1, 3)
    assert -0.02 < mount[:, 2].min() < 1e-9  # leg ends are slanted discs, a few mm into the floor
    centre = corners.mean(axis=0)
    assert np.all(np.linalg.norm(mount[:, :2] - centre[:2], axis=1) < 1.0)
    assert not scene.is_free(centre[None, :2])[0] and base.is_free(centre[None, :2])[0]
    assert len(scene.objects) == 1 and scene.objects[0]["cols"] == 9


@pytest.mark.parametrize("tilt_deg", [-40.0, -20.0, 0.0, 20.0, 40.0])
def test_the_board_mount_stays_behind_a_tilted_board(tilt_deg):
    """Nothing of the mount (arm, post, tripod) lies in front of the board's face, whichever way the board
    is tilted about its horizontal axis: every point of a fine grid over the face, seen along the face's
    normal from 1.5 m, is the chessboard. With a fixed 6 cm arm the post came through a board facing 40
    degrees downwards (the demo's intrinsic photo board_00)."""
    base = build_scene({"rooms": [ROOM]}, seed=1)
    z = unit([-1.0, 0.0, 0.0])
    x = unit(np.cross([0, 0, -1.0], z))
    T = np.eye(4)
    T[:3, :3] = se3.from_axis_angle(x, np.radians(tilt_deg))[:3, :3] @ np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = [4.0, 2.3, 1.4]
    board = {"type": "chessboard", "T_site_board": T.tolist(), "cols": 9, "rows": 6, "square_m": 0.08}
    scene = base.with_objects([board], seed=5)
    u, v = np.meshgrid(np.linspace(-0.075, 8 * 0.08 + 0.075, 60), np.linspace(-0.075, 5 * 0.08 + 0.075, 40))
    face = se3.transform_points(T, np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1))
    normal = T[:3, 2]
    hits = scene.cast(face + 1.5 * normal, np.broadcast_to(-normal, face.shape))
    assert np.all(scene.material[hits.prim] == MAT["chessboard"]), f"{np.sum(scene.material[hits.prim] != MAT['chessboard'])} face points covered"
    assert np.abs(hits.t - 1.5).max() < 1e-6
    assert (T[2, 2] < -0.5) == (tilt_deg == -40.0)  # the steepest case faces downwards (the one that failed)


def test_is_free(two_rooms):
    scene = two_rooms
    xy = np.array(
        [
            [3.0, 2.0],  # A's centre
            [6.15, 1.0],  # inside the shared wall
            [8.0, 1.0],  # B's column
            [8.0, 1.4],  # 0.4 from the column axis: 0.2 from its surface
            [0.15, 2.0],  # 0.15 from A's west wall
            [-3.0, 2.0],  # outside every room
            [6.15, 2.0],  # in the doorway: not a room interior
            [8.0, 3.0],
        ]
    )
    assert scene.is_free(xy).tolist() == [True, False, False, False, False, False, False, True]
    assert scene.is_free(xy[[3, 4]], clearance=0.1).tolist() == [True, True]


def test_facts_and_plot(two_rooms):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = two_rooms
    assert [r["id"] for r in scene.rooms] == ["A", "B"]
    assert scene.rooms[0]["x"] == [0.0, 6.0] and scene.rooms[0]["floor_z"] == 0.0 and not scene.rooms[0]["outdoor"]
    lo, hi = scene.bounds
    assert np.allclose(lo, [-0.3, -0.3, -0.2]) and np.allclose(hi, [10.3, 4.3, 3.2])
    fig, ax = plt.subplots()
    scene.plot_top_view(ax)
    assert len(ax.collections) >= 2 and ax.get_aspect() == 1.0
    plt.close(fig)
    clone = pickle.loads(pickle.dumps(scene))
    h = clone.cast(np.array([[3.0, 2.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert abs(h.t[0] - 7.0) < 1e-9


def test_windows_chandeliers_niches_and_pilasters():
    spec = {
        "rooms": [{"id": "r", "x": [0, 8], "y": [0, 6], "height_m": 4.0, "pilasters": True, "niches": 2}],
        "windows": [{"at": [4.0, -0.15], "z": [1.5, 3.0], "width_m": 1.5}],
        "occluders": [
            {"type": "chandelier", "at": [4.0, 3.0, 3.2]},
            {"type": "tripod", "at": [3.0, 1.0]},
            {"type": "cabinet", "at": [1.0, 5.0], "size": [1.2, 0.5, 1.8], "yaw_deg": 30},
        ],
    }
    scene = build_scene(spec, seed=9)
    assert scene.windows == [[4.0, -0.15, 2.25]] and scene.chandeliers == [[4.0, 3.0, 3.2]]
    o = np.array([[4.0, 3.0, 2.25], [4.0, 3.0, 1.0], [4.3, 3.0, 3.5]])  # (not through the chandelier's rod)
    hits = scene.cast(o, np.tile([0.0, -1.0, 0.0], (3, 1)))
    assert np.isinf(hits.t[0])  # through the window: nothing outside
    assert abs(hits.t[1] - 3.0) < 1e-9 and abs(hits.t[2] - 3.0) < 1e-9
    # pilasters: 0.12 proud of the walls, about every 2.5 m (east wall, 6 m: one, at y = 3)
    east = scene.cast(np.array([[6.0, 3.0, 1.0], [6.0, 2.5, 1.0]]), np.tile([1.0, 0.0, 0.0], (2, 1)))
    assert np.allclose(east.t, [2.0 - 0.12, 2.0])
    # niches: 0.25 deep recesses 0.8-2.2 m high (faces parallel to the wall, behind its inner plane)
    d = random_dirs(200000, 3)
    hits = scene.cast(np.tile([4.0, 3.0, 1.5], (len(d), 1)), d)
    p, n = hits.point, hits.normal
    with np.errstate(invalid="ignore"):
        past = np.stack([-p[:, 0], p[:, 0] - 8, -p[:, 1], p[:, 1] - 6], 1)
    which = np.nan_to_num(past, nan=-1).argmax(1)
    depth = np.nan_to_num(past, nan=-1).max(1)
    facing = np.abs(n[np.arange(len(n)), which // 2]) > 0.999
    recess = hits.hit & (depth > 0.05) & facing
    assert recess.sum() > 100
    assert np.allclose(depth[recess], 0.25)
    assert p[recess, 2].min() > 0.8 - 1e-9 and p[recess, 2].max() < 2.2 + 1e-9
    # behind a niche's back: the full wall thickness (the wall bulges outward there)
    k = np.flatnonzero(recess)[0]
    out = -n[k]
    back = scene.cast(p[k][None] + 1e-4 * out, out[None])
    assert abs(back.t[0] + 1e-4 - 0.3) < 1e-6
    assert scene.thinnest_wall_m == 0.3
    # chandelier ring blocks a ray at its rim
    ring = scene.cast(np.array([[4.5, 3.0, 1.5]]), np.array([[0.0, 0.0, 1.0]]))
    assert abs(ring.t[0] - (3.2 - 0.02 - 1.5)) < 2e-3
    assert scene.materials[scene.material[ring.prim[0]]] == "metal"


def test_spec_errors_name_the_key():
    bad = [
        ({"rooms": [ROOM, dict(ROOM, id="b", colour="red")]}, "scene.rooms[1].colour: unknown key"),
        ({"rooms": [dict(ROOM, x=[6, 0])]}, "scene.rooms[0].x: expected [min, max]"),
        ({"rooms": [dict(ROOM, x="wide")]}, "scene.rooms[0].x: expected [min, max]"),
        ({"rooms": [dict(ROOM, ceiling="dome")]}, "scene.rooms[0].ceiling: expected one of"),
        ({"rooms": [ROOM], "doors": [{"at": [3, 2]}]}, "scene.doors[0].at: not inside any wall"),
        ({"rooms": [ROOM], "occluders": [{"type": "sofa", "at": [1, 1]}]}, "scene.occluders[0].type"),
        ({"rooms": [ROOM], "markers": [{"id": "M", "at": [0, 1, 1], "normal": [0, 0, 0]}]}, "scene.markers[0].normal"),
        ({"rooms": [ROOM], "extra": 1}, "scene.extra: unknown key"),
        ({"rooms": [dict(ROOM, height_m=True)]}, "scene.rooms[0].height_m: expected a number"),
    ]
    for spec, message in bad:
        with pytest.raises(ValueError) as err:
            build_scene(spec, seed=0)
        assert str(err.value).startswith(message), (message, str(err.value))


def twelve_rooms():
    rooms, doors, occluders = [], [], []
    for i in range(4):
        for j in range(3):
            x0, y0 = i * 5.3, j * 4.3
            k = len(rooms)
            rooms.append(
                {
                    "id": f"r{k}",
                    "x": [x0, x0 + 5],
                    "y": [y0, y0 + 4],
                    "height_m": 3.5 + 0.5 * (k % 2),
                    "ceiling": ("flat", "vault", "none")[k % 3],
                    "floor": ("mosaic", "plain")[k % 2],
                    "walls": ("fresco", "plaster", "stone")[k % 3],
                    "pilasters": k % 2 == 0,
                    "columns": [[x0 + 1.5, y0 + 1.5]],
                }
            )
            occluders.append({"type": ("tripod", "cabinet", "statue")[k % 3], "at": [x0 + 3.5, y0 + 2.5]})
            if i < 3:
                doors.append({"at": [x0 + 5.15, y0 + 2.0], "width_m": 1.0, "height_m": 2.2})
            if j < 2:
                doors.append({"at": [x0 + 2.5, y0 + 4.15], "width_m": 1.2, "height_m": 2.4})
    rooms.append({"id": "court", "x": [0, 20.9], "y": [13.2, 20], "outdoor": True, "columns": [[5, 16]]})
    occluders.append({"type": "chandelier", "at": [2.5, 2.0, 3.0]})
    return {
        "rooms": rooms,
        "doors": doors,
        "occluders": occluders,
        "markers": [{"id": "M1", "at": [0, 1, 1.5], "normal": [1, 0, 0]}],
    }


def test_coincident_faces_agree():
    """Where two rooms' wall pieces overlap (shared walls of rooms of different heights), the coplanar
    faces must carry the same material and owner, or the texture would flicker between them."""
    scene = build_scene(twelve_rooms(), seed=11)
    n = scene.normals
    axis = np.abs(n).argmax(1)
    aligned = np.abs(n).max(1) > 1 - 1e-12
    tri = scene.vertices[scene.triangles]
    offset = np.round(tri[np.arange(len(tri)), 0, axis], 6)
    sign = np.sign(n[np.arange(len(n)), axis])
    groups = {}
    for i in np.flatnonzero(aligned):
        groups.setdefault((axis[i], sign[i], offset[i]), []).append(i)
    overlapping = conflicts = 0
    for (ax, _, _), ids in groups.items():
        ids = np.array(ids)
        keep = [a for a in range(3) if a != ax]
        lo = tri[ids][:, :, keep].min(1)
        hi = tri[ids][:, :, keep].max(1)
        w = np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None])
        over = np.triu((w > 1e-6).all(-1), 1)
        same_face = ids[:, None] // 2 == ids[None] // 2
        over &= ~same_face
        overlapping += over.sum()
        differ = (scene.material[ids][:, None] != scene.material[ids][None]) | (
            scene.owner[ids][:, None] != scene.owner[ids][None]
        )
        conflicts += (over & differ).sum()
    assert overlapping > 0  # the layout does have overlapping pieces
    assert conflicts == 0


def test_twelve_room_scene_casts_a_million_rays():
    """Times are printed, not asserted (a busy machine must not fail a test): bench/ holds the targets."""
    import open3d  # noqa: F401  (imported before timing: ~0.9 s once per process, not the scene's cost)

    spec = twelve_rooms()
    t0 = time.perf_counter()
    scene = build_scene(spec, seed=11)
    scene.cast(np.zeros((1, 3)), np.array([[1.0, 0, 0]]))  # the Embree scene is built on first use
    t_build = time.perf_counter() - t0
    d = random_dirs(1_000_000, 2)
    o = np.broadcast_to([7.5, 6.0, 1.5], d.shape)  # how the scanner and camera call it
    t0 = time.perf_counter()
    hits = scene.cast(o, d)
    t_cast = time.perf_counter() - t0
    refl, rgb = scene.surface(hits.point, hits.prim)
    t_total = time.perf_counter() - t0
    print(
        f"\n12 rooms: {len(scene.triangles)} triangles, build {t_build:.3f} s; 1M rays: cast {t_cast:.3f} s, "
        f"cast + surface {t_total:.3f} s"
    )
    assert hits.hit.mean() > 0.5 and refl[hits.hit].std() > 0.05


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_value_noise_gives_the_numpy_bits(dtype):
    """The textures' value noise runs as a compiled loop (simulator/kernels.py); it must give the bits of
    the numpy version, over spread points (hashes per point) and dense ones (lattice tables), negatives too."""
    from simulator import scene as S

    rng = np.random.default_rng(5)
    spread = rng.uniform(-60, 60, (2, 50_000)).astype(dtype)  # far more cells than points: hashed per point
    dense = rng.uniform(-0.3, 0.2, (2, 50_000)).astype(dtype)  # a few cells: the lattice-table path
    for x, y in (spread, dense):
        for scale, salt in ((0.05, 0x1234ABCD), (0.5, 7), (2.0, 0xFFFFFFFF)):
            got, ref = S._vnoise(x, y, scale, salt), S._vnoise_numpy(x, y, scale, salt)
            assert got.dtype == ref.dtype == np.float32 and np.array_equal(got, ref)
            assert 0.0 <= got.min() and got.max() < 1.0
    assert S._vnoise(spread[0], spread[1], 0.5, 7).std() > 0.1  # noise, not a constant
    # the weighted octave sum as _fbm forms it
    total = np.zeros(len(dense[0]), np.float32)
    S._vnoise_add(dense[0], dense[1], 0.15, 99, np.float32(0.35), total)
    assert np.array_equal(total, np.float32(0.35) * S._vnoise_numpy(dense[0], dense[1], 0.15, 99))


def test_compiled_fresco_paint_gives_the_numpy_bits(two_rooms):
    """The fresco walls are painted by a compiled loop (kernels.fresco_paint) that keeps what is constant on
    a panel from the previous point; it must give the bits of the numpy version, for points in image order
    (runs of one panel), shuffled (a new panel at nearly every point) and few (no lattice tables)."""
    from simulator import scene as S

    scene = two_rooms
    # a 400 x 300 "photo" from room A's middle, looking at its -y wall: rows of points along the wall
    az, el = np.meshgrid(np.radians(np.linspace(-170, -10, 400)), np.radians(np.linspace(55, -35, 300)))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    hits = scene.cast(np.array([[3.0, 2.0, 1.3]]), dirs)
    on = np.flatnonzero(scene.material[np.maximum(hits.prim, 0)] == MAT["fresco"])
    on = on[hits.prim[on] >= 0]
    p, prim = hits.point[on].astype(np.float32), hits.prim[on]
    n, own = scene._normals32[prim], scene.owner[prim]
    u, z, ax = S._uv(p, n)
    z = z - scene._own_floor[own]
    side = np.take_along_axis(n, ax[:, None], 1)[:, 0] > 0
    key = (own.astype(np.int64) + 1) * 8 + ax * 2 + side
    salt = S._salt(scene.seed, "fresco")
    shuffle = np.random.default_rng(2).permutation(len(u))
    for sel in (slice(None), shuffle, shuffle[:500]):
        rgb, mottle = S._fresco_paint(scene, u[sel], z[sel], key[sel], salt)
        ref_rgb, ref_mottle = S._fresco_paint_numpy(scene, u[sel], z[sel], key[sel], salt)
        assert rgb.dtype == ref_rgb.dtype == np.float32 and np.array_equal(rgb, ref_rgb)
        assert np.array_equal(mottle, ref_mottle)
    # every part of the paint was exercised: the dado, the frieze, and the palette's colours on the panels
    assert (z < 0.9).sum() > 1000 and (z > 2.5).sum() > 1000
    rgb, _ = S._fresco_paint(scene, u, z, key, salt)
    panel = (z > 1.0) & (z < 2.4)
    assert len(np.unique(rgb[panel], axis=0)) >= 5


def test_compiled_hit_refinement_gives_the_numpy_bits(two_rooms):
    """Embree's float32 hits are refined to float64 ranges by a compiled loop (kernels.refine_hits); it must
    give the bits of the numpy version (Scene._refine_numpy): one origin (a strided column of a pose, as the
    scanner passes it) or one per ray, a board tilted both ways (normals with three non-zero components,
    where the order of a dot product's sum shows), misses and grazing rays included."""
    import open3d as o3d

    T = np.eye(4)
    T[:3, :3] = se3.from_axis_angle(unit([0.3, -0.5, 0.8]), 2.2)[:3, :3]
    T[:3, 3] = [3.5, 2.2, 1.3]
    board = {"type": "chessboard", "T_site_board": T.tolist(), "cols": 9, "rows": 6, "square_m": 0.08}
    scene = two_rooms.with_objects([board], seed=5)
    rng = np.random.default_rng(4)
    d = random_dirs(200_000, seed=4)
    d[:2000, 2] = rng.uniform(-1e-6, 1e-6, 2000)  # grazing the floor and ceiling planes
    d = unit(d)
    pose = np.eye(4)
    pose[:3, 3] = [3.0, 2.0, 1.2]
    per_ray = np.column_stack([rng.uniform(0.2, 9.8, len(d)), rng.uniform(0.2, 3.8, len(d)), rng.uniform(0.1, 2.9, len(d))])
    per_ray[:5000] = (-5.0, 2.0, 1.0)  # outside the rooms: the rays with d_x < 0 leave the scene
    for o in (np.broadcast_to(pose[:3, 3], d.shape), per_ray):
        rays = np.empty((len(d), 6), np.float32)
        rays[:, :3], rays[:, 3:] = o, d
        ans = scene._raycaster().cast_rays(o3d.core.Tensor.from_numpy(rays))
        t_hit, prim_hit = ans["t_hit"].numpy(), ans["primitive_ids"].numpy()
        got, ref = scene._refine(t_hit, prim_hit, o, d), scene._refine_numpy(t_hit, prim_hit, o, d)
        assert np.array_equal(got.t, ref.t) and np.array_equal(got.prim, ref.prim) and np.array_equal(got.normal, ref.normal)
        assert (np.abs(got.normal) > 0.05).all(axis=1).sum() > 200  # on the tilted board
        if o is per_ray:
            assert (got.prim < 0).sum() > 1000 and np.isinf(got.t[got.prim < 0]).all() and not got.normal[got.prim < 0].any()
        hit = got.prim >= 0
        assert (got.t[hit] != t_hit[hit]).mean() > 0.5  # the ranges were refined, not Embree's copied


def test_compiled_grouping_and_ray_points_give_the_numpy_results():
    """Scene.surface groups points by material with a compiled counting sort (kernels.group_by_material):
    the order of a stable argsort, misses left out; camera._shade forms the hit points with
    kernels.points_along: the bits of numpy's (origin + d t) in float64, then float32."""
    from simulator import kernels

    rng = np.random.default_rng(8)
    material = rng.integers(0, 9, 500).astype(np.int8)
    prim = rng.integers(-1, 500, 100_000)
    counts, order = np.zeros(9, np.int64), np.empty(int((prim >= 0).sum()), np.int64)
    kernels.group_by_material(prim, material, counts, order)
    mat = np.where(prim >= 0, material[np.maximum(prim, 0)], -1).astype(np.int8)
    ref = np.argsort(mat, kind="stable")[int((prim < 0).sum()) :]
    assert np.array_equal(order, ref) and np.array_equal(counts, np.bincount(mat[prim >= 0], minlength=9))
    rows = rng.normal(size=(1000, 3)).astype(np.float32)
    gathered, back = np.empty_like(rows[:500]), np.zeros_like(rows)
    index = rng.permutation(1000)[:500]
    kernels.gather_rows(rows, index, gathered)
    kernels.scatter_rows(gathered, index, back)
    assert np.array_equal(gathered, rows[index]) and np.array_equal(back[index], rows[index]) and not back[np.setdiff1d(np.arange(1000), index)].any()
    origin, d, t = np.array([3.1, -2.7, 1.33]), random_dirs(100_000, seed=9), rng.uniform(0.1, 90.0, 100_000)
    points = np.empty((len(d), 3), np.float32)
    kernels.points_along(origin, d, t, points)
    assert np.array_equal(points, (origin + d * t[:, None]).astype(np.float32))


def test_compiled_mosaic_gives_the_numpy_bits():
    """The mosaic floors are painted by compiled loops (kernels.mosaic_centres, mosaic_paint) that keep
    a tessera's class from the previous point; they must give the bits of the numpy version over a room
    with every kind of motif (rings, discs, a frame, meander and wave bands), in image order and shuffled."""
    from simulator import scene as S

    room = {"id": "hall", "x": [0, 7], "y": [0, 5], "height_m": 3.0, "floor": "mosaic"}
    seed = next(s for s in range(200) if all(build_scene({"rooms": [room]}, seed=s)._params[0]["motifs"][k] for k in ("rings", "discs", "frame", "meanders", "waves")))
    scene = build_scene({"rooms": [room]}, seed=seed)
    xs, ys = np.meshgrid(np.linspace(-0.2, 7.2, 900), np.linspace(-0.2, 5.2, 650))  # ~8 mm: 3 points a tessera
    p = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)]).astype(np.float32)
    n = np.tile(np.float32([0, 0, 1]), (len(p), 1))
    own = np.zeros(len(p), np.int32)
    shuffle = np.random.default_rng(1).permutation(len(p))
    for sel in (slice(None), shuffle):
        (refl, rgb), (ref_refl, ref_rgb) = S._mat_mosaic(scene, p[sel], n[sel], own[sel]), S._mat_mosaic_numpy(scene, p[sel], n[sel], own[sel])
        assert refl.dtype == ref_refl.dtype == np.float32 and np.array_equal(refl, ref_refl) and np.array_equal(rgb, ref_rgb)
    refl, _ = S._mat_mosaic(scene, p, n, own)
    assert len(np.unique(np.round(refl, 2))) > 20 and (refl == np.float32(0.3)).mean() > 0.1  # tesserae and joints


def _demo_scene():
    from scanflow.config import load_site

    sim = load_site("config/sites/demo.yaml")["simulation"]
    return build_scene(sim["scene"], seed=sim["seed"]), sim


def _grid_and_full(scene, camera, T_site_camera):
    """(cast_grid's hits, cast's hits, rays Embree cast for the grid) of one photo's pixel rays."""
    dirs = camera.pixel_rays() @ T_site_camera[:3, :3].T
    origin = T_site_camera[:3, 3]
    cast, embree = scene.cast, []

    def counted(o, d):
        embree.append(len(d))
        return cast(o, d)

    scene.cast = counted
    try:
        grid = scene.cast_grid(origin, dirs, camera.width)
    finally:
        del scene.cast
    return grid, scene.cast(np.broadcast_to(origin, dirs.shape), dirs), sum(embree)


def test_grid_cast_gives_the_hits_of_casting_every_ray():
    """Scene.cast_grid (Embree casts the even rows' even columns, edges and silhouettes; the rest is
    solved on the samples' surface) gives cast()'s ranges and normals to the bit, and triangles of the same
    surface, for a demo scan position's photos all round: walls, columns, the chandelier, doors, mosaics.
    A block with GRID_CONTEXT rows around its kept rows decides them as the whole image does."""
    from simulator import camera as cam
    from simulator.scene import GRID_CONTEXT
    from scanflow.odometry import mount_transform, robot_pose

    scene, sim = _demo_scene()
    camera = cam.Camera.from_dslr(800)
    x, y, yaw = sim["days"][0]["scans"][1]["at"]
    T_site_scan = robot_pose(x, y, np.radians(yaw)) @ mount_transform(sim["mount"])
    pixels = cast_rays = 0
    for k in range(6):
        T = T_site_scan @ cam.T_scan_camera_at(cam.default_T_scan_camera0(), k * np.pi / 3)
        grid, full, n = _grid_and_full(scene, camera, T)
        assert np.array_equal(grid.t, full.t) and np.array_equal(grid.normal, full.normal)
        hit = full.prim >= 0
        assert np.array_equal(grid.prim >= 0, hit)
        assert np.array_equal(scene._group[grid.prim[hit]], scene._group[full.prim[hit]])
        _, rgb_grid = scene.surface(grid.point, grid.prim)
        _, rgb_full = scene.surface(full.point, full.prim)
        assert np.array_equal(rgb_grid, rgb_full)
        pixels, cast_rays = pixels + len(full.t), cast_rays + n
    print(f"\ncast_grid: Embree cast {cast_rays / pixels:.1%} of {pixels} rays")
    assert cast_rays < 0.5 * pixels

    # a block: rows 100-163 of the last photo with their context, as render cuts it
    W = camera.width
    dirs = camera.pixel_rays() @ T[:3, :3].T
    a, b = 100 - GRID_CONTEXT + 1, 164 + GRID_CONTEXT
    block = scene.cast_grid(T[:3, 3], dirs[a * W : b * W], W, rows=(100 - a, 164 - a))
    assert np.array_equal(block.t, grid.t[100 * W : 164 * W]) and np.array_equal(block.normal, grid.normal[100 * W : 164 * W])
    with pytest.raises(ValueError, match="not rows of 800"):
        scene.cast_grid(T[:3, 3], dirs[:-1], W)


def test_grid_cast_misses_only_what_slips_between_its_samples():
    """The rule's limit, as its docstring states it: a plate narrower than the samples' spacing, seen only
    by an odd row's odd column, is missed by cast_grid (cast() sees it); a plate three pixels wide is
    found, with the same hits as cast() all round it."""
    from simulator import camera as cam
    from simulator.scene import Scene

    base = build_scene({"rooms": [ROOM]}, seed=1)
    camera = cam.Camera.from_dslr(400, dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    T = se3.make(cam.R_SCAN_CAMERA0, [1.0, 2.0, 1.5])  # looking along +x at the wall x = 6
    rays = camera.pixel_rays() @ T[:3, :3].T
    v, u = camera.height // 2 | 1, camera.width // 2 | 1  # an odd row and column: not a sample
    assert v % 2 and u % 2
    centre = T[:3, 3] + 2.0 * rays[v * camera.width + u]  # 2 m in front of the camera, on that pixel's ray
    pitch = 2.0 / camera.fx  # one pixel at 2 m
    for width_px, missed in ((0.6, True), (3.0, False)):
        h = width_px * pitch / 2
        plate = np.array([[0, -h, -h], [0, h, -h], [0, h, h], [0, -h, h]]) + centre  # faces the camera
        v_all = np.vstack([base.vertices, plate])
        f_all = np.vstack([base.triangles, np.array([[0, 1, 2], [0, 2, 3]]) + len(base.vertices)])
        scene = Scene(
            v_all, f_all, np.append(base.material, [MAT["wood"]] * 2), np.append(base.owner, [-1, -1]),
            base._params, base.seed, base._facts, base._obstacles, base._plan,
        )  # fmt: skip
        grid, full, _ = _grid_and_full(scene, camera, T)
        on_plate = full.prim >= len(base.triangles)
        assert on_plate.sum() >= 1
        if missed:
            assert not (grid.prim >= len(base.triangles)).any()
            assert np.array_equal(np.flatnonzero(grid.t != full.t), np.flatnonzero(on_plate))
        else:
            assert np.array_equal(grid.t, full.t) and np.array_equal(grid.prim >= len(base.triangles), on_plate)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_plane_coordinates_give_the_numpy_results(dtype):
    """The textures' plane coordinates (kernels.plane_coords): numpy's argmax |n| (the first of equal
    components, as on 45-degree faces), the two remaining coordinates and the face's side."""
    from simulator import scene as S

    rng = np.random.default_rng(4)
    n = np.vstack([unit(rng.normal(size=(5000, 3))), np.eye(3), -np.eye(3), unit([[1, 1, 0], [-1, 0, 1], [0, -1, -1], [1, -1, 1]])])
    n = n.astype(dtype)
    p = rng.uniform(-20, 20, (len(n), 3)).astype(dtype)
    u, v, ax, side = S._plane_coords(p, n)
    ru, rv, rax = S._uv_numpy(p, n)
    assert u.dtype == ru.dtype == dtype and np.array_equal(ax, rax) and np.array_equal(u, ru) and np.array_equal(v, rv)
    assert np.array_equal(side, n[np.arange(len(n)), rax] > 0)
    assert set(np.unique(ax)) == {0, 1, 2}
