"""The simulated camera: distortion model against OpenCV and COLMAP, a rendered target on its predicted
pixel, visibility truth, the head-angle chain, JPEG determinism and render speed.

The scene is a tiny stand-in for simulator.scene (same protocol): a box room with a dark procedural
colour and optional extra meshes (a bright sphere, an occluder), ray cast by Open3D.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import cv2
import numpy as np
import open3d as o3d
import pytest

from drivers import photo
from simulator import camera as C
from scanflow import se3


class Hits(NamedTuple):
    t: np.ndarray
    prim: np.ndarray
    normal: np.ndarray


class BoxScene:
    """A closed box room (corner ``lo``, size ``size``) plus extra meshes; walls dark, extras white."""

    def __init__(self, lo, size, extras=()):
        room = o3d.geometry.TriangleMesh.create_box(*size).translate(lo)
        meshes = [room, *extras]
        self._rc = o3d.t.geometry.RaycastingScene()
        first = [0]
        for mesh in meshes:
            self._rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            first.append(first[-1] + len(mesh.triangles))
        self._first = np.array(first)  # global primitive id = first[geometry] + triangle
        self.n_room = len(room.triangles)

    def cast(self, origins, directions):
        rays = np.concatenate([np.broadcast_to(origins, directions.shape), directions], axis=1)
        r = self._rc.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        t = r["t_hit"].numpy().astype(float)
        hit = np.isfinite(t)
        geom = np.where(hit, r["geometry_ids"].numpy(), 0).astype(np.int64)
        prim = np.where(hit, self._first[geom] + r["primitive_ids"].numpy(), -1)
        return Hits(t, prim, r["primitive_normals"].numpy().astype(float))

    def cast_grid(self, origin, dirs, width, rows=None):
        """Scene.cast_grid's protocol in its plain form: every ray of the kept rows cast."""
        h = len(dirs) // width
        r0, r1 = (0, h) if rows is None else rows
        d = dirs[r0 * width : r1 * width]
        return self.cast(np.broadcast_to(origin, d.shape), d)

    def surface(self, points, prim):
        # Walls: a smooth dark pattern from the coordinates (never above 80); extras: white.
        wall = (45 + 30 * np.sin(points * np.array([2.1, 1.7, 2.9]))).astype(np.uint8)
        rgb = np.where((prim >= self.n_room)[:, None], np.uint8(255), wall)
        return np.full(points.shape[0], 0.5), rgb


class FlatWalls(BoxScene):
    def surface(self, points, prim):
        rgb = np.where((prim >= self.n_room)[:, None], np.uint8(255), np.uint8(60))
        return np.full(points.shape[0], 0.5), np.broadcast_to(rgb, (len(prim), 3)).copy()


@pytest.fixture(scope="module")
def cam():
    return C.Camera.from_dslr(1600, principal_offset_px=(6.0, -4.0))


@pytest.fixture(scope="module")
def T_site_camera():
    T_site_scan = se3.from_axis_angle([0.1, -0.05, 1.0], 0.4, t=[1.0, 2.0, 0.5])
    return T_site_scan @ C.T_scan_camera_at(C.default_T_scan_camera0(), 0.7)


def room_around(T, half=8.0, extras=()):
    centre = T[:3, 3]
    return BoxScene(centre - half, (2 * half, 2 * half, 2 * half), extras)


def sphere(centre, radius, resolution=80):
    return o3d.geometry.TriangleMesh.create_sphere(radius, resolution).translate(centre)


def pixel_grid(cam):
    v, u = np.meshgrid(np.arange(cam.height, dtype=float), np.arange(cam.width, dtype=float), indexing="ij")
    return np.stack([u.ravel(), v.ravel()], axis=1)


# -- intrinsics ----------------------------------------------------------------------------------


def test_from_dslr(cam):
    assert (cam.width, cam.height) == (1600, 1067)  # 22.2 x 14.8 mm aspect
    assert cam.fx == cam.fy == pytest.approx(18 / 22.2 * 1600)
    assert (cam.cx, cam.cy) == (pytest.approx(799.5 + 6.0), pytest.approx(533.0 - 4.0))
    assert cam.dist == list(C.DEFAULT_DIST)
    full = C.Camera.from_dslr(3888)
    assert (full.width, full.height) == (3888, 2592)  # the EOS 1000D's sensor


def test_project_equals_cv2(cam):
    rng = np.random.default_rng(1)
    P = np.c_[rng.uniform(-4, 4, (5000, 2)), rng.uniform(0.5, 6, 5000)]
    uv, valid = cam.project(P)
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam.K, np.array(cam.dist))
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6
    assert 0.2 < valid.mean() < 0.8  # both inside and outside the image were drawn
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < cam.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < cam.height - 0.5)
    unfolded = (P[:, 0] ** 2 + P[:, 1] ** 2) / P[:, 2] ** 2 < cam.fold_r2
    np.testing.assert_array_equal(valid, inside & unfolded)
    assert (inside & ~unfolded).sum() > 0  # far off-axis points the polynomial folds into the image
    _, behind = cam.project(P * [1, 1, -1])
    assert not behind.any()


def test_fold_back_points_are_invalid(cam):
    # r ~ 2.84 (71 degrees off-axis): the radial polynomial maps it back near the image centre.
    s = np.roots([cam.k3, cam.k2, cam.k1, 1.0])
    s = s[(np.abs(s.imag) < 1e-12) & (s.real > 0)].real.min()  # 1 + k1 s + k2 s^2 + k3 s^3 = 0
    assert s > cam.fold_r2
    p = np.array([[np.sqrt(s) * 0.8, np.sqrt(s) * 0.6, 1.0]])
    uv, valid = cam.project(p)
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, np.array(cam.dist))
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6
    assert np.hypot(*(uv[0] - [cam.cx, cam.cy])) < 50  # cv2 puts it in the middle of the photo
    assert not valid[0]


def test_pycolmap_full_opencv(cam):
    pycolmap = pytest.importorskip("pycolmap")
    d = cam.to_dict()
    assert d["model"] == "FULL_OPENCV" and len(d["params"]) == 12
    pc = pycolmap.Camera(model="FULL_OPENCV", width=d["width"], height=d["height"], params=d["params"])
    assert pc.model == pycolmap.CameraModelId.FULL_OPENCV
    assert pc.params_info == "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6"
    assert pc.verify_params()
    # COLMAP's pixel grid: a default camera puts the principal point at W/2, OpenCV's at (W-1)/2.
    default = pycolmap.Camera.create_from_model_name(1, "FULL_OPENCV", 1000.0, 1600, 1067)
    assert (default.principal_point_x, default.principal_point_y) == (800.0, 533.5)
    rng = np.random.default_rng(2)
    P = np.c_[rng.uniform(-2, 2, (2000, 2)), rng.uniform(1, 5, 2000)]
    uv, valid = cam.project(P)
    col = pc.img_from_cam(P[valid])
    assert valid.sum() > 500
    assert np.abs(col - 0.5 - uv[valid]).max() < 1e-6
    # and COLMAP's undistortion agrees with pixel_rays
    idx = rng.choice(cam.width * cam.height, 3000, replace=False)
    xy = pc.cam_from_img(pixel_grid(cam)[idx] + 0.5)
    rays = cam.pixel_rays()[idx]
    assert np.abs(xy - rays[:, :2] / rays[:, 2:]).max() * cam.fx < 1e-4


def test_dict_round_trip(cam):
    d = cam.to_dict()
    assert C.Camera.from_dict(d) == cam
    assert (d["fx"], d["cx"], d["dist"]) == (cam.fx, cam.cx, cam.dist)
    assert d["params"][2:4] == [cam.cx + 0.5, cam.cy + 0.5]
    assert C.Camera.from_dict({k: d[k] for k in ("width", "height", "fx", "fy", "cx", "cy", "dist")}) == cam
    with pytest.raises(ValueError, match="disagree"):
        C.Camera.from_dict({**d, "cx": cam.cx + 0.5})  # someone wrote COLMAP's cx into the OpenCV key
    with pytest.raises(ValueError, match="k4"):
        C.Camera.from_dict({**d, "params": d["params"][:9] + [0.1, 0.0, 0.0]})


def test_pixel_rays_round_trip(capsys):
    cam = C.Camera.from_dslr(1600, principal_offset_px=(-3.0, 2.0))  # not used elsewhere: not cached yet
    t0 = time.perf_counter()
    rays = cam.pixel_rays()
    seconds = time.perf_counter() - t0
    assert rays.shape == (cam.width * cam.height, 3) and not rays.flags.writeable
    assert np.abs(np.linalg.norm(rays, axis=1) - 1).max() < 1e-12 and (rays[:, 2] > 0).all()
    uv, valid = cam.project(rays)
    assert valid.all()
    err = np.hypot(*(uv - pixel_grid(cam)).T)
    assert err.max() < 0.01
    assert cam.pixel_rays() is rays  # cached per intrinsics
    # row-major: ray k is pixel (u, v) = (k % W, k // W); the corner ray is bent by the barrel distortion
    k = 5 * cam.width + 7
    assert np.allclose(cam.project(rays[k : k + 1])[0], [[7, 5]], atol=1e-6)
    pinhole = cam.K @ (rays[0] / rays[0, 2])
    assert np.hypot(*(pinhole[:2] - [0, 0])) > 20
    with capsys.disabled():
        print(f"\npixel_rays 1600 x 1067: {seconds:.2f} s (first call), round trip max {err.max():.1e} px")


@pytest.mark.parametrize(
    "dist, match",
    [
        ((-0.5, 0.0, 0.0, 0.0, 0.0), "not monotonic"),
        ((-0.12, 0.08, 0.3, 0.0, -0.01), "folds"),
        ((0.0, float("nan"), 0, 0, 0), "finite"),
    ],
)
def test_invalid_distortion_refused(dist, match):
    with pytest.raises(ValueError, match=match):
        C.Camera.from_dslr(1600, dist=dist)


def test_invalid_intrinsics_refused():
    with pytest.raises(ValueError, match="size"):
        C.Camera(0, 100, 100.0, 100.0, 0.0, 50.0)
    with pytest.raises(ValueError, match="focal"):
        C.Camera(100, 100, -100.0, 100.0, 50.0, 50.0)


# -- rendering -----------------------------------------------------------------------------------


def test_target_lands_on_predicted_pixel(cam, T_site_camera):
    # A white sphere far off the image centre (upper right), where the distortion moves it by tens of px.
    p_cam = np.array([0.55, -0.35, 1.0]) * 4.0
    p_site = se3.transform_points(T_site_camera, p_cam[None])[0]
    scene = room_around(T_site_camera, extras=[sphere(p_site, 0.04)])
    image = C.render(scene, cam, T_site_camera, rng=np.random.default_rng(5))
    (expected,), (valid,) = cam.project(p_cam[None])
    assert valid
    pinhole = np.array([cam.fx * p_cam[0] / p_cam[2] + cam.cx, cam.fy * p_cam[1] / p_cam[2] + cam.cy])
    assert np.hypot(*(pinhole - expected)) > 2
    # intensity-weighted centroid of the bright blob (walls stay below 80 grey levels, the sphere above 140)
    u0, v0 = np.round(expected).astype(int)
    win = image[v0 - 40 : v0 + 41, u0 - 40 : u0 + 41].astype(float).mean(axis=2)
    w = np.clip(win - 110.0, 0.0, None)
    assert w.sum() > 0 and w[0].sum() == w[-1].sum() == w[:, 0].sum() == w[:, -1].sum() == 0  # blob inside the window
    vv, uu = np.mgrid[v0 - 40 : v0 + 41, u0 - 40 : u0 + 41]
    centroid = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
    print(f"blob centroid - project(): {centroid - expected} px; pinhole - project(): {pinhole - expected} px")
    assert np.hypot(*(centroid - expected)) < 0.5, (centroid, expected, pinhole)
    assert np.hypot(*(centroid - pinhole)) > 2


def test_render_deterministic_and_noisy(T_site_camera):
    small = C.Camera.from_dslr(320)
    scene = room_around(T_site_camera)
    a = C.render(scene, small, T_site_camera, rng=np.random.default_rng(7))
    b = C.render(scene, small, T_site_camera, rng=np.random.default_rng(7))
    c = C.render(scene, small, T_site_camera, rng=np.random.default_rng(8))
    clean = C.render(scene, small, T_site_camera)
    assert a.dtype == np.uint8 and a.shape == (small.height, small.width, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    noise = a.astype(float) - clean
    assert 1.0 < noise.std() < 2.0 and abs(noise.mean()) < 0.1


def test_render_shading_and_sky(T_site_camera):
    small = C.Camera.from_dslr(200)
    open_box = BoxScene((-1.0, -1.0, -100.0), (0.1, 0.1, 0.1))  # far below: every ray misses
    sky = C.render(open_box, small, np.eye(4))
    assert (sky == np.array(C.SKY_RGB, dtype=np.uint8)).all()
    # A wall facing the camera head-on: cos 1 in the middle, darker towards the edges.
    wall = BoxScene((-50.0, -50.0, 3.0), (100.0, 100.0, 1.0))
    white = type(
        "White",
        (),
        {"cast": wall.cast, "cast_grid": wall.cast_grid, "surface": lambda self, p, prim: (np.ones(len(p)), np.full((len(p), 3), 200, np.uint8))},
    )()
    img = C.render(white, small, np.eye(4), ambient=0.55).astype(float)
    centre = img[small.height // 2, small.width // 2, 0]
    assert centre == pytest.approx(200, abs=1)
    ray = small.pixel_rays()[0]
    assert img[0, 0, 0] == pytest.approx(200 * (0.55 + 0.45 * ray[2]), abs=1)


def test_sensor_noise_is_gaussian_and_rounded_as_numpy_would():
    """The photo noise: 16-bit draws looked up in the normal's quantiles, added, rounded (half to even)
    and clipped in one compiled pass, with numpy's result on values at halves and out of range; the
    draws are Gaussian (mean, sigma, kurtosis, tails)."""
    from simulator import kernels

    table = C._normal_quantiles()
    assert table.dtype == np.float32 and len(table) == 1 << 16
    assert abs(table.mean()) < 1e-6 and table.std() == pytest.approx(1.0, abs=2e-4)
    assert (table[::-1] == -table).all() and 4.0 < table[-1] < 4.4
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.uniform(-20, 280, 200_000), np.arange(-3, 260) + 0.5]).astype(np.float32)
    draws = rng.integers(0, 1 << 16, len(values)).astype(np.uint16)
    scaled = table * np.float32(1.5)
    out = np.empty(len(values), np.uint8)
    kernels.add_noise_to_uint8(values, draws, scaled, out)
    assert np.array_equal(out, np.clip(np.rint(values + scaled[draws]), 0, 255).astype(np.uint8))
    z = table[rng.integers(0, 1 << 16, 1_000_000)].astype(float)
    assert abs(z.mean()) < 0.005 and z.std() == pytest.approx(1.0, abs=0.005)
    assert ((z - z.mean()) ** 4).mean() / z.var() ** 2 == pytest.approx(3.0, abs=0.05)
    assert (np.abs(z) > 3).mean() == pytest.approx(0.0027, abs=0.0004)


def test_render_is_repeatable_and_its_time_printed(cam, T_site_camera, capsys):
    """The same seed renders the same image; the time is printed, not asserted (bench/simulate.py times
    whole campaigns; a busy machine must not fail a test)."""
    scene = room_around(T_site_camera, extras=[sphere(T_site_camera[:3, 3] + [2.0, 1.0, 0.0], 0.5, 40)])
    cam.pixel_rays()  # the rays are computed once per camera, then cached
    images, times = [], []
    for _ in range(2):
        t0 = time.perf_counter()
        images.append(C.render(scene, cam, T_site_camera, rng=np.random.default_rng(0)))
        times.append(time.perf_counter() - t0)
    with capsys.disabled():
        print(f"\nrender {cam.width} x {cam.height}: best {min(times):.2f} s, worst {max(times):.2f} s (rays cached)")
    first, second = (np.asarray(i[0] if isinstance(i, tuple) else i) for i in images)
    assert first.std() > 1 and np.array_equal(first, second)


# -- visibility truth ----------------------------------------------------------------------------


def test_visible_from(cam, T_site_camera):
    origin = T_site_camera[:3, 3]
    room = room_around(T_site_camera)
    # a wall point seen through pixel (400, 300)
    ray_cam = cam.pixel_rays()[300 * cam.width + 400]
    ray_site = T_site_camera[:3, :3] @ ray_cam
    t_wall = room.cast(origin[None], ray_site[None]).t[0]
    wall_point = origin + t_wall * ray_site
    # an occluder half way along that ray
    mid = origin + 0.5 * t_wall * ray_site
    occluder = o3d.geometry.TriangleMesh.create_box(0.3, 0.3, 0.3).translate(mid - 0.15)
    blocked = room_around(T_site_camera, extras=[occluder])
    # off the image: behind the camera and far to the side (inside the room, on its walls)
    behind = origin - 3.0 * ray_site
    side_dir = T_site_camera[:3, :3] @ np.array([1.0, 0.0, 0.2])
    side_dir /= np.linalg.norm(side_dir)
    side = origin + room.cast(origin[None], side_dir[None]).t[0] * side_dir
    pts = np.array([wall_point, behind, side])
    np.testing.assert_array_equal(C.visible_from(room, cam, T_site_camera, pts), [True, False, False])
    np.testing.assert_array_equal(C.visible_from(blocked, cam, T_site_camera, pts), [False, False, False])
    # the occluder's own front face is seen; a point behind the wall surface is not
    t_front = blocked.cast(origin[None], ray_site[None]).t[0]
    assert t_front < 0.6 * t_wall
    assert C.visible_from(blocked, cam, T_site_camera, (origin + t_front * ray_site)[None])[0]
    assert not C.visible_from(room, cam, T_site_camera, (wall_point + 0.05 * ray_site)[None])[0]  # 5 cm inside the wall


def test_every_rendered_surface_point_is_visible(cam, T_site_camera):
    # Consistency of render and visible_from: what a pixel ray hits first, the photo sees.
    room = room_around(T_site_camera, extras=[sphere(T_site_camera[:3, 3] + [1.5, 0.5, 0.2], 0.4, 40)])
    rng = np.random.default_rng(3)
    idx = rng.choice(cam.width * cam.height, 20000, replace=False)
    d = cam.pixel_rays()[idx] @ T_site_camera[:3, :3].T
    origin = T_site_camera[:3, 3]
    hits = room.cast(np.broadcast_to(origin, d.shape), d)
    pts = origin + d * hits.t[:, None]
    assert C.visible_from(room, cam, T_site_camera, pts).all()


# -- mount and head angle ------------------------------------------------------------------------


def test_mount_and_head_angle():
    T0 = C.default_T_scan_camera0()
    assert se3.is_rigid(T0)
    R = T0[:3, :3]
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)  # looks along scanner +x
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)  # image right = scanner -y
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # image down = scanner -z
    np.testing.assert_allclose(T0[:3, 3], [-0.05, 0.0, 0.18])
    T90 = C.T_scan_camera_at(T0, np.pi / 2)
    np.testing.assert_allclose(T90[:3, 2], [0, 1, 0], atol=1e-12)  # now along scanner +y
    np.testing.assert_allclose(T90[:3, 1], [0, 0, -1], atol=1e-12)  # still upright
    np.testing.assert_allclose(T90[:3, 3], [0.0, -0.05, 0.18], atol=1e-12)  # the centre turns with the head
    np.testing.assert_allclose(C.T_scan_camera_at(T0, 2 * np.pi), T0, atol=1e-12)
    # a point 5 m along scanner +y is at the image centre at head angle 90 degrees
    cam = C.Camera.from_dslr(400, dist=(0, 0, 0, 0, 0))
    uv, valid = cam.project(se3.transform_points(se3.inverse(T90), np.array([[0.0, 5.0, 0.18]])))
    assert valid[0] and np.allclose(uv[0], [cam.cx, cam.cy], atol=1e-9)


def test_remount_jitter():
    a = C.default_T_scan_camera0(np.random.default_rng(11), C.REMOUNT_JITTER_M, C.REMOUNT_JITTER_DEG)
    b = C.default_T_scan_camera0(np.random.default_rng(11), C.REMOUNT_JITTER_M, C.REMOUNT_JITTER_DEG)
    np.testing.assert_array_equal(a, b)
    assert se3.is_rigid(a)
    errs = [
        se3.pose_error(C.default_T_scan_camera0(np.random.default_rng(s), 0.005, 0.3), C.default_T_scan_camera0())
        for s in range(200)
    ]
    trans, rot = np.array(errs).T
    assert 0.003 < np.sqrt(np.mean(trans**2)) < 0.007 and 0.2 < np.degrees(np.sqrt(np.mean(rot**2))) < 0.4
    with pytest.raises(ValueError, match="rng"):
        C.default_T_scan_camera0(None, 0.005, 0.3)


def test_head_angles():
    a = C.head_angles(8, offset_deg=10)
    np.testing.assert_allclose(np.degrees(a), 10 + 45 * np.arange(8))
    np.testing.assert_allclose(np.diff(np.unwrap(np.r_[a, a[0]])), 2 * np.pi / 8)
    with pytest.raises(ValueError):
        C.head_angles(0)


# -- JPEG ----------------------------------------------------------------------------------------


def test_jpeg_exif_and_determinism(tmp_path, T_site_camera):
    small = C.Camera.from_dslr(480)
    scene = room_around(T_site_camera)
    paths = []
    for name in ("a", "b"):
        image = C.render(scene, small, T_site_camera, rng=np.random.default_rng(21))
        paths.append(tmp_path / f"{name}.jpg")
        C.write_jpeg(paths[-1], image, time_iso="2025-06-14T09:41:07", focal_mm=18.0)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert not list(tmp_path.glob(".*"))  # no temporary left behind
    got = photo.read(paths[0])
    assert got["time_iso"] == "2025-06-14T09:41:07" and got["focal_mm"] == 18.0
    assert (got["make"], got["model"]) == ("Canon", "Canon EOS 1000D")
    assert (got["width"], got["height"]) == (480, small.height) and got["image"].shape == (small.height, 480, 3)
    assert np.abs(got["image"].astype(float) - image).mean() < 3  # quality 92
    # the raw EXIF tags a photo tool would look for
    from PIL import ExifTags, Image

    with Image.open(paths[0]) as im:
        exif = im.getexif()
        sub = exif.get_ifd(ExifTags.IFD.Exif)
    assert exif[ExifTags.Base.DateTime] == sub[ExifTags.Base.DateTimeOriginal] == "2025:06:14 09:41:07"
    assert (sub[ExifTags.Base.ExifImageWidth], sub[ExifTags.Base.ExifImageHeight]) == (480, small.height)
    assert sub[ExifTags.Base.FocalLength].numerator / sub[ExifTags.Base.FocalLength].denominator == 18.0



def test_area_integration_samples_each_pixel_over_its_area(T_site_camera):
    """Inside render's area box each pixel is the mean of k x k rays over its area: with k = 1 the rays
    are the pixel centres again (the same image); with k = 3 the pixels a white cube's outline crosses
    take the share of the pixel it covers (grey levels between wall and cube), where one ray per pixel
    gives only the two; outside the box nothing changes."""
    small = C.Camera.from_dslr(320)
    R = T_site_camera[:3, :3]
    centre = R @ [0.0, 0.0, 3.0] + T_site_camera[:3, 3]
    # a white cube facing the camera, turned 0.35 rad about the view axis: slanted straight edges
    cube = o3d.geometry.TriangleMesh.create_box(0.6, 0.6, 0.6).translate((-0.3, -0.3, -0.3))
    cube.rotate(R @ se3.from_axis_angle([0, 0, 1], 0.35)[:3, :3], center=(0, 0, 0)).translate(centre)
    scene = room_around(T_site_camera, extras=[cube])
    plain = C.render(scene, small, T_site_camera)
    box = (80, 50, 240, 170)
    again = plain.astype(np.float32)
    C._integrate_area(scene, small, T_site_camera[:3, :3], T_site_camera[:3, 3], box, 1, 0.55, C.SKY_RGB, 1 << 12, again)
    assert np.abs(again - plain).max() <= 0.5  # the pixel centres, up to the stored image's rounding
    smooth = C.render(scene, small, T_site_camera, area_box=box, area_samples=3)
    assert np.array_equal(smooth[:50], plain[:50]) and np.array_equal(smooth[:, 241:], plain[:, 241:])
    def mixed(image):  # pixels between the wall (below 90) and the cube's face (above 230)
        grey = image[50:171, 80:241, 0].astype(int)
        return int(((grey > 100) & (grey < 220)).sum())

    assert plain[..., 0].max() > 230 and mixed(plain) == 0
    assert mixed(smooth) > 100  # the outline, about one pixel wide


def test_area_integration_only_where_the_image_changes_gives_the_whole_box_integral(T_site_camera):
    """render integrates only the pixels whose 3 x 3 neighbourhood changes (the cube's outline): the
    result equals integrating every pixel of the box (within a tenth of a grey level), from far fewer rays.
    The walls are one flat grey here, as a calibration board's squares are."""
    small = C.Camera.from_dslr(320)
    R, origin = T_site_camera[:3, :3], T_site_camera[:3, 3]
    centre = R @ [0.0, 0.0, 3.0] + origin
    cube = o3d.geometry.TriangleMesh.create_box(0.6, 0.6, 0.6).translate((-0.3, -0.3, -0.3))
    cube.rotate(R @ se3.from_axis_angle([1, 1, 0], 0.5)[:3, :3], center=(0, 0, 0)).translate(centre)
    scene = FlatWalls(T_site_camera[:3, 3] - 8.0, (16.0, 16.0, 16.0), [cube])
    box = (60, 30, 260, 190)
    base = np.empty((small.height * small.width, 3), np.float32)  # one ray per pixel, before noise and rounding
    dirs = small.pixel_rays() @ R.T
    C._shade(scene, origin, dirs, scene.cast(np.broadcast_to(origin, dirs.shape), dirs), 0.55, C.SKY_RGB, base)
    base = base.reshape(small.height, small.width, 3)
    edges, whole = base.copy(), base.copy()
    C._integrate_area(scene, small, R, origin, box, 3, 0.55, C.SKY_RGB, 1 << 12, edges)
    C._integrate_area(scene, small, R, origin, box, 3, 0.55, C.SKY_RGB, 1 << 12, whole, every_pixel=True)
    chosen = len(C._area_pixels(base, box, small, False)[0])
    assert chosen < 0.25 * len(C._area_pixels(base, box, small, True)[0])
    assert np.abs(edges - whole).max() <= 0.1
    assert np.abs(whole - base).max() > 50  # the integral changed the outline's pixels: the test can see a miss
