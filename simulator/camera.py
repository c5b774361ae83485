"""The camera on the scanner head (Canon EOS 1000D + EF-S 18-55 mm at 18 mm, SENSORS.md): a distorted
pinhole camera, rendered photos, JPEG files with EXIF, and the truth of which photo sees which point.

The camera model and its conventions (OpenCV frames and distortion, COLMAP pixel params, the head
rotating about the scanner's z axis) are in scanflow/camera.py.
"""

from __future__ import annotations

import functools
import math
from datetime import datetime
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from drivers import head_angles as head_angle_log
from drivers.csv_log import write_log
from scanflow import se3
from scanflow.camera import DEFAULT_DIST, MAX_SIDE_PX, SENSOR_MM, Camera, T_scan_camera_at  # noqa: F401  (re-exported)
from scanflow.files import atomic_path
from simulator import kernels
from simulator.scene import GRID_CONTEXT

SKY_RGB = (200, 222, 245)  # pale blue where a ray leaves the scene (windows, open roof)
REMOUNT_JITTER_M = 0.005  # per-day remount error of the camera on the head (SENSORS.md: recalibrated daily)
REMOUNT_JITTER_DEG = 0.3
MOUNT_OFFSET_M = (-0.05, 0.0, 0.18)  # camera centre: 5 cm behind and 18 cm above the scanner origin
# Camera axes in the scanner frame at head angle 0: z -> +x (forward), x -> -y (right), y -> -z (down).
R_SCAN_CAMERA0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
RAY_CHUNK = 1 << 19  # rays per ray-cast call: about 50 MB of temporaries, whatever the image size
AREA_SAMPLES = 3  # rays per pixel side where a photo integrates over the pixel's area (render's area_box)
EDGE_LEVELS = 1.5  # change within a pixel's 3 x 3 neighbourhood (grey levels, > one step of a texture) that calls for the area integral


# -- the camera on the scanner head ----------------------------------------------------------------


def default_T_scan_camera0(
    rng: np.random.Generator | None = None, jitter_m: float = 0.0, jitter_deg: float = 0.0
) -> np.ndarray:
    """T_scan_camera at head angle 0: on top of the head looking along scanner +x, plus a remount error.

    ``jitter_m`` / ``jitter_deg`` are the RMS of the translation / rotation error (each axis gets
    jitter / sqrt(3)); typical per-day values are REMOUNT_JITTER_M and REMOUNT_JITTER_DEG.
    """
    R, t = R_SCAN_CAMERA0.copy(), np.array(MOUNT_OFFSET_M)
    if jitter_m or jitter_deg:
        if rng is None:
            raise ValueError("a remount error needs a seeded rng")
        rotvec = rng.normal(0.0, math.radians(jitter_deg) / math.sqrt(3.0), 3)
        R = Rotation.from_rotvec(rotvec).as_matrix() @ R
        t = t + rng.normal(0.0, jitter_m / math.sqrt(3.0), 3)
    return se3.make(R, t)


def head_angles(n_photos: int, offset_deg: float = 0.0) -> np.ndarray:
    """Head angles (radians) of ``n_photos`` photos evenly covering 360 degrees, from ``offset_deg``."""
    if n_photos < 1:
        raise ValueError(f"n_photos must be at least 1, got {n_photos}")
    return np.radians(offset_deg + 360.0 * np.arange(n_photos) / n_photos)


def write_head_angle_log(path: str | Path, rows) -> None:
    """Write the head-angle log; ``rows``: (scan_id, photo, head_angle_deg, t_s) tuples or a dict of columns."""
    names = list(head_angle_log.COLUMNS)
    if isinstance(rows, dict):
        columns = {name: list(rows[name]) for name in names}
    else:
        rows = list(rows)
        columns = {name: [row[i] for row in rows] for i, name in enumerate(names)}
    write_log(path, head_angle_log.TAG, head_angle_log.FORMATS, columns)


# -- rendering and visibility truth ----------------------------------------------------------------


def render(
    scene,
    camera: Camera,
    T_site_camera: np.ndarray,
    ambient: float = 0.55,
    *,
    rng: np.random.Generator | None = None,
    noise_sigma: float = 1.5,
    sky_rgb=SKY_RGB,
    chunk: int = RAY_CHUNK,
    area_box=None,
    area_samples: int = AREA_SAMPLES,
) -> np.ndarray:
    """Ray-cast one photo: (H, W, 3) uint8 RGB.

    Colour = surface rgb * (ambient + (1 - ambient) |cos incidence|) (a soft light at the camera);
    sky where no surface is hit; then Gaussian sensor noise of ``noise_sigma`` grey levels when an
    ``rng`` is given (none without: the noise-free image), rounded to the nearest level (half to even).

    One ray per pixel centre (Scene.cast_grid: Embree casts about a third of them), except inside ``area_box`` (u0, v0, u1, v1 in pixels, e.g. around a
    calibration board): there each pixel where the image changes (edges, corners) is the mean of
    ``area_samples`` x ``area_samples`` rays spread over its area, as a sensor integrates light. A point-sampled edge moves in whole-pixel steps, which
    put the chessboard corners 0.2 px (RMS) off and the calibrated principal point 1-3 px off; a real
    sensor has no such steps.
    """
    rays = camera.pixel_rays()
    T = np.asarray(T_site_camera, dtype=float)
    R, origin = T[:3, :3], T[:3, 3]
    W, H = camera.width, camera.height
    out = np.empty((rays.shape[0], 3), dtype=np.float32)
    # bands of rows, each cast with the rows around it that Scene.cast_grid needs to decide it
    band = max(2, (chunk // W) & ~1)
    for r0 in range(0, H, band):
        r1 = min(r0 + band, H)
        a, b = max(r0 - GRID_CONTEXT + 1, 0) & ~1, min(r1 + GRID_CONTEXT, H)
        dirs = rays[a * W : b * W] @ R.T
        hits = scene.cast_grid(origin, dirs, W, rows=(r0 - a, r1 - a))
        _shade(scene, origin, dirs[(r0 - a) * W : (r1 - a) * W], hits, ambient, sky_rgb, out[r0 * W : r1 * W])
    image = out.reshape(H, W, 3)
    if area_box is not None and area_samples > 1:
        _integrate_area(scene, camera, R, origin, area_box, area_samples, ambient, sky_rgb, chunk, image)
    if rng is None or noise_sigma <= 0:
        np.rint(image, out=image)
        np.clip(image, 0, 255, out=image)
        return image.astype(np.uint8)
    # Gaussian noise as 16-bit draws looked up in a table of the normal quantiles, added, rounded and
    # clipped in one compiled pass: a third of the time of rng.standard_normal and three more passes
    draws = np.frombuffer(rng.bytes(2 * image.size), dtype="<u2")
    photo = np.empty(image.shape, np.uint8)
    kernels.add_noise_to_uint8(image.reshape(-1), draws, _normal_quantiles() * np.float32(noise_sigma), photo.reshape(-1))
    return photo


@functools.lru_cache(maxsize=1)
def _normal_quantiles() -> np.ndarray:
    """The standard normal's quantiles at the centres of 65536 equal-probability bins, float32: a 16-bit
    uniform draw looked up here is a Gaussian draw (to 4.2 sigma; the bins' widths are far below a grey level)."""
    from scipy.special import ndtri

    return ndtri((np.arange(1 << 16) + 0.5) / (1 << 16)).astype(np.float32)


def _shade(scene, origin, dirs, hits, ambient, sky_rgb, block) -> None:
    """The colour seen along each ray ``dirs`` (site frame) from ``origin`` with first ``hits``, written into ``block``."""
    block[:] = sky_rgb
    t_hit = np.asarray(hits.t, dtype=float)
    hit = np.isfinite(t_hit)
    # Indoors nearly every ray hits: skip the gather/scatter copies then.
    sel = slice(None) if hit.all() else np.flatnonzero(hit)
    if hit.any():
        d = dirs[sel]
        points = np.empty((len(d), 3), np.float32)  # what surface() works in, in one pass
        kernels.points_along(np.array(origin, np.float64), np.ascontiguousarray(d), np.ascontiguousarray(t_hit[sel]), points)
        _, rgb = scene.surface(points, np.asarray(hits.prim)[sel])
        cos = np.abs(np.einsum("ij,ij->i", np.asarray(hits.normal)[sel], d))
        block[sel] = rgb * (ambient + (1.0 - ambient) * cos.astype(np.float32))[:, None]


def _integrate_area(scene, camera, R, origin, box, k, ambient, sky_rgb, chunk, image, *, every_pixel=False) -> None:
    """Replace the pixels of ``box`` in ``image`` by the mean of k x k rays over each pixel's area.

    Only where the one-ray image changes within a pixel's 3 x 3 neighbourhood (edges, corners, texture):
    elsewhere the k x k mean of a locally smooth image is its centre value to second order, and the
    board's squares are large and flat. On a calibration photo that is about a tenth of the box's pixels;
    ``every_pixel`` integrates all of them (for the test that the two agree)."""
    rows, cols = _area_pixels(image, box, camera, every_pixel)
    if rows.size == 0:
        return
    offsets = (np.arange(k) + 0.5) / k - 0.5  # sub-pixel centres, pixel centres at integers (OpenCV)
    dv, du = np.meshgrid(offsets, offsets, indexing="ij")  # k x k samples, row-major within a pixel
    du, dv = du.ravel(), dv.ravel()
    per_chunk = max(chunk // (k * k), 1)
    for start in range(0, rows.size, per_chunk):
        r, c = rows[start : start + per_chunk], cols[start : start + per_chunk]
        uv = np.column_stack([(c[:, None] + du[None, :]).ravel(), (r[:, None] + dv[None, :]).ravel()])
        xy = camera.undistort_pixels(uv)
        dirs = np.column_stack([xy, np.ones(len(xy))])
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        block = np.empty((len(dirs), 3), dtype=np.float32)
        dirs = dirs @ R.T
        _shade(scene, origin, dirs, scene.cast(np.broadcast_to(origin, dirs.shape), dirs), ambient, sky_rgb, block)
        image[r, c] = block.reshape(len(r), k * k, 3).mean(axis=1, dtype=np.float32)


def _area_pixels(image, box, camera, every_pixel: bool):
    """(rows, cols) of the pixels of ``box`` (u0, v0, u1, v1) to integrate over their area, row-major."""
    from scipy.ndimage import maximum_filter, minimum_filter

    u0, v0, u1, v1 = box
    u0, v0 = max(int(math.floor(u0)), 0), max(int(math.floor(v0)), 0)
    u1, v1 = min(int(math.ceil(u1)) + 1, camera.width), min(int(math.ceil(v1)) + 1, camera.height)
    if u1 <= u0 or v1 <= v0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if every_pixel:
        rr, cc = np.meshgrid(np.arange(v0, v1), np.arange(u0, u1), indexing="ij")
        return rr.ravel(), cc.ravel()
    # one pixel of context around the box, so that its border pixels see their whole neighbourhood
    a0, b0 = max(v0 - 1, 0), max(u0 - 1, 0)
    patch = image[a0 : min(v1 + 1, camera.height), b0 : min(u1 + 1, camera.width)]
    spread = (maximum_filter(patch, size=(3, 3, 1), mode="nearest") - minimum_filter(patch, size=(3, 3, 1), mode="nearest")).max(axis=2)
    rr, cc = np.nonzero(spread[v0 - a0 : v1 - a0, u0 - b0 : u1 - b0] > EDGE_LEVELS)
    return rr + v0, cc + u0


def visible_from(
    scene, camera: Camera, T_site_camera: np.ndarray, points_site, tol_m: float = 0.01, *, chunk: int = RAY_CHUNK
) -> np.ndarray:
    """Truth of "this photo sees the point": (N,) bool.

    In front of the camera, projecting inside the image (with distortion), and the ray from the
    camera centre towards the point meets no surface closer than ``distance - tol_m``. A point in
    free air with nothing in front of it counts as seen.
    """
    T = np.asarray(T_site_camera, dtype=float)
    points = np.asarray(points_site, dtype=float).reshape(-1, 3)
    _, valid = camera.project(se3.transform_points(se3.inverse(T), points))
    seen = np.zeros(points.shape[0], dtype=bool)
    idx = np.flatnonzero(valid)
    origin = T[:3, 3]
    for start in range(0, idx.size, chunk):
        sel = idx[start : start + chunk]
        vec = points[sel] - origin
        dist = np.linalg.norm(vec, axis=1)
        hits = scene.cast(np.broadcast_to(origin, vec.shape), vec / dist[:, None])
        seen[sel] = np.asarray(hits.t, dtype=float) >= dist - tol_m  # inf (no hit) counts as clear
    return seen


# -- JPEG with EXIF --------------------------------------------------------------------------------

EXIF_TIME_FORMAT = "%Y:%m:%d %H:%M:%S"


def write_jpeg(
    path: str | Path,
    image: np.ndarray,
    *,
    time_iso: str,
    focal_mm: float,
    make: str = "Canon",
    model: str = "Canon EOS 1000D",
    quality: int = 92,
) -> None:
    """Write an RGB photo as a JPEG with the EXIF a camera writes; same input, same bytes; atomic.

    EXIF: Make, Model, DateTime and DateTimeOriginal ("YYYY:MM:DD HH:MM:SS"; OffsetTime* when the time
    has a UTC offset, SubSecTimeOriginal when it has fractions), FocalLength (rational),
    ExifImageWidth / ExifImageHeight.
    """
    from PIL import ExifTags, Image
    from PIL.TiffImagePlugin import IFDRational

    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"write_jpeg wants an (H, W, 3) uint8 image, got {image.dtype} {image.shape}")
    when = datetime.fromisoformat(time_iso)
    if not (math.isfinite(focal_mm) and focal_mm > 0):
        raise ValueError(f"focal length must be positive, got {focal_mm}")
    stamp = when.strftime(EXIF_TIME_FORMAT)
    exif = Image.Exif()
    exif[ExifTags.Base.Make] = make
    exif[ExifTags.Base.Model] = model
    exif[ExifTags.Base.DateTime] = stamp
    sub = exif.get_ifd(ExifTags.IFD.Exif)
    sub[ExifTags.Base.ExifVersion] = b"0232"
    sub[ExifTags.Base.DateTimeOriginal] = stamp
    if when.microsecond:
        sub[ExifTags.Base.SubsecTimeOriginal] = f"{when.microsecond:06d}".rstrip("0")
    if when.utcoffset() is not None:
        offset = when.isoformat()[-6:]  # "+HH:MM", EXIF's OffsetTime form
        sub[ExifTags.Base.OffsetTime] = offset
        sub[ExifTags.Base.OffsetTimeOriginal] = offset
    # A rational in millimetres with 1/100 mm resolution, as cameras write it.
    sub[ExifTags.Base.FocalLength] = IFDRational(int(round(focal_mm * 100)), 100)
    sub[ExifTags.Base.ExifImageWidth] = int(image.shape[1])
    sub[ExifTags.Base.ExifImageHeight] = int(image.shape[0])
    with atomic_path(path) as tmp:
        Image.fromarray(image).save(tmp, format="JPEG", quality=int(quality), exif=exif)
