"""colour: colour each point of a scan from the photos of its position, only from photos that see it.

For every photo (a pinhole camera, or OpenCV distortion; ``T_scan_camera(a) = Rz(a) T_scan_camera0``)
the candidates are the points in front of the camera that project inside the image. The occlusion
test (``scanflow.visibility``; ``method`` "embree": rays against the scan's own surface, "kdtree": the
point-to-segment test with its angular voxel index; both take the same decisions) keeps those the
camera sees. Each point takes its colour from the visible photo that sees it most frontally (the
smallest angle between the viewing ray and the optical axis: the least distorted, least
vignetted part of a photo), bilinearly sampled and divided by that photo's exposure gain. Gains
(per photo and channel) come from the points two photos both see: least squares on the medians of
their log ratios, the first photo fixed at 1. A point no photo sees gets no colour: rgb 0 0 0, its
``photo`` is -1, and the scan's meta says which points those are (:func:`uncoloured_mask`).

Outputs: the canonical scan with rgb (``out_scan``); ``out_choice`` (.npz): ``photo`` (int16 per
point, -1 none), ``photo_without_test`` (the same rule over every candidate, the test skipped),
``candidates`` and ``visible`` (np.packbits(axis=1) of the (points, photos) booleans); ``out_summary``:

  points, coloured       all points / those given a colour
  seen_by_no_photo       points - coloured: no photo frames them, or every photo that frames them is hidden
  hidden                 of those, the points that some photo frames but the test hid in every one
  outside_photos         of those, the points no photo frames (in front and inside the image)
  hidden_pairs           point-photo pairs inside a photo that the test rejected
  tests                  point-photo pairs inside a photo (each is one visibility test)
  visibility_seconds     the test's wall time, building its index or surface included
  tests_per_second       tests / visibility_seconds (null when the test is off)
  stage_seconds          the whole call, reading and writing included
  gains                  per photo [r, g, b], the factor its exposure was brighter than photo 0's
"""

import argparse
import base64
import logging
import math
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanflow import se3
from scanflow import visibility as vis
from scanflow.camera import Camera, T_scan_camera_at
from scanflow.errors import DriverError, ScanflowError
from scanflow.files import read_json, write_json, write_npz
from scanflow.scanfile import read_scan, write_scan
from scanflow.stage import main

METHODS = ("embree", "kdtree")
GAIN_RANGE = (10.0, 245.0)  # pixel values trusted for exposure ratios (not dark, not saturated)
GAIN_MIN_SHARED = 30  # points two photos must share for their ratio to count

log = logging.getLogger("scanflow.colour")


# -- inputs ------------------------------------------------------------------------------------------


def camera_from_dict(d, source: str = "camera") -> Camera:
    """A Camera from PINHOLE ``{model, width, height, fx, fy, cx, cy}`` or Camera.to_dict()'s FULL_OPENCV.

    ``cx``/``cy`` are OpenCV's (top-left pixel centre at 0, 0); a PINHOLE or OPENCV given only by
    COLMAP ``params`` (the centre at 0.5, 0.5) is converted. Errors name ``source`` and the field.
    """
    if not isinstance(d, dict):
        raise ScanflowError(source, "camera", f"expected a mapping, got {type(d).__name__}")
    model = d.get("model", "FULL_OPENCV" if "params" in d else "PINHOLE")
    if model not in ("PINHOLE", "FULL_OPENCV", "OPENCV"):
        raise ScanflowError(source, "model", f"camera model {model!r}: expected PINHOLE, OPENCV or FULL_OPENCV")
    d = dict(d)
    if model in ("PINHOLE", "OPENCV") and "fx" not in d and "params" in d:
        # COLMAP's params: fx fy cx cy (+ k1 k2 p1 p2 for OPENCV), the top-left pixel centre at 0.5, 0.5
        params = _numbers(d.pop("params"), source, "params", 4 if model == "PINHOLE" else 8)
        d.update(fx=params[0], fy=params[1], cx=params[2] - 0.5, cy=params[3] - 0.5)
        if model == "OPENCV":
            d["dist"] = params[4:]
    for key in ("width", "height"):
        value = _number(d.get(key), source, key)
        if value != int(value) or value <= 0:
            raise ScanflowError(
                source, key, f"image {key} must be a positive whole number of pixels, got {d.get(key)!r}"
            )
    if "params" not in d or model != "FULL_OPENCV":
        for key in ("fx", "fy", "cx", "cy"):
            _number(d.get(key), source, key)
        d.pop("params", None)
    for key in ("fx", "fy"):
        if key in d and _number(d[key], source, key) <= 0:
            raise ScanflowError(source, key, f"focal length {key} must be positive, got {d[key]}")
    if "dist" in d:
        dist = _numbers(d["dist"], source, "dist", None)
        if not 4 <= len(dist) <= 5:
            raise ScanflowError(source, "dist", f"expected k1 k2 p1 p2 [k3], got {len(dist)} values")
        if model == "PINHOLE" and any(dist):
            raise ScanflowError(source, "dist", "a PINHOLE camera has no distortion")
        d["dist"] = dist + [0.0] * (5 - len(dist))
    if model == "FULL_OPENCV" and "params" in d:
        params = _numbers(d["params"], source, "params", 12)
        for name, value in zip(("fx", "fy"), params[:2]):
            if value <= 0:
                raise ScanflowError(source, f"params ({name})", f"focal length {name} must be positive, got {value}")
    try:
        return Camera.from_dict({k: v for k, v in d.items() if k != "model" or v == "FULL_OPENCV"})
    except (ValueError, KeyError, TypeError, OverflowError) as e:  # CameraParameterError names the field
        raise ScanflowError(source, getattr(e, "field", "camera"), str(e)) from None


def _number(value, source: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScanflowError(source, key, f"expected a finite number, got {value!r}")
    return float(value)


def _numbers(values, source: str, key: str, n: int | None) -> list[float]:
    if not isinstance(values, (list, tuple)) or (n is not None and len(values) != n):
        raise ScanflowError(source, key, f"expected a list of {n or 'some'} numbers, got {values!r}")
    return [_number(v, f"{source}", f"{key}[{i}]") for i, v in enumerate(values)]


def load_camera(path: str, day: str | None = None) -> dict:
    """The camera dict of a JSON file: the undistort stage's ``{camera: ...}``, a bare camera dict,
    ``{intrinsics: ...}``, or the truth's per-day ``{<day>: {intrinsics: ...}}`` (``day`` needed)."""
    data = read_json(path)
    if isinstance(data, dict) and isinstance(data.get("camera"), dict):
        return data["camera"]
    if isinstance(data, dict) and isinstance(data.get("intrinsics"), dict):
        return data["intrinsics"]
    if isinstance(data, dict) and "width" in data:
        return data
    return _day_entry(path, data, day, "intrinsics")


def load_extrinsic(path: str, day: str | None = None) -> list:
    """``T_scan_camera`` at head angle 0 from ``{T_scan_camera: 4x4}`` or the truth's ``{<day>: {...}}``."""
    data = read_json(path)
    if isinstance(data, dict) and "T_scan_camera" in data:
        return data["T_scan_camera"]
    return _day_entry(path, data, day, "T_scan_camera")


def _day_entry(path, data, day, key):
    if not isinstance(data, dict):
        raise ScanflowError(path, None, f"expected a JSON object with {key!r}")
    days = sorted(k for k, v in data.items() if isinstance(v, dict) and key in v)
    if not days:
        raise ScanflowError(path, key, f"no {key!r} in the file")
    if day is None:
        if len(days) > 1:
            raise ScanflowError(path, key, f"the file holds {key!r} for several days ({', '.join(days)}): name the day")
        day = days[0]
    if day not in days:
        raise ScanflowError(path, day, f"no {key!r} for day {day!r} (found: {', '.join(days)})")
    return data[day][key]


def load_photo_list(
    path: str, photo_dir: str | None = None, photos: list[str] | None = None
) -> tuple[list[str], list[float]]:
    """Photo files and head angles from a JSON with ``photos: [{file, head_angle_rad, [source]}]``
    (the undistort stage's list, or import/photos/<scan>.json).

    ``photo_dir``: files are ``photo_dir/file``, or ``photo_dir/<name of file>``. ``photos``: the
    files themselves, matched to the entries by name (``file`` or ``source``), else by order.
    """
    data = read_json(path)
    entries = data.get("photos") if isinstance(data, dict) else None
    if not isinstance(entries, list) or not entries:
        raise ScanflowError(path, "photos", "expected a non-empty list of photos")
    angles, names = [], []
    for k, e in enumerate(entries):
        if not isinstance(e, dict) or "file" not in e:
            raise ScanflowError(path, f"photos[{k}]", "expected {file, head_angle_rad}")
        angles.append(_number(e.get("head_angle_rad"), str(path), f"photos[{k}].head_angle_rad"))
        names.append(str(e["file"]))
    if photos is None:
        if photo_dir is None:
            raise ScanflowError(path, "photos", "give the folder of the photos or the files")
        files = []
        for name in names:
            full = Path(photo_dir) / name
            files.append(str(full if full.is_file() else Path(photo_dir) / Path(name).name))
        return files, angles
    photos = [str(p) for p in photos]
    if len(photos) != len(entries):
        raise ScanflowError(path, "photos", f"lists {len(entries)} photos, {len(photos)} files given")
    by_name = {}
    for k, e in enumerate(entries):
        for key in ("file", "source"):
            if key in e:
                by_name.setdefault(Path(str(e[key])).name, k)
    order = [by_name.get(Path(p).name) for p in photos]
    if None in order or len(set(order)) != len(order):
        return photos, angles  # names do not match (renamed files): the list's order
    files = [""] * len(photos)
    for p, k in zip(photos, order):
        files[k] = p
    return files, angles


def read_photo(path: str, camera: Camera) -> np.ndarray:
    """(H, W, 3) uint8 RGB; the size must be the camera's."""
    import cv2

    if not Path(path).is_file():
        raise DriverError(path, None, "photo not found")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DriverError(path, None, "cannot decode the photo (not an image, or truncated)")
    h, w = image.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise ScanflowError(path, "size", f"the photo is {w} x {h} px, the camera {camera.width} x {camera.height} px")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(M, 3) float32 colours at OpenCV pixel positions (centre of the top-left pixel at 0, 0)."""
    h, w = image.shape[:2]
    u = np.clip(uv[:, 0], 0.0, w - 1.0)
    v = np.clip(uv[:, 1], 0.0, h - 1.0)
    x0 = np.minimum(u.astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(v.astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx = (u - x0).astype(np.float32)[:, None]
    fy = (v - y0).astype(np.float32)[:, None]
    img = image.astype(np.float32, copy=False) if image.dtype == np.float32 else image
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


# -- which points each photo frames -------------------------------------------------------------------


@dataclass
class View:
    """One photo: its pose, the points that may matter (``pool``) and those it frames (``targets``)."""

    k: int
    C: np.ndarray  # camera centre, scanner frame
    R: np.ndarray  # camera axes (columns), scanner frame
    pool: np.ndarray  # indices of points near the view (candidates and possible occluders)
    local: np.ndarray  # targets as indices into pool
    targets: np.ndarray  # point indices inside the photo
    uv: np.ndarray  # their pixels
    score: np.ndarray  # cos of the angle between the viewing ray and the optical axis
    margins: np.ndarray | None = None
    hidden: np.ndarray | None = None

    def vectors(self, xyz: np.ndarray) -> np.ndarray:
        """(len(pool), 3) camera-frame vectors from C: computed when needed, not kept (at 10 M points the
        six views' vectors were 0.5 GB held through the whole stage)."""
        return (xyz[self.pool] - self.C) @ self.R


def view_window(camera: Camera, R0: np.ndarray, samples: int = 64) -> tuple[float, float, float, float]:
    """(azimuth of the optical axis, half-width in azimuth, lowest, highest elevation) of the photo,
    in the scanner frame at head angle 0; the half-width is pi when a pole of the z axis is inside."""
    w, h = camera.width, camera.height
    t = np.linspace(0.0, 1.0, samples)
    us = np.concatenate([t * w, np.full(samples, w), (1 - t) * w, np.zeros(samples)]) - 0.5
    vs = np.concatenate([np.zeros(samples), t * h, np.full(samples, h), (1 - t) * h]) - 0.5
    xy = camera.undistort_pixels(np.column_stack([us, vs]))
    rays = np.column_stack([xy, np.ones(len(xy))]) @ R0.T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    axis = R0[:, 2]
    az0 = math.atan2(axis[1], axis[0])
    el = np.arcsin(np.clip(rays[:, 2], -1.0, 1.0))
    lo, hi = float(min(el.min(), math.asin(axis[2]))), float(max(el.max(), math.asin(axis[2])))
    _, up_in = camera.project((np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]) @ R0))
    if up_in[0]:
        hi = math.pi / 2
    if up_in[1]:
        lo = -math.pi / 2
    if up_in.any() or np.cos(el).min() < 1e-3:
        return az0, math.pi, lo, hi
    daz = (np.arctan2(rays[:, 1], rays[:, 0]) - az0 + math.pi) % (2 * math.pi) - math.pi
    return az0, float(np.abs(daz).max()), lo, hi


def _views(xyz, camera, T0, head_angles, slack: float, threads: int) -> list[View]:
    """Project the points into every photo, after a cheap cull by azimuth and elevation windows."""
    R0, c0 = T0[:3, :3], T0[:3, 3]
    az0, half, el_lo, el_hi = view_window(camera, R0)
    zc, rc = float(c0[2]), float(np.hypot(c0[0], c0[1]))  # every camera centre is on this circle
    # Elevation of each point from anywhere on the camera circle: an interval.
    h = xyz[:, 2] - zc
    dxy = np.hypot(xyz[:, 0], xyz[:, 1])
    d_near, d_far = np.maximum(dxy - rc, 0.0), dxy + rc
    e1, e2 = np.arctan2(h, d_near), np.arctan2(h, d_far)
    near_el = np.flatnonzero((np.maximum(e1, e2) >= el_lo - slack) & (np.minimum(e1, e2) <= el_hi + slack))
    az = np.arctan2(xyz[near_el, 1], xyz[near_el, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        parallax = np.where(dxy[near_el] > rc, np.arcsin(np.clip(rc / dxy[near_el], 0.0, 1.0)), math.pi)

    def one(k: int) -> View:
        a = head_angles[k]
        T = T_scan_camera_at(T0, a)
        R, C = T[:3, :3], T[:3, 3]
        if half + slack >= math.pi:
            pool = near_el
        else:
            daz = np.abs((az - (az0 + a) + math.pi) % (2 * math.pi) - math.pi)
            pool = near_el[daz <= half + slack + parallax]
        view = View(k, C, R, pool, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0))
        v = view.vectors(xyz)
        uv, valid = camera.project(v)
        view.local = np.flatnonzero(valid)
        vl = v[view.local]
        view.targets, view.uv, view.score = pool[view.local], uv[view.local], vl[:, 2] / np.linalg.norm(vl, axis=1)
        return view

    with ThreadPoolExecutor(max_workers=max(1, threads)) as ex:
        return list(ex.map(one, range(len(head_angles))))


# -- the stage --------------------------------------------------------------------------------------


def colour_scan(
    scan: str,
    photos: list[str],
    head_angles: list[float],
    camera: dict,
    T_scan_camera0,
    out_scan: str,
    out_choice: str,
    out_summary: str,
    method: str = "kdtree",
    t_factor: float = 1.0,
    margin_m: float = 0.05,
    use_test: bool = True,
    spacing_rad: float | None = None,
    min_grazing_deg: float = 1.0,
    threads: int = 2,
    camera_source: str = "camera",
    extrinsic_source: str = "T_scan_camera0",
) -> dict:
    """Colour ``scan`` from ``photos`` taken at ``head_angles`` (radians); see the module docstring.

    ``t_factor``: the test's threshold t is ``t_factor`` times the scan's angular step (measured,
    or ``spacing_rad``) times the distance along the ray (the point spacing at that range);
    ``margin_m``: occluders closer to P along the ray are P's own surface (plus a grazing term);
    ``min_grazing_deg``: see scanflow.visibility.ScanSurface. Returns the summary.
    """
    started = time.monotonic()
    if method not in METHODS:
        raise ScanflowError(None, "method", f"unknown visibility method {method!r} (known: {', '.join(METHODS)})")
    for name, value in (("t_factor", t_factor), ("margin_m", margin_m), ("min_grazing_deg", min_grazing_deg)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0) or (
            name == "t_factor" and value == 0
        ):
            raise ScanflowError(None, name, f"must be a positive number, got {value!r}")
    cam = camera_from_dict(camera, camera_source)
    try:
        T0 = se3.from_rows(T_scan_camera0, where="T_scan_camera")
    except (ValueError, TypeError) as e:
        raise ScanflowError(extrinsic_source, "T_scan_camera", str(e)) from None
    if len(photos) != len(head_angles) or not photos:
        raise ScanflowError(
            None,
            "photos",
            f"{len(photos)} photos and {len(head_angles)} head angles: need one angle per photo, at least one photo",
        )
    head_angles = [_number(a, "head_angles", f"[{k}]") for k, a in enumerate(head_angles)]
    for p in photos:
        if not Path(p).is_file():
            raise DriverError(p, None, "photo not found")

    s = read_scan(scan)
    n, n_photos = len(s), len(photos)
    xyz = s.xyz
    try:
        surf = vis.ScanSurface(xyz, s.row, s.column, spacing_rad=spacing_rad, min_grazing_deg=min_grazing_deg)
    except ValueError as e:
        raise ScanflowError(scan, "points", str(e)) from None
    spacing = surf.spacing
    alpha = float(t_factor) * spacing
    slack = 3.0 * math.atan(alpha)
    views = _views(xyz, cam, T0, head_angles, slack, threads)
    tests = int(sum(v.targets.size for v in views))

    # Margins need normals at every target (computed once per point).
    framed_any = np.zeros(n, dtype=bool)
    for v in views:
        framed_any[v.targets] = True
    union = np.flatnonzero(framed_any)
    normal_at = np.zeros((n, 3))
    if union.size:
        normal_at[union] = surf.normals(union)
    for v in views:
        v.margins = vis.along_ray_margins(xyz[v.targets], normal_at[v.targets], v.C, alpha, margin_m, min_grazing_deg)
    del normal_at, framed_any, union

    vis_stats = {"build_seconds": 0.0, "test_seconds": 0.0}
    if use_test and tests:
        _visibility(views, xyz, surf, method, alpha, threads, vis_stats)
    else:
        for v in views:
            v.hidden = np.zeros(v.targets.size, dtype=bool)
    visibility_seconds = vis_stats["build_seconds"] + vis_stats["test_seconds"]

    # Colours of the visible pairs, then the choice and the exposure gains.
    def sample(v: View):
        image = read_photo(photos[v.k], cam)
        keep = ~v.hidden
        return v.targets[keep], sample_bilinear(image, v.uv[keep]), v.score[keep]

    with ThreadPoolExecutor(max_workers=max(1, threads)) as ex:
        seen = list(ex.map(sample, views))
    gains = estimate_gains([(idx, rgb) for idx, rgb, _ in seen])

    photo = np.full(n, -1, dtype=np.int16)
    best = np.full(n, -np.inf)
    colour = np.zeros((n, 3), dtype=np.float32)
    for k, (idx, rgb, score) in enumerate(seen):
        better = score > best[idx]
        i = idx[better]
        best[i], photo[i] = score[better], k
        colour[i] = rgb[better] / gains[k]
    photo_without = np.full(n, -1, dtype=np.int16)
    best_without = np.full(n, -np.inf)
    candidates = np.zeros((n, n_photos), dtype=bool)
    visible = np.zeros((n, n_photos), dtype=bool)
    for v in views:
        better = v.score > best_without[v.targets]
        i = v.targets[better]
        best_without[i], photo_without[i] = v.score[better], v.k
        candidates[v.targets, v.k] = True
        visible[v.targets[~v.hidden], v.k] = True

    coloured = photo >= 0
    framed = candidates.any(axis=1)
    hidden_pairs = int(sum(int(v.hidden.sum()) for v in views))
    packed = {"candidates": np.packbits(candidates, axis=1), "visible": np.packbits(visible, axis=1)}
    del views, seen, surf, candidates, visible, best, best_without  # what the writing below does not need
    rgb = np.zeros((n, 3), dtype=np.uint8)
    rgb[coloured] = np.clip(np.rint(colour[coloured]), 0, 255).astype(np.uint8)
    mask = ~coloured
    meta = dict(s.meta)
    meta["colour"] = {
        "method": method if use_test else "none",
        "photos": [Path(p).name for p in photos],
        "coloured_points": int(coloured.sum()),
        "uncoloured_points": int(mask.sum()),
        "uncoloured_rgb": [0, 0, 0],
        "uncoloured_mask": {
            "encoding": "base64 of zlib of numpy.packbits(mask) (big bit order), one bit per point in file order",
            "data": base64.b64encode(zlib.compress(np.packbits(mask).tobytes(), 9)).decode("ascii"),
        },
        "choice_file": Path(out_choice).name,
    }
    s.rgb, s.meta = rgb, meta
    write_scan(out_scan, s)
    write_npz(out_choice, photo=photo, photo_without_test=photo_without, **packed, photos=np.int64(n_photos))
    summary = {
        "scan": Path(scan).stem,
        "points": n,
        "coloured": int(coloured.sum()),
        "seen_by_no_photo": int(mask.sum()),
        "hidden": int((mask & framed).sum()),
        "outside_photos": int((~framed).sum()),
        "hidden_pairs": hidden_pairs,
        "tests": tests,
        "photos": n_photos,
        "method": method if use_test else "none",
        "use_test": bool(use_test),
        "gains": [[round(float(g), 5) for g in row] for row in gains],
        "coloured_from_photo": np.bincount(photo[coloured].astype(np.int64), minlength=n_photos).tolist(),
        "coloured_without_test": int((photo_without >= 0).sum()),
        "spacing_rad": spacing,
        "t_factor": float(t_factor),
        "alpha_rad": alpha,
        "margin_m": float(margin_m),
        "min_grazing_deg": float(min_grazing_deg),
        "threads": int(threads),
        "visibility_seconds": round(visibility_seconds, 4),
        "visibility_build_seconds": round(vis_stats["build_seconds"], 4),
        "visibility_test_seconds": round(vis_stats["test_seconds"], 4),
        "tests_per_second": (round(tests / visibility_seconds, 1) if use_test and visibility_seconds > 0 else None),
        "surface_triangles": vis_stats.get("triangles"),
        "stage_seconds": None,
    }
    summary["stage_seconds"] = round(time.monotonic() - started, 3)
    write_json(out_summary, summary)
    log.info(
        "%s: %d points, %d coloured, %d hidden, %d outside the photos; %d tests in %.2f s (%s, %.2g/s); stage %.1f s",
        summary["scan"], n, summary["coloured"], summary["hidden"], summary["outside_photos"], tests,
        visibility_seconds, summary["method"], summary["tests_per_second"] or 0, summary["stage_seconds"],
    )  # fmt: skip
    return summary


def _visibility(
    views: list[View], xyz, surf: vis.ScanSurface, method: str, alpha: float, threads: int, stats: dict
) -> None:
    if method == "embree":
        import open3d  # noqa: F401  (importing it takes 0.6 s: not part of the test)
    t = time.monotonic()
    if method == "kdtree":

        def one(v: View):
            v.hidden = vis.hidden_by_points(v.vectors(xyz), v.local, v.margins, alpha)

        with ThreadPoolExecutor(max_workers=max(1, threads)) as ex:
            list(ex.map(one, views))
        stats["test_seconds"] = time.monotonic() - t
        return
    near = np.zeros(len(xyz), dtype=bool)
    for v in views:
        near[v.pool] = True
    vertices, triangles = surf.mesh(near)
    scene = vis.SurfaceScene(vertices, triangles, threads=threads)
    stats["triangles"] = int(len(triangles))
    stats["build_seconds"] = time.monotonic() - t
    t = time.monotonic()
    C = np.concatenate([np.broadcast_to(v.C, (v.targets.size, 3)) for v in views])
    hidden = scene.hidden(
        C, xyz[np.concatenate([v.targets for v in views])], np.concatenate([v.margins for v in views])
    )
    start = 0
    for v in views:
        v.hidden = hidden[start : start + v.targets.size]
        start += v.targets.size
    stats["test_seconds"] = time.monotonic() - t


def estimate_gains(seen: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Per photo and channel, its exposure relative to photo 0: (P, 3), photo 0 = 1.

    ``seen[k]``: (sorted point indices, (M, 3) colours) of what photo k sees. For each pair of
    photos, the median log ratio over the points both see (values within GAIN_RANGE); then least
    squares over the pairs weighted by the shared counts, photo 0 fixed; a photo that shares
    nothing with the others keeps 1.
    """
    P = len(seen)
    if P < 2:
        return np.ones((P, 3))
    lo, hi = GAIN_RANGE
    rows = []
    for a in range(P):
        for b in range(a + 1, P):
            ia, ib = seen[a][0], seen[b][0]
            if ia.size == 0 or ib.size == 0:
                continue
            _, ka, kb = np.intersect1d(ia, ib, assume_unique=True, return_indices=True)
            if ka.size < GAIN_MIN_SHARED:
                continue
            ca, cb = seen[a][1][ka], seen[b][1][kb]
            ok = ((ca > lo) & (ca < hi) & (cb > lo) & (cb < hi)).all(axis=1)
            if ok.sum() < GAIN_MIN_SHARED:
                continue
            d = np.median(np.log(ca[ok]) - np.log(cb[ok]), axis=0)
            rows.append((a, b, d, float(ok.sum())))
    if not rows:
        return np.ones((P, 3))
    A = np.zeros((P, P))
    y = np.zeros((P, 3))
    for a, b, d, w in rows:  # w (g_a - g_b - d)^2
        A[a, a] += w
        A[b, b] += w
        A[a, b] -= w
        A[b, a] -= w
        y[a] += w * d
        y[b] -= w * d
    lam = 1e-9 * sum(r[3] for r in rows)  # keeps photos that share nothing at g = 0
    A_red = A[1:, 1:] + lam * np.eye(P - 1)
    g = np.zeros((P, 3))
    g[1:] = np.linalg.solve(A_red, y[1:])
    return np.exp(g)


def uncoloured_mask(scan) -> np.ndarray:
    """(N,) bool: the points of a coloured scan (a Scan or its meta) that got no colour."""
    meta = scan.meta if hasattr(scan, "meta") else scan
    entry = meta["colour"]["uncoloured_mask"]
    n = len(scan) if hasattr(scan, "meta") else meta["colour"]["coloured_points"] + meta["colour"]["uncoloured_points"]
    bits = np.unpackbits(np.frombuffer(zlib.decompress(base64.b64decode(entry["data"])), dtype=np.uint8))
    return bits[:n].astype(bool)


# -- command line and Snakemake ---------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/colour.py", description=__doc__.splitlines()[0])
    p.add_argument("scan", help="canonical scan (import/<scan>.ply)")
    p.add_argument(
        "--photo-list",
        required=True,
        help="JSON with photos: [{file, head_angle_rad}] (undistort's list or import/photos/<scan>.json)",
    )
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--photo-dir", help="folder the listed files are in (or relative to)")
    g.add_argument("--photos", nargs="+", help="the photo files")
    p.add_argument(
        "--camera",
        required=True,
        help="camera JSON (undistort's {camera}, a camera dict, or truth/cameras.json with --day)",
    )
    p.add_argument(
        "--extrinsic", required=True, help="JSON with T_scan_camera at head angle 0 (or truth/cameras.json with --day)"
    )
    p.add_argument("--day", help="the day, for files keyed by day")
    p.add_argument(
        "--method",
        choices=METHODS,
        default="kdtree",
        help="visibility test (default kdtree: the faster, see BENCHMARKS.md)",
    )
    p.add_argument("--t-factor", type=float, default=1.0, help="threshold t in scanner steps (default 1)")
    p.add_argument("--margin-m", type=float, default=0.05, help="along-ray margin before P (default 0.05 m)")
    p.add_argument(
        "--min-grazing-deg",
        type=float,
        default=1.0,
        help="surfaces seen at a smaller angle are not trusted (default 1)",
    )
    p.add_argument("--spacing-rad", type=float, help="the scanner's angular step (default: measured)")
    p.add_argument("--no-test", dest="use_test", action="store_false", help="colour without the occlusion test")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out-scan", required=True)
    p.add_argument("--out-choice", required=True)
    p.add_argument("--out-summary", required=True)
    return p


def _from_cli(kw: dict) -> dict:
    photos, angles = load_photo_list(kw.pop("photo_list"), kw.pop("photo_dir"), kw.pop("photos"))
    day = kw.pop("day")
    cam_path, ext_path = kw.pop("camera"), kw.pop("extrinsic")
    return dict(
        kw,
        photos=photos,
        head_angles=angles,
        camera=load_camera(cam_path, day),
        T_scan_camera0=load_extrinsic(ext_path, day),
        camera_source=cam_path,
        extrinsic_source=ext_path,
    )


def _from_snakemake(smk) -> dict:
    """input: scan, photos (the undistorted folder, or files), camera (JSON; its ``photos`` list the
    photos unless input.photo_list is given), extrinsic; params: method, t_factor, margin_m,
    use_test, day, spacing_rad (all optional); output: scan, choice, summary; threads."""
    inp, params = smk.input, smk.params
    cam_path, ext_path = str(inp.camera), str(inp.extrinsic)
    listing = str(getattr(inp, "photo_list", None) or cam_path)
    given = [str(p) for p in (inp.photos if isinstance(inp.photos, (list, tuple)) else [inp.photos])]
    if len(given) == 1 and Path(given[0]).is_dir():
        photos, angles = load_photo_list(listing, photo_dir=given[0])
    else:
        photos, angles = load_photo_list(listing, photos=given)
    day = getattr(params, "day", None)
    return dict(
        scan=str(inp.scan),
        photos=photos,
        head_angles=angles,
        camera=load_camera(cam_path, day),
        T_scan_camera0=load_extrinsic(ext_path, day),
        out_scan=str(smk.output.scan),
        out_choice=str(smk.output.choice),
        out_summary=str(smk.output.summary),
        method=getattr(params, "method", "kdtree"),
        t_factor=float(getattr(params, "t_factor", 1.0)),
        margin_m=float(getattr(params, "margin_m", 0.05)),
        min_grazing_deg=float(getattr(params, "min_grazing_deg", 1.0)),
        use_test=bool(getattr(params, "use_test", True)),
        spacing_rad=getattr(params, "spacing_rad", None),
        threads=int(smk.threads),
        camera_source=cam_path,
        extrinsic_source=ext_path,
    )


if __name__ == "__main__":
    main(
        "colour",
        colour_scan,
        build_parser,
        _from_cli,
        _from_snakemake,
        ("out_scan", "out_choice", "out_summary"),
        globals().get("snakemake"),
    )
