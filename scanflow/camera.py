"""The camera model shared by the simulator and the camera stages: OpenCV's pinhole with distortion.

Conventions:
- Camera frame as OpenCV: x right, y down, z forward. Pixels as OpenCV: the centre of the top-left
  pixel is (0, 0), column u, row v. COLMAP puts that centre at (0.5, 0.5); :meth:`Camera.to_dict`
  writes its ``params`` in COLMAP's convention and ``cx``/``cy`` in OpenCV's (both say so).
- Distortion as OpenCV's 5-parameter model (k1, k2, p1, p2, k3) = COLMAP's FULL_OPENCV with
  k4 = k5 = k6 = 0.
- The scanner head rotates about the scanner's z axis: ``T_scan_camera(a) = Rz(a) @ T_scan_camera0``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from scanflow import se3

SENSOR_MM = (22.2, 14.8)  # APS-C of the EOS 1000D (SENSORS.md)
DEFAULT_DIST = (-0.12, 0.08, 5e-4, 5e-4, -0.01)  # k1, k2, p1, p2, k3: barrel, as an 18 mm kit zoom
MAX_SIDE_PX = 20000
MAX_FOCAL_PX = 1e7  # a 20000 px image at 1e7 px focal length spans 0.1 degrees: beyond, a damaged file
MAX_PRINCIPAL_PX = 10 * MAX_SIDE_PX  # the principal point may sit off a cropped image, not light-years off
MAX_DISTORTION = 1e3  # |k1|, |k2|, |k3|, |p1|, |p2|: real lenses (fisheyes included) stay far below
MODELS = ("FULL_OPENCV", "OPENCV", "PINHOLE")  # what from_dict reads (OPENCV/PINHOLE as fx..cy + dist)


class CameraParameterError(ValueError):
    """Camera parameters that are not a usable camera; ``field`` names the parameter(s)."""

    def __init__(self, field: str, what: str):
        self.field = field
        super().__init__(what)


@dataclass
class Camera:
    """Intrinsics in pixels (OpenCV convention) and OpenCV distortion; validated on construction."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self):
        self.width, self.height = int(self.width), int(self.height)
        for name in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"):
            setattr(self, name, float(getattr(self, name)))
        _validate(self._key())

    # -- construction and files ------------------------------------------------------------------

    @staticmethod
    def from_dslr(
        width_px: int,
        focal_mm: float = 18.0,
        sensor_width_mm: float = SENSOR_MM[0],
        dist=DEFAULT_DIST,
        principal_offset_px=(0.0, 0.0),
        sensor_height_mm: float = SENSOR_MM[1],
    ) -> "Camera":
        """A DSLR-like camera: square pixels, the sensor's aspect ratio, principal point near the centre."""
        width = int(width_px)
        height = int(round(width * sensor_height_mm / sensor_width_mm))
        f = focal_mm / sensor_width_mm * width
        dx, dy = principal_offset_px
        k1, k2, p1, p2, k3 = (float(v) for v in dist)
        return Camera(width, height, f, f, (width - 1) / 2 + dx, (height - 1) / 2 + dy, k1, k2, p1, p2, k3)

    @property
    def dist(self) -> list[float]:
        """OpenCV's distortion vector (k1, k2, p1, p2, k3)."""
        return [self.k1, self.k2, self.p1, self.p2, self.k3]

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def colmap_params(self) -> list[float]:
        """pycolmap FULL_OPENCV params (fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6), COLMAP pixels."""
        return [self.fx, self.fy, self.cx + 0.5, self.cy + 0.5, *self.dist, 0.0, 0.0, 0.0]

    def to_pycolmap(self):
        """A pycolmap FULL_OPENCV camera; its parameters were validated on construction and pycolmap's own
        ``verify_params`` is asked before any use (a camera with wrong parameters can crash pycolmap)."""
        import pycolmap

        cam = pycolmap.Camera(model="FULL_OPENCV", width=self.width, height=self.height, params=self.colmap_params())
        if not cam.verify_params():
            raise CameraParameterError("params", f"pycolmap refuses the parameters {self.colmap_params()}")
        return cam

    def to_dict(self) -> dict:
        """The form of truth/cameras.json: COLMAP's model and params, plus OpenCV's fx..cy and dist."""
        return {
            "model": "FULL_OPENCV",
            "width": self.width,
            "height": self.height,
            "params": self.colmap_params(),
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "dist": self.dist,
            "pixel_convention": "params: COLMAP (top-left pixel centre at 0.5, 0.5); cx, cy: OpenCV (at 0, 0)",
        }

    @staticmethod
    def from_dict(d: dict) -> "Camera":
        """Inverse of :meth:`to_dict`; also reads a dict with only fx, fy, cx, cy, dist (OpenCV pixels)."""
        width, height = (_whole(d, key) for key in ("width", "height"))
        if d.get("model", "FULL_OPENCV") not in MODELS:
            raise CameraParameterError("model", f"camera model {d.get('model')!r}: expected one of {', '.join(MODELS)}")
        if "params" in d:
            if d.get("model", "FULL_OPENCV") != "FULL_OPENCV":
                raise CameraParameterError("model", f"camera model {d.get('model')!r}: only FULL_OPENCV is read")
            params = [float(v) for v in d["params"]]
            if len(params) != 12:
                raise ValueError(f"FULL_OPENCV takes 12 params, found {len(params)}")
            if any(params[9:]):
                raise ValueError("FULL_OPENCV k4, k5, k6 must be 0 (the camera has OpenCV's 5-parameter model)")
            cam = Camera(width, height, params[0], params[1], params[2] - 0.5, params[3] - 0.5, *params[4:9])
            # The readers' keys repeat params; a mismatch means one was edited (or a cx in the wrong convention).
            for name in ("fx", "fy", "cx", "cy"):
                if name in d and abs(float(d[name]) - getattr(cam, name)) > 1e-9:
                    raise ValueError(
                        f"camera dict: {name}={d[name]} and params (OpenCV {name}={getattr(cam, name)}) disagree"
                    )
            if "dist" in d and not np.allclose(np.asarray(d["dist"], dtype=float), cam.dist, rtol=0, atol=1e-12):
                raise ValueError(f"camera dict: dist={d['dist']} and params {cam.dist} disagree")
            return cam
        for key in ("fx", "fy", "cx", "cy"):
            if isinstance(d[key], (bool, str)):
                raise CameraParameterError(key, f"expected a number, got {d[key]!r}")
        dist = d.get("dist", [0] * 5)
        if isinstance(dist, (str, bytes)) or not hasattr(dist, "__len__") or len(dist) not in (4, 5):
            raise CameraParameterError("dist", f"expected k1 k2 p1 p2 [k3], got {dist!r}")
        return Camera(width, height, d["fx"], d["fy"], d["cx"], d["cy"], *[float(v) for v in dist])

    # -- projection ------------------------------------------------------------------------------

    @property
    def fold_r2(self) -> float:
        """Squared normalised radius (x/z)^2 + (y/z)^2 where the radial polynomial folds back (inf: never)."""
        return _radial_fold_s(self.k1, self.k2, self.k3)

    def project(self, points_cam) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of camera-frame points and whether each is in front and inside the image.

        Points beyond the radius where the radial polynomial folds back are invalid too: the
        polynomial would map some of them (far off-axis) back into the image.
        """
        p = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = p[:, 0] / z, p[:, 1] / z
        u, v = _distort(self._key(), x, y)
        uv = np.stack([u, v], axis=1)
        with np.errstate(invalid="ignore"):
            valid = (
                (z > 0)
                & (x * x + y * y < self.fold_r2)
                & (u >= -0.5)
                & (u < self.width - 0.5)
                & (v >= -0.5)
                & (v < self.height - 0.5)
            )
        return uv, valid

    def undistort_pixels(self, uv) -> np.ndarray:
        """Normalised undistorted coordinates (N, 2) (x/z, y/z) of distorted pixels."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        return np.stack(_undistort(self._key(), uv[:, 0], uv[:, 1]), axis=1)

    def pixel_rays(self) -> np.ndarray:
        """(H*W, 3) unit rays in the camera frame through every pixel centre, row-major; cached, read-only."""
        return _pixel_rays(self._key())

    def _key(self) -> tuple:
        # the fields are numbers: a plain tuple, not astuple's deep copy (10x slower, and called per projection)
        return tuple(getattr(self, f.name) for f in dataclasses.fields(self))


# -- intrinsics maths (module level so results cache on the parameter tuple) ------------------------


def _distort(key, x, y):
    """Normalised undistorted (x, y) -> pixels (u, v): OpenCV's model, as cv2.projectPoints."""
    _, _, fx, fy, cx, cy, k1, k2, p1, p2, k3 = key
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return fx * xd + cx, fy * yd + cy


def _jacobian(key, x, y):
    """d(xd, yd)/d(x, y) of the normalised distortion, as (a, b, c, d) = [[a, b], [c, d]]."""
    _, _, _, _, _, _, k1, k2, p1, p2, k3 = key
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d radial / d(r2), times 2 for d r2 / dx = 2x
    a = radial + x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
    b = x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
    d = radial + y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
    return a, b, b, d  # the cross terms are equal


def _undistort(key, u, v, max_iter: int = 100, eps_px: float = 1e-12):
    """Invert the distortion: OpenCV's iteration run to convergence (its default stops after 5 steps)."""
    import cv2

    _, _, fx, fy, cx, cy, k1, k2, p1, p2, k3 = key
    if np.size(u) == 0:
        return np.zeros(0), np.zeros(0)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    src = np.stack([u, v], axis=-1).reshape(-1, 1, 2).astype(np.float64)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_iter, eps_px)
    xy = cv2.undistortPoints(src, K, np.array([k1, k2, p1, p2, k3]), criteria=criteria).reshape(-1, 2)
    return xy[:, 0].copy(), xy[:, 1].copy()


@functools.lru_cache(maxsize=64)
def _radial_fold_s(k1: float, k2: float, k3: float) -> float:
    """Smallest r^2 where d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 0 (inf if it never folds)."""
    # derivative in s = r^2: 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3
    coeffs = np.trim_zeros([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0], "f")
    roots = np.roots(coeffs) if len(coeffs) > 1 else np.array([])
    real = roots[np.abs(roots.imag) < 1e-12].real
    positive = real[real > 0]
    return float(positive.min()) if positive.size else math.inf


def _whole(d: dict, key: str) -> int:
    """An image side of a camera dict: a whole number (not a bool, a string or inf)."""
    value = d[key]
    if isinstance(value, (bool, str)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CameraParameterError(key, f"expected a whole number of pixels, got {value!r}")
    if not math.isfinite(value) or value != int(value):
        raise CameraParameterError(key, f"expected a whole number of pixels, got {value!r}")
    return int(value)


def _validate(key) -> None:
    """Raise CameraParameterError (a ValueError) unless the intrinsics are sane and the distortion is
    invertible over the image; parameters far outside any camera's are refused before any arithmetic
    can overflow (the checks run before OpenCV or pycolmap ever see the parameters)."""
    names = ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    bad = [n for n, v in zip(names, key) if not math.isfinite(v)]
    if bad:
        raise CameraParameterError(bad[0], f"camera parameters must be finite: {key}")
    width, height, fx, fy, cx, cy, k1, k2, p1, p2, k3 = key
    if not (0 < width <= MAX_SIDE_PX and 0 < height <= MAX_SIDE_PX):
        raise CameraParameterError("width/height", f"image size {width} x {height} px outside 1..{MAX_SIDE_PX}")
    if fx <= 0 or fy <= 0:
        raise CameraParameterError("fx/fy", f"focal lengths must be positive: fx={fx}, fy={fy}")
    if not (1.0 / MAX_FOCAL_PX <= min(fx, fy) and max(fx, fy) <= MAX_FOCAL_PX):
        raise CameraParameterError("fx/fy", f"focal lengths fx={fx}, fy={fy} px outside {1 / MAX_FOCAL_PX:g}.."
                                   f"{MAX_FOCAL_PX:g} px")
    if max(abs(cx), abs(cy)) > MAX_PRINCIPAL_PX:
        raise CameraParameterError("cx/cy", f"principal point ({cx}, {cy}) px is beyond {MAX_PRINCIPAL_PX:g} px")
    big = [(n, v) for n, v in zip(names[6:], key[6:]) if abs(v) > MAX_DISTORTION]
    if big:
        raise CameraParameterError(big[0][0], f"distortion {big[0][0]}={big[0][1]} is no lens's (|value| <= "
                                   f"{MAX_DISTORTION:g})")
    try:
        _validate_distortion(key)
    except (OverflowError, FloatingPointError) as e:  # left for a combination the bounds above let through
        raise CameraParameterError("dist", f"distortion out of numeric range: {e}") from None


@functools.lru_cache(maxsize=64)
def _validate_distortion(key) -> None:
    width, height, fx, fy, cx, cy, k1, k2, p1, p2, k3 = key
    # The farthest image corner, in distorted normalised coordinates, with a margin for tangential terms.
    corners_u = np.array([-0.5, width - 0.5, -0.5, width - 0.5])
    corners_v = np.array([-0.5, -0.5, height - 0.5, height - 0.5])
    rd_corner = float(np.max(np.hypot((corners_u - cx) / fx, (corners_v - cy) / fy)))
    need = rd_corner * 1.05 + 2.0 * (abs(p1) + abs(p2)) * (1.0 + rd_corner**2)
    s_fold = _radial_fold_s(k1, k2, k3)
    if math.isfinite(s_fold):
        r = math.sqrt(s_fold)
        reach = r * (1.0 + k1 * r**2 + k2 * r**4 + k3 * r**6)
        if reach <= need:
            raise CameraParameterError(
                "dist",
                f"distortion (k1={k1}, k2={k2}, k3={k3}) is not monotonic over the image: the radial "
                f"polynomial folds at distorted radius {reach:.3f}, the image reaches {rd_corner:.3f}"
            )
        r_max = r
    else:
        r_max = math.inf
    # The 2D map must keep its orientation (no fold from the tangential terms) over the image's
    # undistorted footprint: find the radius r_u with g(r_u) = need on the monotonic branch by
    # bisection, then check the Jacobian on a grid of that disc.
    lo, hi = 0.0, min(r_max, 10.0 * need + 1.0)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mid * (1.0 + k1 * mid**2 + k2 * mid**4 + k3 * mid**6) < need:
            lo = mid
        else:
            hi = mid
    r_u = hi
    gx, gy = np.meshgrid(np.linspace(-r_u, r_u, 201), np.linspace(-r_u, r_u, 201))
    inside = gx**2 + gy**2 <= r_u**2
    a, b, c, d = _jacobian(key, gx[inside], gy[inside])
    if np.min(a * d - b * c) <= 0:
        raise CameraParameterError("dist", f"distortion (p1={p1}, p2={p2}) folds the image: not invertible over it")


@functools.lru_cache(maxsize=2)  # each entry is H*W*3 doubles (41 MB at 1600 x 1067)
def _pixel_rays(key) -> np.ndarray:
    width, height = key[0], key[1]
    v, u = np.meshgrid(np.arange(height, dtype=float), np.arange(width, dtype=float), indexing="ij")
    u, v = u.ravel(), v.ravel()
    x, y = _undistort(key, u, v)
    # Round trip: the rays must land back on their pixels, or the inversion did not converge.
    pu, pv = _distort(key, x, y)
    err = float(np.max(np.hypot(pu - u, pv - v)))
    if not err < 0.01:
        raise ValueError(f"distortion inversion failed: round trip error {err:.3g} px over the image")
    rays = np.stack([x, y, np.ones_like(x)], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rays.setflags(write=False)  # shared by every caller through the cache
    return rays


def T_scan_camera_at(T_scan_camera0: np.ndarray, head_angle_rad: float) -> np.ndarray:
    """The camera pose after the head turned by ``head_angle_rad`` about the scanner's z axis."""
    return se3.from_axis_angle([0.0, 0.0, 1.0], head_angle_rad) @ np.asarray(T_scan_camera0, dtype=float)
