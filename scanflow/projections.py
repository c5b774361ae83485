"""Panorama projections of a scan's spherical coordinates (Houshiar et al. 2013; 3DTK ``fbr/projection.cc``).

Every projection maps a direction (azimuth ``az``, elevation ``el``; radians, scanner frame x forward,
y left, z up: ``az = atan2(y, x)``, ``el = atan2(z, hypot(x, y))``) to a continuous pixel ``(u, v)``
and back. Pixel convention (OpenCV's): the pixel in row ``i``, column ``j`` has its centre at
``(u, v) = (j, i)`` and covers ``[j - 0.5, j + 0.5) x [i - 0.5, i + 0.5)``, so a SIFT key point's
``pt`` goes into :meth:`Projection.inverse` as it is. ``u`` grows to the right with decreasing azimuth
(the view from the scanner: what is on its left is on the image's left), ``v`` grows downwards with
decreasing elevation; the scanner's forward direction (azimuth 0) is in the middle of each
full-circle image.

Families (docs/panoramas.md has the formulas):

* full circle, azimuth linear (``periodic``): equirectangular, cylindrical, mercator, miller,
  equal_area_cylindrical, zaxis. ``u = (pi - az) W / 2 pi`` (wrapping), so a pixel centre sits on
  azimuth 0 and on 180 degrees; ``v`` is affine in the projection's y(el) (in the height z for zaxis).
* one image of the whole circle, two-dimensional plane: conic (Albers equal-area, 3DTK's choice) and
  azimuthal (Lambert azimuthal equal-area, polar aspect: the zenith in the centre, forward up).
* limited field of view, ``tiles`` images side by side, each covering 360/N degrees of azimuth
  centred on its own meridian at elevation 0: rectilinear (gnomonic), pannini, stereographic.

Plane coordinates map to pixels with the pixel centres on the extremes of the domain: a tile
``W_t`` pixels wide spans ``x_min .. x_max`` with ``(W_t - 1) / (x_max - x_min)`` pixels per unit; the
image height likewise. The image size follows the projection's aspect ratio (3DTK's
``setImageRatio``; Houshiar et al. 2013, sec. III): ``(W_t - 1) / (H - 1) = x extent / y extent`` for
the plane families and ``W / (H - 1) = 2 pi c / y extent`` for the periodic family (``c`` = cos of the
standard parallel for the equal-area cylinder, else 1).

zaxis is not a map of directions: its y is the point's height ``z / r_ref`` (``r_ref`` the median
horizontal distance, so that at that distance it matches the cylindrical map). Its ``forward`` and
``inverse`` therefore need the range (``rng``); its meta keeps the height range.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi
FORMAT = "scanflow-panorama/1"
PIXEL_CONVENTION = (
    "pixel (row i, column j) has its centre at (u, v) = (j, i); u to the right = decreasing azimuth, "
    "v downwards = decreasing elevation"
)
DEFAULT_TILES = 3
MIN_SIZE = 8  # pixels per tile side: below this a panorama carries no features


def wrap(angle):
    """Angles wrapped to (-pi, pi]."""
    a = np.mod(np.asarray(angle, dtype=np.float64) + math.pi, TWO_PI) - math.pi
    return np.where(a == -math.pi, math.pi, a)


def spherical(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(azimuth, elevation, range) of (N, 3) scanner-frame points; radians and metres."""
    xyz = np.asarray(xyz, dtype=np.float64)
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    horizontal = np.hypot(x, y)
    return np.arctan2(y, x), np.arctan2(z, horizontal), np.sqrt(horizontal * horizontal + z * z)


class Projection:
    """A sized projection; build with :func:`make_projection` or :func:`projection_from_meta`.

    ``forward(az, el, rng=None) -> (u, v)`` and ``inverse(u, v, rng=None) -> (az, el)`` are
    vectorised; ``inverse`` gives NaN outside the projection's domain (image corners that no
    direction reaches). ``rng`` is needed by zaxis only.
    """

    name = ""
    periodic = False  # u linear in azimuth over the full circle
    tiled = False  # limited field of view: N tiles
    needs_range = False
    max_abs_elevation = math.pi / 2  # the projection's own limit; beyond it points are left out
    param_names: tuple[str, ...] = ()

    def __init__(self, elevation_range, tiles: int = 1, params: dict | None = None, extra: dict | None = None):
        lo, hi = (float(a) for a in elevation_range)
        lim = self.max_abs_elevation
        lo, hi = max(lo, -lim), min(hi, lim)
        if not hi > lo:
            raise ValueError(
                f"{self.name}: elevation range [{math.degrees(lo):.3f}, {math.degrees(hi):.3f}] deg is empty "
                f"(the projection shows at most +-{math.degrees(lim):.0f} deg)"
            )
        self.el_range = (lo, hi)
        self.tiles = int(tiles) if self.tiled else 1
        if self.tiles < 1:
            raise ValueError(f"{self.name}: tiles must be at least 1, got {tiles}")
        self.params = {k: float(v) for k, v in (params or {}).items() if k in self.param_names}
        self.extra = dict(extra or {})
        self._setup()
        self.bounds: tuple[float, float, float, float] | None = None
        self.width = self.height = 0

    # -- per projection --------------------------------------------------------------------------
    def _setup(self) -> None:
        """Derive constants from params and the elevation range (may refine self.params)."""

    def plane(self, lam, el, rng=None):
        """Plane (X, Y) of directions relative to the centre meridian, X growing with azimuth."""
        raise NotImplementedError

    def plane_inverse(self, X, Y, rng=None):
        """(lam, el) of plane points; NaN where no direction maps there."""
        raise NotImplementedError

    def special_lambdas(self) -> list[float]:
        """Meridians where an extreme of X or Y can lie inside the domain (for the plane bounds)."""
        return [0.0, math.pi / 2, -math.pi / 2]

    # -- geometry shared by all ------------------------------------------------------------------
    @property
    def tile_interval(self) -> float:
        return TWO_PI / self.tiles

    @property
    def tile_width(self) -> int:
        return self.width // self.tiles

    def _half_lambda(self) -> float:
        return self.tile_interval / 2 if self.tiled else math.pi

    def compute_bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the image plane, x = -X (mirrored: the view from inside)."""
        lo, hi = self.el_range
        if self.periodic:  # y(el) is monotonic
            y = self.y(np.array([lo, hi]))
            c = self.x_scale()
            return (-math.pi * c, math.pi * c, float(np.min(y)), float(np.max(y)))
        h = self._half_lambda()
        lam = np.linspace(-h, h, 2049)
        lam = np.concatenate([lam, [s for s in self.special_lambdas() if -h <= s <= h]])
        el = np.linspace(lo, hi, 513)
        el = np.concatenate([el, [0.0] if lo < 0 < hi else []])
        L, E = np.meshgrid(lam, el)
        X, Y = self.plane(L.ravel(), E.ravel())
        x = -X
        return (float(np.min(x)), float(np.max(x)), float(np.min(Y)), float(np.max(Y)))

    def x_scale(self) -> float:
        return 1.0

    def extents(self) -> tuple[float, float]:
        """(x extent of one tile or of the full circle, y extent) in plane units."""
        x0, x1, y0, y1 = self.bounds
        return x1 - x0, y1 - y0

    def aspect(self) -> float:
        """Plane width / height of one tile (or of the periodic image): the size rule's ratio."""
        ex, ey = self.extents()
        return ex / ey

    def choose_size(self, width=None, height=None, pixels_per_radian=None) -> tuple[int, int]:
        """The image size by the aspect-ratio rule (module docstring); ``width`` is the whole image."""
        ex, ey = self.extents()
        n = self.tiles

        def tile(pixels_per_unit):  # odd: the centre meridian (x = 0) on a pixel centre
            return 2 * round(pixels_per_unit * ex / 2) + 1

        if width is not None and height is not None:
            w, h = int(width) // n * n, int(height)
        elif height is not None:
            h = int(height)
            w = round((h - 1) * ex / ey) if self.periodic else n * tile((h - 1) / ey)
        elif width is not None:
            w = int(width) // n * n
            h = round(w * ey / ex) + 1 if self.periodic else round((w // n - 1) * ey / ex) + 1
        else:
            if not pixels_per_radian or pixels_per_radian <= 0:
                raise ValueError(f"{self.name}: give width, height or pixels_per_radian")
            h = round(pixels_per_radian * ey) + 1
            w = round(pixels_per_radian * ex) if self.periodic else n * tile(pixels_per_radian)
        if w // n < MIN_SIZE or h < MIN_SIZE:
            raise ValueError(f"{self.name}: image of {w} x {h} pixels ({n} tiles) is too small")
        return int(w), int(h)

    def sized(self, width: int, height: int, bounds=None) -> "Projection":
        self.bounds = tuple(float(b) for b in (bounds if bounds is not None else self.compute_bounds()))
        self.width, self.height = int(width), int(height)
        return self

    def _scales(self):
        x0, x1, y0, y1 = self.bounds
        sy = (self.height - 1) / (y1 - y0)
        sx = self.width / (TWO_PI) if self.periodic else (self.tile_width - 1) / (x1 - x0)
        return sx, sy

    def _tile_of(self, az):
        n = self.tiles
        k = np.floor(np.mod(math.pi - az, TWO_PI) / self.tile_interval).astype(np.int64)
        return np.clip(k, 0, n - 1)

    def tile_centre(self, k):
        """Azimuth of tile ``k``'s centre meridian (tile 0 starts at 180 degrees, the image's left)."""
        return wrap(math.pi - (np.asarray(k) + 0.5) * self.tile_interval) if self.tiled else np.zeros_like(k, float)

    def forward(self, az, el, rng=None):
        """Continuous pixel (u, v) of directions (az, el); ``rng`` for zaxis."""
        az = np.asarray(az, dtype=np.float64)
        el = np.asarray(el, dtype=np.float64)
        self._need_range(rng)
        sx, sy = self._scales()
        x0, x1, y0, y1 = self.bounds
        if self.periodic:
            Y = self.plane(np.zeros_like(el), el, rng)[1]
            u = np.mod((math.pi - az) * sx + 0.5, self.width) - 0.5
        else:
            k = self._tile_of(az) if self.tiled else np.zeros(az.shape, np.int64)
            lam = wrap(az - self.tile_centre(k)) if self.tiled else wrap(az)
            X, Y = self.plane(lam, el, rng)
            u = k * self.tile_width + (-X - x0) * sx
        v = (y1 - Y) * sy
        return u, v

    def inverse(self, u, v, rng=None):
        """(az, el) of continuous pixels; NaN outside the domain; ``rng`` (the range image) for zaxis."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        self._need_range(rng)
        sx, sy = self._scales()
        x0, x1, y0, y1 = self.bounds
        Y = y1 - v / sy
        lo, hi = self.el_range
        tol = 1e-9  # radians: the domain is closed, nothing more (a wider margin maps into the next tile)
        if self.periodic:
            az = wrap(math.pi - u / sx)
            el = self.plane_inverse(None, Y, rng)[1]
            pad = tol * (y1 - y0)
            ok = (Y >= y0 - pad) & (Y <= y1 + pad)
        else:
            if self.tiled:
                k = np.clip(np.floor((u + 0.5) / self.tile_width), 0, self.tiles - 1).astype(np.int64)
            else:
                k = np.zeros(u.shape, np.int64)
            x = x0 + (u - k * self.tile_width) / sx
            lam, el = self.plane_inverse(-x, Y, rng)
            ok = np.abs(lam) <= self._half_lambda() + tol
            az = wrap(lam + self.tile_centre(k)) if self.tiled else wrap(lam)
            ok &= (el >= lo - tol) & (el <= hi + tol)
        ok &= np.isfinite(az) & np.isfinite(el)
        return np.where(ok, az, np.nan), np.where(ok, el, np.nan)

    def _need_range(self, rng):
        if self.needs_range and rng is None:
            raise ValueError(f"{self.name} maps heights, not directions: give the range (rng)")

    def inside(self, az, el, rng=None):
        """Which directions (points) this panorama shows."""
        lo, hi = self.el_range
        return (el >= lo) & (el <= hi)

    def pixel_of(self, u, v):
        """(row, column) of continuous pixels (nearest centre; tiles never spill into their neighbours)."""
        row = np.clip(np.floor(v + 0.5), 0, self.height - 1).astype(np.int64)
        if self.periodic:
            col = np.mod(np.floor(u + 0.5), self.width).astype(np.int64)
        else:
            wt = self.tile_width
            k = np.clip(np.floor((u + 0.5) / wt), 0, self.tiles - 1)
            col = (np.clip(np.floor(u - k * wt + 0.5), 0, wt - 1) + k * wt).astype(np.int64)
        return row, col

    def pixel_offset(self, u, v, row, col):
        """(du, dv) from pixel centres (col, row) to continuous pixels (u, v); du wraps for full circles."""
        du = np.asarray(u) - col
        if self.periodic:
            du = np.mod(du + self.width / 2, self.width) - self.width / 2
        return du, np.asarray(v) - row

    def meta(self) -> dict:
        """Everything :func:`projection_from_meta` needs to rebuild the pixel <-> angle maps exactly."""
        return {
            "format": FORMAT,
            "projection": self.name,
            "params": dict(sorted(self.params.items())),
            "extra": dict(sorted(self.extra.items())),
            "elevation_range_rad": list(self.el_range),
            "elevation_range_deg": [math.degrees(a) for a in self.el_range],
            "tiles": self.tiles,
            "width": self.width,
            "height": self.height,
            "plane_bounds": list(self.bounds),
            "pixel_convention": PIXEL_CONVENTION,
        }


# -- full circle, azimuth linear -----------------------------------------------------------------


class _Periodic(Projection):
    periodic = True

    def y(self, el):
        raise NotImplementedError

    def y_inverse(self, Y):
        raise NotImplementedError

    def plane(self, lam, el, rng=None):
        return np.asarray(lam) * self.x_scale(), self.y(np.asarray(el))

    def plane_inverse(self, X, Y, rng=None):
        return (None if X is None else np.asarray(X) / self.x_scale()), self.y_inverse(np.asarray(Y))


class Equirectangular(_Periodic):
    name = "equirectangular"

    def y(self, el):
        return el

    def y_inverse(self, Y):
        return Y


class Cylindrical(_Periodic):
    """Central cylindrical (3DTK's CYLINDRICAL): y = tan(el)."""

    name = "cylindrical"
    max_abs_elevation = math.radians(80)

    def y(self, el):
        return np.tan(el)

    def y_inverse(self, Y):
        return np.arctan(Y)


class Mercator(_Periodic):
    name = "mercator"
    max_abs_elevation = math.radians(85)

    def y(self, el):
        return np.arcsinh(np.tan(el))  # = ln(tan(pi/4 + el/2))

    def y_inverse(self, Y):
        return np.arctan(np.sinh(Y))


class Miller(_Periodic):
    """Miller cylindrical: y = 5/4 ln tan(pi/4 + 2 el/5); finite at the poles."""

    name = "miller"

    def y(self, el):
        return 1.25 * np.arcsinh(np.tan(0.8 * el))

    def y_inverse(self, Y):
        return 1.25 * np.arctan(np.sinh(0.8 * Y))


class EqualAreaCylindrical(_Periodic):
    """Cylindrical equal-area: x = az cos(phi_s), y = sin(el) / cos(phi_s). phi_s 0 = Lambert, 45 deg = Gall-Peters."""

    name = "equal_area_cylindrical"
    param_names = ("standard_parallel",)

    def _setup(self):
        self.params.setdefault("standard_parallel", 0.0)
        if not abs(self.params["standard_parallel"]) < math.radians(89):
            raise ValueError(f"{self.name}: standard parallel must be within +-89 deg")

    def x_scale(self):
        return math.cos(self.params["standard_parallel"])

    def y(self, el):
        return np.sin(el) / self.x_scale()

    def y_inverse(self, Y):
        return np.arcsin(np.clip(Y * self.x_scale(), -1.0, 1.0))


class ZAxis(_Periodic):
    """3DTK's ZAXIS: x = azimuth, y = height; here y = z / r_ref (r_ref the median horizontal distance)."""

    name = "zaxis"
    needs_range = True

    def _setup(self):
        z0, z1 = self.extra["z_range_m"]
        r_ref = float(self.extra["r_ref_m"])
        if not (r_ref > 0 and z1 > z0):
            raise ValueError(f"{self.name}: needs a height range z0 < z1 and r_ref > 0, got {z0, z1, r_ref}")
        self.extra = {"z_range_m": [float(z0), float(z1)], "r_ref_m": r_ref}

    def plane(self, lam, el, rng=None):
        return np.asarray(lam), np.asarray(rng) * np.sin(el) / self.extra["r_ref_m"]

    def plane_inverse(self, X, Y, rng=None):
        z = np.asarray(Y) * self.extra["r_ref_m"]
        with np.errstate(invalid="ignore", divide="ignore"):
            s = z / np.asarray(rng)
        el = np.arcsin(np.where(np.abs(s) <= 1.0, s, np.nan))
        return X, el

    def compute_bounds(self):
        z0, z1 = self.extra["z_range_m"]
        r = self.extra["r_ref_m"]
        return (-math.pi, math.pi, z0 / r, z1 / r)

    def inside(self, az, el, rng=None):
        z = np.asarray(rng) * np.sin(el)
        z0, z1 = self.extra["z_range_m"]
        return super().inside(az, el) & (z >= z0) & (z <= z1)


# -- one image, two-dimensional plane ------------------------------------------------------------


class Conic(Projection):
    """Albers equal-area conic (3DTK's CONIC, MathWorld): standard parallels default to the elevation range.

    rho = sqrt(C - 2 n sin el) / n, theta = n az; X = rho sin theta, Y = rho0 - rho cos theta,
    n = (sin phi1 + sin phi2) / 2, C = cos^2 phi1 + 2 n sin phi1 = 1 + sin phi1 sin phi2,
    rho0 from the middle elevation. A nearly symmetric range (|n| < 0.05, the cone degenerating into
    a cylinder) moves the lower parallel until |n| = 0.05; the meta records the parallels used.
    """

    name = "conic"
    param_names = ("parallel1", "parallel2")
    MIN_N = 0.05

    def _setup(self):
        lo, hi = self.el_range
        p1 = self.params.get("parallel1", lo)
        p2 = self.params.get("parallel2", hi)
        s1, s2 = math.sin(p1), math.sin(p2)
        n = (s1 + s2) / 2
        if abs(n) < self.MIN_N:
            sign = 1.0 if n >= 0 else -1.0
            s1 = float(np.clip(2 * sign * self.MIN_N - s2, -1.0, 1.0))
            p1 = math.asin(s1)
            n = (s1 + s2) / 2
        if abs(n) < 1e-3:
            raise ValueError(f"{self.name}: standard parallels {p1}, {p2} give a degenerate cone")
        self.params = {"parallel1": p1, "parallel2": p2}
        self.n = n
        self.C = 1.0 + s1 * s2
        self.rho0 = math.sqrt(max(self.C - 2 * n * math.sin((lo + hi) / 2), 0.0)) / n

    def special_lambdas(self):
        q = math.pi / (2 * abs(self.n))
        return [0.0, q, -q, math.pi, -math.pi]

    def plane(self, lam, el, rng=None):
        rho = np.sqrt(np.maximum(self.C - 2 * self.n * np.sin(el), 0.0)) / self.n
        theta = self.n * np.asarray(lam)
        return rho * np.sin(theta), self.rho0 - rho * np.cos(theta)

    def plane_inverse(self, X, Y, rng=None):
        sign = 1.0 if self.n > 0 else -1.0
        X, Y = np.asarray(X), np.asarray(Y)
        dy = self.rho0 - Y
        rho = sign * np.hypot(X, dy)
        theta = np.arctan2(sign * X, sign * dy)
        s = (self.C - rho * rho * self.n * self.n) / (2 * self.n)
        el = np.arcsin(np.where(np.abs(s) <= 1.0, s, np.nan))
        return theta / self.n, el


class Azimuthal(Projection):
    """Lambert azimuthal equal-area, polar aspect: r = 2 sin((pi/2 - el) / 2), X = r sin az, Y = r cos az.

    The zenith is the image centre, forward (azimuth 0) points up, the scanner's left is on the left
    (a plan view); the horizon is the circle r = sqrt(2), the nadir (never scanned) the rim r = 2.
    """

    name = "azimuthal"

    def plane(self, lam, el, rng=None):
        r = 2.0 * np.sin((math.pi / 2 - np.asarray(el)) / 2)
        return r * np.sin(lam), r * np.cos(lam)

    def plane_inverse(self, X, Y, rng=None):
        r = np.hypot(X, Y)
        half = np.where(r <= 2.0, r / 2, np.nan)
        return np.arctan2(X, Y), math.pi / 2 - 2.0 * np.arcsin(half)

    def special_lambdas(self):
        return [0.0, math.pi / 2, -math.pi / 2, math.pi, -math.pi]


# -- limited field of view: tiles ----------------------------------------------------------------


class Rectilinear(Projection):
    """Gnomonic about (tile centre, el 0): X = tan(lam), Y = tan(el) / cos(lam)."""

    name = "rectilinear"
    tiled = True
    max_abs_elevation = math.radians(75)

    def _setup(self):
        if self.tiles < 3:
            raise ValueError(f"{self.name}: needs at least 3 tiles (a tile must be narrower than 180 deg)")

    def plane(self, lam, el, rng=None):
        c = np.cos(lam)
        return np.tan(lam), np.tan(el) / c

    def plane_inverse(self, X, Y, rng=None):
        lam = np.arctan(X)
        return lam, np.arctan(np.asarray(Y) * np.cos(lam))


class Pannini(Projection):
    """General Pannini (vertical compression 0, 3DTK's PANNINI).

    S = (d + 1) / (d + cos lam), X = S sin lam, Y = S tan el.
    """

    name = "pannini"
    tiled = True
    max_abs_elevation = math.radians(75)
    param_names = ("d",)

    def _setup(self):
        self.params.setdefault("d", 1.0)
        d = self.params["d"]
        if not 0.0 <= d <= 10.0:
            raise ValueError(f"{self.name}: d must be within 0 .. 10, got {d}")
        if self.tiles < 2 or (d < 1.0 and self.tiles < 3):
            raise ValueError(f"{self.name}: needs at least 2 tiles (3 for d < 1)")

    def _s(self, lam):
        d = self.params["d"]
        return (d + 1.0) / (d + np.cos(lam))

    def plane(self, lam, el, rng=None):
        s = self._s(lam)
        return s * np.sin(lam), s * np.tan(el)

    def plane_inverse(self, X, Y, rng=None):
        d = self.params["d"]
        t = np.asarray(X) / (d + 1.0)
        # t (d + cos lam) = sin lam  <=>  sqrt(1 + t^2) sin(lam - atan t) = t d
        lam = np.arctan(t) + np.arcsin(np.clip(t * d / np.sqrt(1.0 + t * t), -1.0, 1.0))
        return lam, np.arctan(np.asarray(Y) / self._s(lam))


class Stereographic(Projection):
    """Stereographic about (tile centre, el 0), R = 1.

    k = 2 / (1 + cos el cos lam), X = k cos el sin lam, Y = k sin el.
    """

    name = "stereographic"
    tiled = True

    def _setup(self):
        if self.tiles < 2:
            raise ValueError(f"{self.name}: needs at least 2 tiles")

    def plane(self, lam, el, rng=None):
        ce = np.cos(el)
        k = 2.0 / (1.0 + ce * np.cos(lam))
        return k * ce * np.sin(lam), k * np.sin(el)

    def plane_inverse(self, X, Y, rng=None):
        X, Y = np.asarray(X), np.asarray(Y)
        rho = np.hypot(X, Y)
        c = 2.0 * np.arctan(rho / 2.0)
        sc = np.sin(c)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(rho > 0, Y * sc / np.where(rho > 0, rho, 1.0), 0.0)
        return np.arctan2(X * sc, rho * np.cos(c)), np.arcsin(np.clip(s, -1.0, 1.0))


PROJECTIONS: dict[str, type[Projection]] = {
    cls.name: cls
    for cls in (
        Equirectangular,
        Cylindrical,
        Mercator,
        Miller,
        Rectilinear,
        Pannini,
        Stereographic,
        ZAxis,
        Conic,
        EqualAreaCylindrical,
        Azimuthal,
    )
}


def make_projection(
    name: str,
    elevation_range,
    *,
    width: int | None = None,
    height: int | None = None,
    pixels_per_radian: float | None = None,
    tiles: int = DEFAULT_TILES,
    params: dict | None = None,
    z_range=None,
    r_ref: float | None = None,
) -> Projection:
    """A sized projection: ``width``/``height`` as given, else by the aspect rule from the other or
    from ``pixels_per_radian`` (the scan's own angular step). ``params``: ``d`` (pannini),
    ``standard_parallel`` (equal_area_cylindrical), ``parallel1``/``parallel2`` (conic), radians;
    ``z_range`` (m) and ``r_ref`` (m) for zaxis. Raises KeyError / ValueError on bad arguments."""
    if name not in PROJECTIONS:
        raise KeyError(f"unknown projection {name!r}: expected one of {', '.join(PROJECTIONS)}")
    cls = PROJECTIONS[name]
    extra = {"z_range_m": list(z_range), "r_ref_m": r_ref} if cls.needs_range else None
    p = cls(elevation_range, tiles=tiles, params=params, extra=extra)
    p.bounds = p.compute_bounds()
    w, h = p.choose_size(width, height, pixels_per_radian)
    return p.sized(w, h, p.bounds)


def projection_from_meta(meta) -> Projection:
    """Rebuild a projection from :meth:`Projection.meta` (a dict, its JSON text or the npz ``meta`` array)."""
    if isinstance(meta, np.ndarray):
        meta = str(meta.item() if meta.shape == () else meta[0])
    if isinstance(meta, (str, bytes)):
        meta = json.loads(meta)
    if meta.get("format") != FORMAT or meta.get("projection") not in PROJECTIONS:
        raise ValueError(f"not a {FORMAT} meta: {str(meta)[:120]}")
    cls = PROJECTIONS[meta["projection"]]
    p = cls(meta["elevation_range_rad"], tiles=meta["tiles"], params=meta["params"], extra=meta.get("extra"))
    return p.sized(meta["width"], meta["height"], meta["plane_bounds"])


# The step a panorama gets when the config gives none: the scan's own, but no finer than 0.1 deg (3600
# pixels around, 3DTK's default panorama width). A 10 M-point scan at 0.06 deg would give 10 M-pixel
# panoramas: 3x the pixels to write, 50 k SIFT features whose matching grows with the square, for a
# coarse pose that ICP refines anyway (issue #19; docs/scale.md). resolution_deg in the config overrides.
FINEST_DEFAULT_STEP_DEG = 0.1

# -- scans -> panoramas --------------------------------------------------------------------------


def angular_step(xyz, row=None, column=None, angles=None) -> tuple[float, str]:
    """The scan's angular step (radians) and how it was found.

    With a scanner grid: the median azimuth step between neighbouring columns and elevation step
    between neighbouring rows, combined as their geometric mean. Without: the median angle to the
    nearest neighbouring direction (every k-th point against all, k for about 20000 queries).
    """
    az, el, rng = angles if angles is not None else spherical(xyz)
    steps = []
    if row is not None and column is not None and len(az) > 1:
        row = np.asarray(row, np.int64)
        column = np.asarray(column, np.int64)
        for major, minor, angle in ((row, column, az), (column, row, el)):
            # One stable sort of a combined key, not a lexsort: a scanner's points come in grid order,
            # which the stable sort finds already ordered (10 M points: 0.04 s instead of 0.5 s).
            order = np.argsort(major * (int(minor.max()) + 1) + minor, kind="stable")
            a, mj, mn = angle[order], major[order], minor[order]
            nb = (mj[1:] == mj[:-1]) & (mn[1:] == mn[:-1] + 1)
            d = np.abs(wrap(a[1:] - a[:-1]))[nb]
            d = d[d > 0]
            if d.size:
                steps.append(float(np.median(d)))
    if len(steps) == 2:
        return math.sqrt(steps[0] * steps[1]), "grid"
    from scipy.spatial import cKDTree

    ok = rng > 0
    x, y, z = np.cos(el[ok]) * np.cos(az[ok]), np.cos(el[ok]) * np.sin(az[ok]), np.sin(el[ok])
    unit = np.column_stack([x, y, z])
    unit = np.unique(np.round(unit, 12), axis=0)
    if len(unit) < 2:
        raise ValueError("fewer than two distinct directions: no angular step")
    tree = cKDTree(unit)
    queries = unit[:: max(1, len(unit) // 20000)]
    dist, _ = tree.query(queries, k=2)
    chord = float(np.median(dist[:, 1]))
    return 2.0 * math.asin(min(chord / 2, 1.0)), "nearest neighbours"


def scan_domain(angles, row=None, column=None, elevation_range=None, step=None, finest_step=None) -> dict:
    """What sizes a scan's panoramas: the elevation range (the data's min/max unless given), the
    angular step (the scan's own unless given, and then no finer than ``finest_step`` radians when
    that is set), and for zaxis the height range and r_ref."""
    az, el, rng = angles
    valid = rng > 0
    if not valid.any():
        raise ValueError("no point away from the scanner's origin")
    if elevation_range is None:
        lo, hi = float(el[valid].min()), float(el[valid].max())
        source = "data"
    else:
        lo, hi = (float(a) for a in elevation_range)
        source = "config"
    if not hi > lo:
        raise ValueError(f"elevation range [{math.degrees(lo)}, {math.degrees(hi)}] deg is empty")
    if step is None:
        step, step_source = angular_step(None, row, column, angles)
        if finest_step is not None and step < finest_step:
            step_source = f"{step_source}: {math.degrees(step):.4f} deg, coarsened to {math.degrees(finest_step):g}"
            step = float(finest_step)
    else:
        step, step_source = float(step), "config"
    inside = valid & (el >= lo) & (el <= hi)
    if not inside.any():
        raise ValueError("no point inside the elevation range")
    z = rng[inside] * np.sin(el[inside])
    z0, z1 = float(z.min()), float(z.max())
    if z1 - z0 < 1e-6:
        z0, z1 = z0 - 0.5e-3, z1 + 0.5e-3
    r_ref = float(np.median(rng[inside] * np.cos(el[inside])))
    return {
        "elevation_range": (lo, hi),
        "elevation_source": source,
        "step": step,
        "step_source": step_source,
        "z_range": (z0, z1),
        "r_ref": max(r_ref, 1e-6),
    }


@dataclass
class Panorama:
    """Per pixel the nearest point's reflectance (raw source value, 0 where empty), range (m, 0 where
    empty) and index into the scan's points (-1 where empty); plus counts."""

    projection: Projection
    reflectance: np.ndarray  # (H, W) float32
    range_m: np.ndarray  # (H, W) float32
    index: np.ndarray  # (H, W) int32
    points_in: int  # points inside the projection's domain
    points_outside: int  # valid points the projection cannot show

    @property
    def filled(self) -> np.ndarray:
        return self.index >= 0


def build_panorama(proj: Projection, xyz, reflectance=None, angles=None) -> Panorama:
    """Bin the points into ``proj``'s pixels; where several fall in one pixel the nearest wins.

    ``angles`` (az, el, rng) may be passed to reuse :func:`spherical` over several projections.
    Points at the scanner's origin have no direction and are left out.
    """
    az, el, rng = angles if angles is not None else spherical(xyz)
    valid = rng > 0
    ok = valid & proj.inside(az, el, rng)
    ids = np.flatnonzero(ok)
    u, v = proj.forward(az[ids], el[ids], rng[ids])
    row, col = proj.pixel_of(u, v)
    pix = row * proj.width + col
    size = proj.width * proj.height
    # The nearest point per pixel, ties to the first in scan order, as a sort by (pixel, range) would
    # pick; two scatter-minimums instead of the sort: 0.65 s instead of 5 s at 10 M points.
    r = rng[ids]
    nearest = np.full(size, np.inf)
    np.minimum.at(nearest, pix, r)
    tied = np.flatnonzero(r == nearest[pix])
    first = np.full(size, len(ids), dtype=np.int64)
    np.minimum.at(first, pix[tied], tied)
    where = np.flatnonzero(first < len(ids))
    winners = ids[first[where]]
    index = np.full(size, -1, dtype=np.int32)
    index[where] = winners
    rng_img = np.zeros(size, dtype=np.float32)
    rng_img[where] = rng[winners]
    refl = np.zeros(size, dtype=np.float32)
    if reflectance is not None:
        refl[where] = np.asarray(reflectance, dtype=np.float32)[winners]
    shape = (proj.height, proj.width)
    return Panorama(
        projection=proj,
        reflectance=refl.reshape(shape),
        range_m=rng_img.reshape(shape),
        index=index.reshape(shape),
        points_in=int(len(ids)),
        points_outside=int(valid.sum() - len(ids)),
    )


def pixel_angles(proj: Projection, range_m: np.ndarray | None = None):
    """(az, el) of every pixel centre, (H, W) each, NaN outside the domain (zaxis: from ``range_m``)."""
    v, u = np.mgrid[0 : proj.height, 0 : proj.width].astype(np.float64)
    rng = None
    if proj.needs_range:
        if range_m is None:
            raise ValueError("zaxis pixel angles need the range image")
        rng = np.where(range_m > 0, range_m, np.nan)
    return proj.inverse(u, v, rng)


def load_panorama(path) -> tuple[dict, Projection]:
    """The arrays of a stage's ``P.npz`` and its rebuilt projection."""
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    return arrays, projection_from_meta(arrays["meta"])
