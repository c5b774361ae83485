"""The simulated site as one triangle mesh with procedural reflectance and colour, and ray casting on it.

``build_scene(spec, seed)`` turns the site config's ``simulation.scene`` block into a :class:`Scene`:
rooms (axis-aligned interiors with walls outside them, floor slabs, flat or vaulted ceilings), doors,
windows and niches cut into the walls, pilasters, columns, furniture (tripods, chandeliers, cabinets,
statues) and reflective markers. ``Scene.cast`` intersects rays with open3d's Embree
``RaycastingScene`` (CPU); ``Scene.surface`` evaluates the material at the hit points;
``Scene.with_objects`` adds calibration objects (a chessboard on a tripod).

Conventions the other modules rely on:
- metres, site frame z up; heights of doors (``height_m``) and windows (``z: [lo, hi]``) are above the
  floor of the room whose wall they cut;
- ``cast`` returns float64; Embree intersects in float32, the range is then recomputed in float64 on
  the hit triangle's plane (exact on walls, floors, boards; curved surfaces are facets);
- ``Scene.material[prim]`` indexes ``Scene.materials`` (= ``MATERIALS``, a fixed order);
  ``Scene.owner[prim]`` is the room (index into ``Scene.rooms``) a face looks into, or an object;
- ``surface`` is a pure function of (point, the triangle's material, owner and normal axis, seed):
  coincident faces of two rooms' walls carry the same material and owner, so they never flicker;
- reflectance: markers 0.99, everything else <= 0.85; chessboard black 0.05 / white 0.85;
- a later epoch's scene (simulator/changes.py: ``apply_changes``) carries a hook that corrects every
  cast's hits on its changed walls in float64 (``Scene._changes``); without changes nothing is corrected.

Every random choice comes from the seed (``numpy.random.default_rng`` for layout, a 32-bit integer
hash for textures), so the same spec and seed give the same scene and values in every process.
"""

from __future__ import annotations

import math
import numbers
import zlib
from types import SimpleNamespace

import numpy as np

from simulator import kernels

# Material indices are positions in this tuple (Scene.materials); other modules may rely on the names.
# fmt: off
MATERIALS = (
    "mosaic", "plain", "gravel",    # floors
    "fresco", "plaster", "stone",   # walls; stone also jambs, slab edges and faces that look into no room
    "ceiling", "column", "wood", "metal", "marble",
    "marker", "chessboard", "board",
    "mortar",                       # bare mortar where plaster was lost (simulator/changes.py)
)
# fmt: on
MAT = {name: i for i, name in enumerate(MATERIALS)}

FLOOR_THICKNESS_M = 0.2
CEILING_THICKNESS_M = 0.2
PILASTER_WIDTH_M, PILASTER_DEPTH_M, PILASTER_STEP_M = 0.4, 0.12, 2.5
NICHE_WIDTH_M, NICHE_HEIGHT_M, NICHE_DEPTH_M, NICHE_SILL_M = 0.8, 1.4, 0.25, 0.8
COLUMN_RADIUS_M, OUTDOOR_COLUMN_HEIGHT_M = 0.2, 3.0
MARKER_OFFSET_M = 0.002  # markers stand 2 mm proud of the wall (no coplanar faces)
VAULT_SEGMENTS = 32  # the brief asks for >= 16; 32 keeps the chord sag below 1% of the rise
CYLINDER_SEGMENTS = 32  # radius 0.2 m -> facets within 1 mm of the circle
MAX_REFLECTANCE = 0.85  # everything but markers stays below this
MARKER_REFLECTANCE = 0.99
ROBOT_HEIGHT_M = 1.0  # wall pieces starting below this are obstacles for is_free
# Embree threads per ray cast, 0 = all cores. The simulator's worker processes set 1 (set_ray_threads):
# two workers each spreading every cast over both cores kept 4 threads on 2 cores, and the idle TBB
# threads spin, which cost more CPU than the casts themselves. Each ray's hit is the same either way.
RAY_THREADS = 0
# Scene.cast_grid: an interpolated pixel needs its (2 + 2 GRID_RING)^2 nearest samples on one surface, and
# its ray more than GRID_EDGE_MARGIN_M inside a triangle's edges (Embree's float32 edge decisions err by
# ~1e-5 m at 100 m). GRID_CONTEXT: rows a block of an image needs around the rows it keeps.
GRID_RING = 1
GRID_EDGE_MARGIN_M = 1e-4
GRID_CONTEXT = 2 * GRID_RING + 1

_ROOM_KEYS = (
    "id",
    "x",
    "y",
    "floor_z",
    "height_m",
    "ceiling",
    "floor",
    "walls",
    "outdoor",
    "wall_thickness_m",
    "pilasters",
    "niches",
    "margin_m",
    "columns",
)


# ---------------------------------------------------------------------------------------------------
# validation
def _fail(path: str, what: str):
    raise ValueError(f"{path}: {what}")


def _is_num(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _mapping(d, path: str, allowed, required=()) -> dict:
    if not isinstance(d, dict):
        _fail(path, "expected a mapping")
    for k in d:
        if k not in allowed:
            _fail(f"{path}.{k}", f"unknown key; expected one of: {', '.join(sorted(allowed))}")
    for k in required:
        if k not in d:
            _fail(f"{path}.{k}", "required key missing")
    return d


def _num(v, path: str, *, positive=False, nonneg=False) -> float:
    if not _is_num(v):
        _fail(path, "expected a number")
    if positive and v <= 0:
        _fail(path, "expected a number > 0")
    if nonneg and v < 0:
        _fail(path, "expected a number >= 0")
    return float(v)


def _vec(v, n, path: str, what: str) -> list[float]:
    if (
        not isinstance(v, (list, tuple))
        or len(v) not in ((n,) if isinstance(n, int) else n)
        or not all(_is_num(e) for e in v)
    ):
        _fail(path, f"expected {what}")
    return [float(e) for e in v]


def _range(v, path: str) -> tuple[float, float]:
    lo, hi = _vec(v, 2, path, "[min, max]")
    if not lo < hi:
        _fail(path, "expected [min, max] with min < max")
    return lo, hi


def _enum(v, path: str, options) -> str:
    if v not in options:
        _fail(path, f"expected one of: {', '.join(options)}")
    return v


def _bool(v, path: str) -> bool:
    if not isinstance(v, bool):
        _fail(path, "expected true or false")
    return v


def _int(v, path: str, minimum=None) -> int:
    if not isinstance(v, numbers.Integral) or isinstance(v, bool):
        _fail(path, "expected an integer")
    if minimum is not None and v < minimum:
        _fail(path, f"expected an integer >= {minimum}")
    return int(v)


def _list(v, path: str) -> list:
    if v is None:
        return []
    if not isinstance(v, (list, tuple)):
        _fail(path, "expected a list")
    return list(v)


def _pose(v, path: str) -> np.ndarray:
    T = np.asarray(v, dtype=float) if isinstance(v, (list, tuple, np.ndarray)) else None
    if T is None or T.shape != (4, 4) or not np.all(np.isfinite(T)):
        _fail(path, "expected a 4x4 matrix (list of 4 rows)")
    R = T[:3, :3]
    if (
        not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9)
        or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
        or np.linalg.det(R) < 0
    ):
        _fail(path, "expected a rigid transform (rotation with det +1, last row 0 0 0 1)")
    return T


# ---------------------------------------------------------------------------------------------------
# integer hashing and value noise (vectorised, uint32 wrap-around arithmetic)
_U = np.uint32
_P1, _P2 = _U(0x9E3779B1), _U(0x85EBCA77)


def _mix_int(x: int) -> int:
    """lowbias32 on a Python int (for salts)."""
    x &= 0xFFFFFFFF
    x ^= x >> 16
    x = (x * 0x7FEB352D) & 0xFFFFFFFF
    x ^= x >> 15
    x = (x * 0x846CA68B) & 0xFFFFFFFF
    return x ^ (x >> 16)


def _salt(seed: int, *tags) -> int:
    """A 32-bit salt from the seed and a few tags (ints or strings)."""
    h = _mix_int(seed & 0xFFFFFFFF) ^ _mix_int((seed >> 32) + 0x632BE5AB)
    for tag in tags:
        t = zlib.crc32(tag.encode()) if isinstance(tag, str) else int(tag)
        h = _mix_int(h ^ _mix_int(t + 0x68E31DA4))
    return h


def _mix(h: np.ndarray) -> np.ndarray:
    """lowbias32 (C. Wellons): full avalanche with two multiplies, in place."""
    h ^= h >> _U(16)
    h *= _U(0x7FEB352D)
    h ^= h >> _U(15)
    h *= _U(0x846CA68B)
    h ^= h >> _U(16)
    return h


def _hash(ix, iy, salt: int) -> np.ndarray:
    """uint32 hash of integer lattice coordinates (int64 arrays; negatives wrap)."""
    h = np.asarray(ix).astype(np.uint32) * _P1
    h ^= _U(salt)
    _mix(h)
    h ^= np.asarray(iy).astype(np.uint32) * _P2
    return _mix(h)


def _unit(h: np.ndarray) -> np.ndarray:
    """uint32 -> float32 in [0, 1)."""
    return (h >> _U(8)).astype(np.float32) * np.float32(2.0**-24)


def _corner(hx, ry):
    h = hx ^ ry
    h *= _U(0x2C1B3C6D)
    h ^= h >> _U(15)
    h *= _U(0x297A2D39)
    return h.astype(np.float32) * np.float32(2.0**-32)


def _rand2(ix, iy, salt):
    return _unit(_hash(ix, iy, salt))


# Lattice tables. A photo's 1.7 M points fall on far fewer lattice cells (a fresco panel, a stone course, a
# noise cell): an elementwise function of integer coordinates is then evaluated once per cell of the box the
# coordinates span and gathered, which gives the same bits as evaluating it at every point.
LATTICE_SHARE = 0.25  # tabulate when the box has at most this many cells per point
LATTICE_MIN_POINTS = 4096  # below this, evaluating directly is as fast


def _lattice(a, b, extra: int = 0):
    """Where the integer pairs (a, b) lie in the dense box of their values (grown by ``extra`` cells on the
    high side of each axis): (flat index, the box's a values, its b values), both int64 ranges; None when
    the box is not small compared to the number of points (then evaluate directly). ``b`` may be a scalar."""
    a = np.asarray(a)
    n = a.size
    if n < LATTICE_MIN_POINTS:
        return None
    a0, a1 = int(a.min()), int(a.max()) + extra
    b0, b1 = (int(b), int(b)) if np.ndim(b) == 0 else (int(b.min()), int(b.max()) + extra)
    na, nb = a1 - a0 + 1, b1 - b0 + 1
    if na * nb > LATTICE_SHARE * n:
        return None
    index = a - a0 if nb == 1 else (a - a0) * nb + (b - b0)
    return index, np.arange(a0, a1 + 1, dtype=np.int64), np.arange(b0, b1 + 1, dtype=np.int64)


def _on_lattice(f, a, b):
    """``f(a, b)`` for an elementwise function ``f`` of integer arrays (b may be a scalar), through a table
    over the box of their values when that is cheaper."""
    lat = _lattice(a, b)
    if lat is None:
        return f(a, b)
    index, ra, rb = lat
    ga, gb = np.meshgrid(ra, rb, indexing="ij")
    return f(ga.ravel(), gb.ravel()).take(index)


def _dot3(a, b) -> np.ndarray:
    """Row-wise dot products of (n, 3) arrays, summed as (a0 b0 + a2 b2) + a1 b1 like the compiled loops
    (np.einsum sums in that order or in index order, depending on the operands' memory strides)."""
    out = a[:, 0] * b[:, 0]
    out += a[:, 2] * b[:, 2]
    out += a[:, 1] * b[:, 1]
    return out


def _c_writable(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous writable array (a copy only when it is not one): the compiled loops are
    compiled for that one layout, before the simulator forks."""
    return a if a.flags.c_contiguous and a.flags.writeable else np.array(a, order="C")


def _vnoise_params(scale: float, salt: int):
    """Rotation (c, s) over the lattice spacing and shift (ox, oy) of one octave: per salt, so that octaves
    do not share lattice lines (which would show up as axis-aligned structure)."""
    a = (salt & 0xFFFF) / 65536.0 * 2 * math.pi
    return math.cos(a) / scale, math.sin(a) / scale, ((salt >> 16) & 0xFF) / 256.0, ((salt >> 24) & 0xFF) / 256.0


def _vnoise(x, y, scale: float, salt: int) -> np.ndarray:
    """2D value noise in [0, 1] with lattice spacing ``scale`` metres (compiled loop, kernels.vnoise_add)."""
    out = np.zeros(np.shape(x), np.float32)
    _vnoise_add(x, y, scale, salt, np.float32(1.0), out)
    return out


def _vnoise_add(x, y, scale: float, salt: int, weight, out) -> None:
    """out += weight * _vnoise(x, y, scale, salt); x and y float32 or float64 arrays of out's shape."""
    x, y = np.asarray(x), np.asarray(y)
    if x.dtype != y.dtype or x.dtype not in (np.float32, np.float64) or x.shape != out.shape:
        out += weight * _vnoise_numpy(x, y, scale, salt)  # (the compiled loop wants one float type)
        return
    c, s, ox, oy = (x.dtype.type(v) for v in _vnoise_params(scale, salt))  # numpy's weak scalars: x's type
    flat = out.reshape(-1)
    kernels.vnoise_add(np.ascontiguousarray(x).reshape(-1), np.ascontiguousarray(y).reshape(-1), c, s, ox, oy, salt, np.float32(weight), flat)
    if not np.shares_memory(flat, out):
        out[...] = flat.reshape(out.shape)


def compile_texture_loops(part: int | None = None) -> None:
    """Compile (or load from numba's cache) every loop of kernels the simulator calls, for the types it calls
    them with, now rather than in each worker process on first use. ``part`` 0 or 1: one of two halves
    of about equal compile time (8 s each on a fresh machine), for compiling both at once
    (simulate.compile_in_background)."""
    halves = (_COMPILE_FIRST, _COMPILE_SECOND)
    for warm_up in halves[part] if part is not None else halves[0] + halves[1]:
        warm_up()


def _warm_value_noise(dtype):
    _vnoise(np.zeros(1, dtype), np.zeros(1, dtype), 1.0, 0)  # walls float32, the mosaic's tessera centres float64


def _warm_fresco():
    one = np.zeros(1, np.float32)
    _fresco_paint(SimpleNamespace(_own_height=np.full(1, 3.0, np.float32)), one, one, np.full(1, 8, np.int64), 0)


def _warm_mosaic():
    _mat_mosaic(SimpleNamespace(seed=0, _params=[]), np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), np.zeros(1, np.int32))


def _warm_grid():
    f64, i64, v3 = np.zeros(1), np.zeros(1, np.int64), np.zeros((1, 3))
    kernels.grid_from_samples(
        1, 1, 0, 1, GRID_RING, np.zeros(3), v3, f64, i64, v3, i64, v3, f64, np.zeros((1, 3, 3)), v3, GRID_EDGE_MARGIN_M,
        f64.copy(), i64.copy(), v3.copy(), i64.copy(),
    )  # fmt: skip


def _warm_rows_and_hits():
    rows32, rows8, index = np.zeros((1, 3), np.float32), np.zeros((1, 3), np.uint8), np.zeros(1, np.int64)
    kernels.points_along(np.zeros(3), np.zeros((1, 3)), np.zeros(1), rows32)
    kernels.group_by_material(index, np.zeros(1, np.int8), np.zeros(1, np.int64), index.copy())
    kernels.gather_rows(rows32, index, rows32.copy())
    kernels.scatter_rows(rows8, index, rows8.copy())
    _plane_coords(rows32, rows32)
    # Embree's hits as open3d returns them (float32 ranges, uint32 triangles), one origin for all rays
    f64, v3 = np.zeros(1), np.zeros((1, 3))
    kernels.refine_hits(np.zeros(1, np.float32), np.zeros(1, np.uint32), v3, v3, v3, f64, f64.copy(), np.zeros(1, np.int64), v3.copy())
    kernels.add_noise_to_uint8(np.zeros(1, np.float32), np.frombuffer(bytes(2), "<u2"), np.zeros(1, np.float32), np.zeros(1, np.uint8))  # read-only draws, as render passes them


_COMPILE_FIRST = (_warm_fresco, lambda: _warm_value_noise(np.float64), _warm_grid)
_COMPILE_SECOND = (lambda: _warm_value_noise(np.float32), _warm_mosaic, _warm_rows_and_hits)


def _vnoise_numpy(x, y, scale: float, salt: int) -> np.ndarray:
    """The numpy reference of _vnoise (same bits): whole-array operations and lattice tables."""
    c, s, ox, oy = _vnoise_params(scale, salt)
    gx = c * x - s * y + ox
    gy = s * x + c * y + oy
    fx = np.floor(gx)
    fy = np.floor(gy)
    ix = fx.astype(np.int64)
    iy = fy.astype(np.int64)
    fx = (gx - fx).astype(np.float32)
    fy = (gy - fy).astype(np.float32)
    v00, v10, v01, v11 = _lattice_corners(ix, iy, salt)
    sx = fx * fx * (3 - 2 * fx)
    sy = fy * fy * (3 - 2 * fy)
    a0 = v00 + sx * (v10 - v00)
    a1 = v01 + sx * (v11 - v01)
    return a0 + sy * (a1 - a0)


def _lattice_corners(ix, iy, salt: int):
    """The values at the corners (ix, iy), (ix+1, iy), (ix, iy+1), (ix+1, iy+1) of each point's noise cell."""
    lat = _lattice(ix, iy, extra=1)
    if lat is not None:  # once per lattice node of the box the cells span, then gathered
        index, cols, rows = lat
        ny = len(rows)
        table = _corner(_mix((cols.astype(np.uint32) * _P1) ^ _U(salt))[:, None], (rows.astype(np.uint32) * _P2)[None, :])
        table = table.ravel()
        return table.take(index), table.take(index + ny), table.take(index + 1), table.take(index + (ny + 1))
    # the column part of the hash once per corner column, then mixed with the row
    base = ix.astype(np.uint32) * _P1
    hx0 = _mix(base ^ _U(salt))
    hx1 = _mix((base + _P1) ^ _U(salt))
    ry0 = iy.astype(np.uint32) * _P2
    ry1 = ry0 + _P2
    # the column hashes are fully mixed; one multiply-xorshift suffices to fold in the row
    return _corner(hx0, ry0), _corner(hx1, ry0), _corner(hx0, ry1), _corner(hx1, ry1)


def _fbm(x, y, scales, weights, salt: int, contrast: float = 1.0) -> np.ndarray:
    """Weighted sum of value-noise octaves, stretched by ``contrast`` about 0.5 and clipped to [0, 1]."""
    total = np.zeros(np.shape(x), np.float32)
    for k, (sc, w) in enumerate(zip(scales, weights)):
        _vnoise_add(x, y, sc, _mix_int(salt + 0x1000193 * (k + 1)), np.float32(w), total)
    total *= np.float32(1.0 / sum(weights))
    if contrast != 1.0:
        total = np.clip(np.float32(0.5) + np.float32(contrast) * (total - np.float32(0.5)), 0, 1)
    return total


def _uv(p, n):
    """Plane coordinates on a face: drop the dominant axis of its normal (walls: along, z)."""
    u, v, ax, _ = _plane_coords(p, n)
    return u, v, ax


def _plane_coords(p, n):
    """_uv and the side of the face (its normal's dominant component > 0), in one compiled pass
    (kernels.plane_coords, the results of _uv_numpy and the side it implies)."""
    p, n = np.ascontiguousarray(p), np.ascontiguousarray(n)
    u, v = np.empty(len(p), p.dtype), np.empty(len(p), p.dtype)
    ax, side = np.empty(len(p), np.int64), np.empty(len(p), np.bool_)
    kernels.plane_coords(p, n, u, v, ax, side)
    return u, v, ax, side


def _uv_numpy(p, n):
    """The numpy reference of _uv (finite normals: argmax takes the first of equal components)."""
    ax = np.argmax(np.abs(n), axis=1)
    u = np.where(ax == 0, p[:, 1], p[:, 0])
    v = np.where(ax == 2, p[:, 1], p[:, 2])
    return u, v, ax


# ---------------------------------------------------------------------------------------------------
# mesh primitives
def _box_template():
    """8 corners (bit 0: x, bit 1: y, bit 2: z) and 12 outward triangles, faces -x +x -y +y -z +z."""
    corners = np.array([[k & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], float)
    tris = []
    for axis in range(3):
        for side in range(2):
            ids = [k for k in range(8) if corners[k, axis] == side]  # bits ordered 00 10 01 11
            a, b, c, d = ids
            for tri in ((a, b, d), (a, d, c)):
                v0, v1, v2 = corners[list(tri)]
                nrm = np.cross(v1 - v0, v2 - v0)
                if nrm[axis] * (2 * side - 1) < 0:
                    tri = (tri[0], tri[2], tri[1])
                tris.append(tri)
    return corners, np.array(tris, np.int64)


_BOX_CORNERS, _BOX_TRIS = _box_template()


def _frame(axis):
    """Two unit vectors orthogonal to ``axis`` (unit)."""
    e = np.eye(3)[np.argmin(np.abs(axis))]
    u = np.cross(axis, e)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def _cylinder(p0, p1, r, n=CYLINDER_SEGMENTS):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    axis /= np.linalg.norm(axis)
    u, w = _frame(axis)
    th = np.arange(n) * (2 * np.pi / n)
    ring = r * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * w)
    v = np.vstack([p0 + ring, p1 + ring, p0, p1])
    k = np.arange(n)
    k1 = (k + 1) % n
    side = np.concatenate([np.stack([k, k1, n + k1], 1), np.stack([k, n + k1, n + k], 1)])
    caps = np.concatenate(
        [np.stack([np.full(n, 2 * n), k1, k], 1), np.stack([np.full(n, 2 * n + 1), n + k, n + k1], 1)]
    )
    return v, np.concatenate([side, caps])


def _torus(c, R, r, nu=32, nv=8):
    c = np.asarray(c, float)
    a = np.arange(nu) * (2 * np.pi / nu)
    b = np.arange(nv) * (2 * np.pi / nv)
    A, B = np.meshgrid(a, b, indexing="ij")
    rad = R + r * np.cos(B)
    v = np.stack([rad * np.cos(A), rad * np.sin(A), r * np.sin(B)], -1).reshape(-1, 3) + c
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    i1, j1 = (i + 1) % nu, (j + 1) % nv
    q00, q10, q01, q11 = i * nv + j, i1 * nv + j, i * nv + j1, i1 * nv + j1
    f = np.concatenate([np.stack([q00, q10, q11], -1).reshape(-1, 3), np.stack([q00, q11, q01], -1).reshape(-1, 3)])
    return v, f


def _disc(c, normal, r, n=CYLINDER_SEGMENTS):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    u, w = _frame(normal)
    th = np.arange(n) * (2 * np.pi / n)
    v = np.vstack([np.asarray(c, float)[None], c + r * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * w)])
    k = np.arange(n)
    return v, np.stack([np.zeros(n, np.int64), 1 + k, 1 + (k + 1) % n], 1)


def _transform(T, v):
    return v @ T[:3, :3].T + T[:3, 3]


class _Mesh:
    """Accumulates triangles with a material and an owner (index into Scene._params, -1 none) each."""

    def __init__(self):
        self.v, self.f, self.mat, self.own = [], [], [], []
        self.nv = 0
        self._box_keys = set()

    def add(self, v, f, mat, own=-1):
        v = np.asarray(v, float)
        f = np.asarray(f, np.int64)
        self.v.append(v)
        self.f.append(f + self.nv)
        self.mat.append(np.broadcast_to(np.asarray(mat, np.int32), (len(f),)))
        self.own.append(np.broadcast_to(np.asarray(own, np.int32), (len(f),)))
        self.nv += len(v)

    def boxes(self, lo, hi, mats, owns, dedup=True):
        """Axis-aligned boxes (M,3)-(M,3) with per-face materials/owners (M,6); exact duplicates
        (two rooms sharing a wall) are dropped: their faces would get the same values anyway."""
        lo, hi = np.atleast_2d(np.asarray(lo, float)), np.atleast_2d(np.asarray(hi, float))
        mats = np.broadcast_to(np.asarray(mats, np.int32), (len(lo), 6))
        owns = np.broadcast_to(np.asarray(owns, np.int32), (len(lo), 6))
        keep = np.ones(len(lo), bool)
        for i in range(len(lo)):
            if np.any(hi[i] - lo[i] <= 1e-9):
                keep[i] = False
                continue
            if dedup:
                key = tuple(np.round(np.concatenate([lo[i], hi[i]]), 6))
                keep[i] = key not in self._box_keys
                self._box_keys.add(key)
        lo, hi, mats, owns = lo[keep], hi[keep], mats[keep], owns[keep]
        if not len(lo):
            return
        v = lo[:, None, :] + _BOX_CORNERS[None] * (hi - lo)[:, None, :]
        f = _BOX_TRIS[None] + 8 * np.arange(len(lo))[:, None, None]
        self.add(
            v.reshape(-1, 3), f.reshape(-1, 3), np.repeat(mats, 2, axis=1).ravel(), np.repeat(owns, 2, axis=1).ravel()
        )

    def oriented_box(self, T, lo, hi, mats, own):
        """A box given in a local frame, placed by the 4x4 ``T``."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        v = _transform(T, lo + _BOX_CORNERS * (hi - lo))
        self.add(v, _BOX_TRIS, np.repeat(np.broadcast_to(np.asarray(mats, np.int32), (6,)), 2), own)

    def arrays(self):
        if not self.f:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int32), np.zeros(0, np.int32)
        return np.vstack(self.v), np.vstack(self.f), np.concatenate(self.mat), np.concatenate(self.own)


# ---------------------------------------------------------------------------------------------------
class Hits:
    """Result of Scene.cast, float64: ``t`` range along the (unit) direction, inf where no hit;
    ``prim`` triangle index, -1 where no hit; ``normal`` unit, facing the ray origin (0 on a miss);
    ``point`` the hit point (nan on a miss), computed on first use from the rays given to ``cast``
    (renderers need t, prim and normal only: 3 x 8 bytes a ray less to write)."""

    __slots__ = ("t", "prim", "normal", "_point", "_rays")

    def __init__(self, t, prim, normal, point=None, rays=None):
        self.t, self.prim, self.normal = t, prim, normal
        self._point, self._rays = point, rays

    @property
    def point(self) -> np.ndarray:
        if self._point is None:
            o, d = self._rays
            miss = self.prim < 0
            point = d * np.where(miss, 0.0, self.t)[:, None]
            point += o
            point[miss] = np.nan
            self._point, self._rays = point, None
        return self._point

    @property
    def hit(self) -> np.ndarray:
        return self.prim >= 0


def yaw_matrix(x, y, z, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1]], float)


class Scene:
    """The site mesh, its materials, ray casting and the facts later stages need.

    Triangle arrays: ``vertices`` (V,3) float64, ``triangles`` (F,3) int64, ``normals`` (F,3) unit
    (outward for boxes), ``material`` (F,) int32 index into ``materials``, ``owner`` (F,) int32
    (the room or object a face belongs to; -1 none).
    """

    materials = list(MATERIALS)

    def __init__(self, vertices, triangles, material, owner, params, seed, facts, obstacles, plan, changes=None):
        self.vertices = np.ascontiguousarray(vertices, np.float64)
        self.triangles = np.ascontiguousarray(triangles, np.int64)
        self.material = np.ascontiguousarray(material, np.int32)
        self.owner = np.ascontiguousarray(owner, np.int32)
        self.seed = int(seed)
        self._params = params
        tri = self.vertices[self.triangles]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        self.normals = nrm
        self._normals32 = nrm.astype(np.float32)
        self._material8 = self.material.astype(np.int8)
        self._plane = np.einsum("ij,ij->i", nrm, tri[:, 0])  # n . x = d, for float64 range refinement
        self._group, self._edge_n, self._edge_c = _surface_groups(tri, nrm, self._plane, self.material, self.owner)
        self.rooms = facts["rooms"]
        self.doors = facts["doors"]
        self.windows = facts["windows"]
        self.window_openings = facts["window_openings"]
        self.chandeliers = facts["chandeliers"]
        self.markers = facts["markers"]
        self.thinnest_wall_m = facts["thinnest_wall_m"]
        self.objects = facts.get("objects", [])
        self._facts = facts
        self._obstacles = obstacles  # {"rects": (K,6) cx cy hx hy cos sin, "circles": (C,3)}
        self._plan = plan
        # per-owner lookups for the textures (index -1 -> the dummy last entry)
        self._own_floor = np.array([p.get("floor_z", 0.0) for p in params] + [0.0], np.float32)
        self._own_height = np.array([p.get("height_m", 3.0) for p in params] + [3.0], np.float32)
        self._rc = None
        # a later epoch's wall changes (simulator/changes.py): every cast's hits pass through it
        self._changes = changes
        self.changes = []  # their validated geometry (changes.apply_changes)
        self.scaffold_owners = np.zeros(0, np.int64)

    # -- facts --------------------------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def __getstate__(self):  # the Embree scene does not pickle; rebuilt on first cast
        d = dict(self.__dict__)
        d["_rc"] = None
        return d

    # -- rays ---------------------------------------------------------------------------------------
    def _raycaster(self):
        if self._rc is None:
            import open3d as o3d

            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(
                o3d.core.Tensor(self.vertices.astype(np.float32)), o3d.core.Tensor(self.triangles.astype(np.uint32))
            )
            self._rc = rc
        return self._rc

    def cast(self, origins, directions) -> Hits:
        """First hit of each ray (``directions`` unit). Embree works in float32; the range is then
        recomputed in float64 on the hit triangle's plane, so ranges are exact to ~1e-12 m on planes."""
        import open3d as o3d

        o = np.asarray(origins, np.float64).reshape(-1, 3)  # broadcast views stay views (no copy)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        if len(o) == 1 and len(d) > 1:  # one origin for all rays (a scanner position)
            o = np.broadcast_to(o, d.shape)
        if o.shape != d.shape:
            raise ValueError(f"cast: origins {o.shape} and directions {d.shape} differ")
        n = len(o)
        if n == 0 or len(self.triangles) == 0:
            return Hits(np.full(n, np.inf), np.full(n, -1, np.int64), np.zeros((n, 3)), np.full((n, 3), np.nan))
        rays = np.empty((n, 6), np.float32)
        rays[:, :3] = o
        rays[:, 3:] = d
        ans = self._raycaster().cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=RAY_THREADS)
        del rays
        hits = self._refine(ans["t_hit"].numpy(), ans["primitive_ids"].numpy(), o, d)
        if self._changes is not None:
            self._changes.correct(o, d, hits.t, hits.prim, hits.normal)
        return hits

    def cast_grid(self, origin, dirs, width: int, rows=None) -> Hits:
        """First hits of an image's rays from one ``origin``, as cast() gives them, casting about a third.

        ``dirs`` (h * width, 3): a block of the image's rays (unit, site frame), row-major, starting at an
        even image row; ``rows`` (r0, r1): the block's rows to return (all by default). Embree casts the
        even rows' even columns. Any other pixel whose (2 + 2 GRID_RING)^2 nearest samples all hit one
        surface (triangles with the same plane, material and owner: everything its colour depends on)
        gets its hit on that plane in float64, as _refine computes it, when its ray meets one of its
        block's sample triangles more than GRID_EDGE_MARGIN_M inside the edges and not at a grazing
        angle. Edges, silhouettes, misses and the block's border are cast. So the result differs from
        cast() only where an object slips between the samples all round, one narrower than about two
        pixels; none of the demo's 72 M photo pixels did (tests/simulator/test_scene.py). A block cut from an
        image needs GRID_CONTEXT rows of it on each side of the kept rows to decide them as the whole
        image would."""
        origin = np.asarray(origin, np.float64).reshape(3)
        dirs = _c_writable(np.asarray(dirs, np.float64).reshape(-1, 3))
        width = int(width)
        if width < 1 or len(dirs) % width:
            raise ValueError(f"cast_grid: {len(dirs)} rays are not rows of {width}")
        h = len(dirs) // width
        r0, r1 = (0, h) if rows is None else (int(rows[0]), int(rows[1]))
        samples = _c_writable(dirs.reshape(h, width, 3)[0::2, 0::2].reshape(-1, 3))
        s = self.cast(origin[None], samples)
        del samples
        n = (r1 - r0) * width  # only the kept rows are decided; the others are context
        t, prim, normal = np.empty(n), np.empty(n, np.int64), np.empty((n, 3))
        todo = np.empty(n, np.int64)
        n_todo = kernels.grid_from_samples(
            width, h, r0, r1, GRID_RING, origin, dirs, s.t, s.prim, s.normal, self._group, self.normals, self._plane,
            self._edge_n, self._edge_c, GRID_EDGE_MARGIN_M, t, prim, normal, todo,
        )  # fmt: skip
        todo = todo[:n_todo]
        c = self.cast(origin[None], dirs[todo])
        todo -= r0 * width
        t[todo], prim[todo], normal[todo] = c.t, c.prim, c.normal
        if self._changes is not None:  # the pixels solved on a wall's plane (correct() is idempotent: cast ones keep their bits)
            self._changes.correct(np.broadcast_to(origin, (n, 3)), dirs[r0 * width : r1 * width], t, prim, normal)
        return Hits(t, prim, normal, rays=(np.broadcast_to(origin, (n, 3)), dirs[r0 * width : r1 * width]))

    def _refine(self, t_hit, prim_hit, o, d) -> Hits:
        """Embree's float32 ranges recomputed in float64 on the hit triangle's plane (compiled loop
        kernels.refine_hits, the bits of _refine_numpy)."""
        n = len(d)
        t, prim, normal = np.empty(n), np.empty(n, np.int64), np.empty((n, 3))
        one = o[:1] if o.strides[0] == 0 else o  # one origin for every ray: passed once
        kernels.refine_hits(t_hit, prim_hit, _c_writable(one), _c_writable(d), self.normals, self._plane, t, prim, normal)
        return Hits(t, prim, normal, rays=(o, d))

    def _refine_numpy(self, t_hit, prim_hit, o, d) -> Hits:
        """The numpy reference of _refine: n . x = plane on the hit triangle gives t = (plane - n . o) / (n . d);
        grazing rays (|n . d| <= 1e-7) and any disagreement with Embree (> 1 mm + 1e-4 t) keep Embree's
        float32 range. Normals are turned to face the origin."""
        # Full-length arrays and in-place operations throughout: at 1M rays the cost is memory traffic.
        t = t_hit.astype(np.float64)
        miss = ~np.isfinite(t)
        prim = prim_hit.astype(np.int64)
        prim[miss] = -1
        normal = np.take(self.normals, prim, axis=0, mode="wrap")  # -1 wraps; fixed below
        den = _dot3(normal, d)
        with np.errstate(divide="ignore", invalid="ignore"):
            tr = np.take(self._plane, prim, mode="wrap")
            tr -= _dot3(normal, o)
            tr /= den
            ok = (np.abs(den) > 1e-7) & (np.abs(tr - t) < 1e-3 + 1e-4 * t)
        np.copyto(t, tr, where=ok)
        np.negative(normal, out=normal, where=(den > 0)[:, None])  # face the origin (exact, as * -1)
        t[miss] = np.inf
        normal[miss] = 0.0
        return Hits(t, prim, normal, rays=(o, d))

    # -- materials ----------------------------------------------------------------------------------
    def surface(self, points, prim):
        """Reflectance (float32 in [0, 1]) and colour (uint8 RGB) at points on triangles ``prim``;
        a pure function of (point, the triangle's material/owner/normal axis, seed). prim -1 -> 0, black."""
        # float32 is plenty for textures (at 100 m from the origin: 8 um) and halves the memory traffic
        p = _c_writable(np.asarray(points, np.float32).reshape(-1, 3))
        prim = _c_writable(np.asarray(prim, np.int64).reshape(-1))
        n = len(p)
        refl = np.zeros(n, np.float32)
        rgb = np.zeros((n, 3), np.uint8)
        # group the points by material once (a counting sort: compiled loops, no temporaries), evaluate
        # each group contiguously
        counts = np.zeros(len(MATERIALS), np.int64)
        order = np.empty(int(np.count_nonzero(prim >= 0)), np.int64)
        kernels.group_by_material(prim, self._material8, counts, order)
        ps, ns = np.empty((len(order), 3), np.float32), np.empty((len(order), 3), np.float32)
        kernels.gather_rows(p, order, ps)
        prs = prim[order]
        kernels.gather_rows(self._normals32, prs, ns)
        own = self.owner[prs]
        out_r = np.empty(len(ps), np.float32)
        out_c = np.empty((len(ps), 3), np.uint8)
        pos = 0
        for m in range(len(MATERIALS)):
            if not counts[m]:
                continue
            sl = slice(pos, pos + counts[m])
            pos += counts[m]
            r, c = _MATERIAL_FUNCS[MATERIALS[m]](self, ps[sl], ns[sl], own[sl])
            out_r[sl] = np.clip(r, 0.0, MARKER_REFLECTANCE if MATERIALS[m] == "marker" else MAX_REFLECTANCE)
            out_c[sl] = np.clip(c + 0.5, 0, 255)  # rounds; the assignment casts to uint8
        refl[order] = out_r
        kernels.scatter_rows(out_c, order, rgb)
        return refl, rgb

    # -- free space ---------------------------------------------------------------------------------
    def is_free(self, xy, clearance: float = 0.3) -> np.ndarray:
        """True where a floor point is inside a room's rectangle and at least ``clearance`` from every
        floor-level wall piece (pilasters, jambs), column and standing object."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        inside = np.zeros(len(xy), bool)
        for r in self.rooms:
            inside |= (x > r["x"][0]) & (x < r["x"][1]) & (y > r["y"][0]) & (y < r["y"][1])
        free = inside.copy()
        rects, circles = self._obstacles["rects"], self._obstacles["circles"]
        for s in range(0, len(xy), 4096):
            sl = slice(s, s + 4096)
            px, py = x[sl, None], y[sl, None]
            dmin = np.full(len(px), np.inf)
            if len(rects):
                dx = px - rects[:, 0]
                dy = py - rects[:, 1]
                lx = np.abs(dx * rects[:, 4] + dy * rects[:, 5]) - rects[:, 2]
                ly = np.abs(-dx * rects[:, 5] + dy * rects[:, 4]) - rects[:, 3]
                dr = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
                dmin = np.minimum(dmin, dr.min(axis=1))
            if len(circles):
                dc = np.hypot(px - circles[:, 0], py - circles[:, 1]) - circles[:, 2]
                dmin = np.minimum(dmin, dc.min(axis=1))
            free[sl] &= dmin >= clearance
        return free

    # -- plan ---------------------------------------------------------------------------------------
    def plot_top_view(self, ax):
        """Plan at 1 m above each floor: walls filled, columns, occluders, doors, windows, markers."""
        from matplotlib.collections import PatchCollection, PolyCollection
        from matplotlib.patches import Circle, Polygon

        for r in self.rooms:
            x0, x1 = r["x"]
            y0, y1 = r["y"]
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="0.75", lw=0.5, ls="--" if r["outdoor"] else "-")
            ax.text((x0 + x1) / 2, (y0 + y1) / 2, r["id"], ha="center", va="center", fontsize=7, color="0.35")
        walls = [[(a, b), (c, b), (c, d), (a, d)] for a, b, c, d in self._plan["walls"]]
        if walls:
            ax.add_collection(PolyCollection(walls, facecolors="0.25", edgecolors="none"))
        patches = [Circle((cx, cy), r) for cx, cy, r in self._plan["columns"]]
        patches += [Polygon(poly, closed=True) for poly in self._plan["objects"]]
        patches += [Circle((cx, cy), r) for cx, cy, r in self._plan["object_circles"]]
        if patches:
            ax.add_collection(PatchCollection(patches, facecolor="tab:brown", edgecolor="k", lw=0.4, alpha=0.8))
        for c in self.chandeliers:
            ax.add_patch(Circle(c[:2], 0.5, fill=False, ls=":", color="goldenrod"))
        for dr in self.doors:
            (cx, cy), (nx, ny), w = dr["at"], dr["normal"], dr["width_m"]
            ax.plot([cx - ny * w / 2, cx + ny * w / 2], [cy + nx * w / 2, cy - nx * w / 2], color="tab:green", lw=2)
        for wd in self.window_openings:
            (cx, cy, _), (nx, ny), w = wd["centre"], wd["normal"], wd["width_m"]
            ax.plot([cx - ny * w / 2, cx + ny * w / 2], [cy + nx * w / 2, cy - nx * w / 2], color="tab:blue", lw=2)
        for m in self.markers:
            ax.plot(m["centre"][0], m["centre"][1], "v", color="tab:red", ms=4)
            ax.annotate(
                m["id"], m["centre"][:2], fontsize=6, color="tab:red", xytext=(2, 2), textcoords="offset points"
            )
        lo, hi = self.bounds
        ax.set_xlim(lo[0] - 0.5, hi[0] + 0.5)
        ax.set_ylim(lo[1] - 0.5, hi[1] + 0.5)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")

    # -- calibration objects ------------------------------------------------------------------------
    @staticmethod
    def chessboard_corners(obj: dict) -> np.ndarray:
        """The module function :func:`chessboard_corners`, reachable from a scene."""
        return chessboard_corners(obj)

    def with_objects(self, objects: list[dict], seed: int) -> "Scene":
        """A new Scene with extra objects (chessboards on tripods, or any occluder type) added; this
        scene's textures (its seed) are kept, ``seed`` only drives the new objects' random choices."""
        objects = _list(objects, "objects")
        mesh = _Mesh()
        params = list(self._params)
        obst = {"rects": list(self._obstacles["rects"]), "circles": list(self._obstacles["circles"])}
        plan = {k: list(v) for k, v in self._plan.items()}
        added = []
        chandeliers = list(self.chandeliers)
        for i, obj in enumerate(objects):
            path = f"objects[{i}]"
            kind = obj.get("type") if isinstance(obj, dict) else None
            if kind == "chessboard":
                board = _chessboard_spec(obj, path)
                _add_chessboard(
                    mesh, board, params, self._facts["room_specs"], obst, plan, np.random.default_rng([seed, 7, i])
                )
                added.append(board)
            else:
                occ = _occluder_spec(obj, path)
                _add_occluder(
                    mesh,
                    occ,
                    path,
                    self._facts["room_specs"],
                    params,
                    obst,
                    plan,
                    chandeliers,
                    np.random.default_rng([seed, 8, i]),
                )
                added.append(occ)
        v, f, mat, own = mesh.arrays()
        facts = dict(self._facts)
        facts["objects"] = list(self.objects) + added
        facts["chandeliers"] = chandeliers
        # the objects' triangles come after the changed ones: no wall face among them
        scene = self.appended((v, f, mat, own), params, facts, obst, plan, self._changes)
        scene.changes, scene.scaffold_owners = self.changes, self.scaffold_owners
        return scene

    def appended(self, arrays, params, facts, obstacles: dict, plan, changes, vertices=None) -> "Scene":
        """A new scene: this one's triangles (on ``vertices``, default its own) and the mesh ``arrays``
        (vertices, triangles, material, owner) after them, with the given facts, obstacles and plan."""
        v, f, mat, own = arrays
        base = self.vertices if vertices is None else vertices
        return Scene(
            np.vstack([base, v]),
            np.vstack([self.triangles, f + len(base)]),
            np.concatenate([self.material, mat]),
            np.concatenate([self.owner, own]),
            params,
            self.seed,
            facts,
            {k: np.array(v_, float).reshape(-1, 6 if k == "rects" else 3) for k, v_ in obstacles.items()},
            plan,
            changes=changes,
        )


# ---------------------------------------------------------------------------------------------------
# scene construction
def _room_spec(r, path, default_t):
    _mapping(r, path, _ROOM_KEYS, ("id", "x", "y"))
    if not isinstance(r["id"], str) or not r["id"]:
        _fail(f"{path}.id", "expected a non-empty string")
    outdoor = _bool(r.get("outdoor", False), f"{path}.outdoor")
    room = {
        "id": r["id"],
        "x": _range(r["x"], f"{path}.x"),
        "y": _range(r["y"], f"{path}.y"),
        "floor_z": _num(r.get("floor_z", 0.0), f"{path}.floor_z"),
        "outdoor": outdoor,
        "ceiling": _enum(r.get("ceiling", "none" if outdoor else "flat"), f"{path}.ceiling", ("flat", "vault", "none")),
        "floor": _enum(
            r.get("floor", "gravel" if outdoor else "plain"), f"{path}.floor", ("mosaic", "plain", "gravel")
        ),
        "walls": _enum(
            r.get("walls", "stone" if outdoor else "plaster"), f"{path}.walls", ("fresco", "plaster", "stone")
        ),
        "wall_thickness_m": _num(r.get("wall_thickness_m", default_t), f"{path}.wall_thickness_m", positive=True),
        "pilasters": _bool(r.get("pilasters", False), f"{path}.pilasters"),
        "niches": _int(r.get("niches", 0), f"{path}.niches", 0),
        "margin_m": _num(r.get("margin_m", 15.0), f"{path}.margin_m", nonneg=True),
    }
    if "height_m" in r:
        room["height_m"] = _num(r["height_m"], f"{path}.height_m", positive=True)
    elif outdoor:
        room["height_m"] = OUTDOOR_COLUMN_HEIGHT_M
    else:
        _fail(f"{path}.height_m", "required key missing (indoor room)")
    cols = []
    for j, c in enumerate(_list(r.get("columns"), f"{path}.columns")):
        cx, cy = _vec(c, 2, f"{path}.columns[{j}]", "[x, y]")
        if not (room["x"][0] < cx < room["x"][1] and room["y"][0] < cy < room["y"][1]):
            _fail(f"{path}.columns[{j}]", "outside the room")
        cols.append((cx, cy))
    room["columns"] = cols
    if outdoor:
        room["ceiling"] = "none"
        room["niches"], room["pilasters"] = 0, False
    if room["ceiling"] == "vault":
        lx, ly = room["x"][1] - room["x"][0], room["y"][1] - room["y"][0]
        room["vault_axis"] = 0 if lx >= ly else 1  # barrel along the longer side
        room["vault_rise"] = min(lx, ly) / 2
    room["top_m"] = room["height_m"] + room.get("vault_rise", 0.0)
    return room


def _occluder_spec(o, path):
    _mapping(o, path, ("type", "at", "size", "yaw_deg"), ("type", "at"))
    kind = _enum(o["type"], f"{path}.type", ("tripod", "chandelier", "cabinet", "statue"))
    at = _vec(
        o["at"],
        (3,) if kind == "chandelier" else (2, 3),
        f"{path}.at",
        "[x, y, z]" if kind == "chandelier" else "[x, y]",
    )
    default = {"cabinet": [1.2, 0.5, 1.8], "statue": [0.5, 0.5, 1.7]}.get(kind, [0.5, 0.5, 0.5])
    size = _vec(o.get("size", default), 3, f"{path}.size", "[sx, sy, sz]")
    if min(size) <= 0:
        _fail(f"{path}.size", "expected positive sizes")
    return {"type": kind, "at": at, "size": size, "yaw_deg": _num(o.get("yaw_deg", 0.0), f"{path}.yaw_deg")}


def _chessboard_spec(o, path):
    _mapping(
        o,
        path,
        ("type", "T_site_board", "cols", "rows", "square_m", "margin_m", "thickness_m", "id"),
        ("type", "T_site_board"),
    )
    board = {
        "type": "chessboard",
        "T_site_board": _pose(o["T_site_board"], f"{path}.T_site_board"),
        "cols": _int(o.get("cols", 9), f"{path}.cols", 2),
        "rows": _int(o.get("rows", 6), f"{path}.rows", 2),
        "square_m": _num(o.get("square_m", 0.08), f"{path}.square_m", positive=True),
        "margin_m": _num(o.get("margin_m", 0.06), f"{path}.margin_m", nonneg=True),
        "thickness_m": _num(o.get("thickness_m", 0.02), f"{path}.thickness_m", positive=True),
    }
    if "id" in o:
        board["id"] = str(o["id"])
    return board


def _surface_groups(tri, nrm, plane, material, owner):
    """For Scene.cast_grid: each triangle's surface (the first triangle with the same normal and plane bits,
    material and owner: coplanar pieces such as two rooms' overlapping wall slabs shade alike), and its
    edges as inward unit normals in its plane with offsets (a point is inside when every n . x - c >= 0).
    Degenerate triangles get nan edges: never inside."""
    key = np.concatenate(
        [nrm.view(np.int64), plane.view(np.int64)[:, None], material[:, None].astype(np.int64), owner[:, None].astype(np.int64)],
        axis=1,
    )
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    group = np.ascontiguousarray(first[inverse.ravel()], np.int64)
    edges = np.roll(tri, -1, axis=1) - tri  # v0->v1, v1->v2, v2->v0
    with np.errstate(invalid="ignore", divide="ignore"):
        edge_n = np.cross(nrm[:, None, :], edges)
        edge_n /= np.linalg.norm(edge_n, axis=2, keepdims=True)
        edge_c = np.einsum("fkj,fkj->fk", edge_n, tri)
        # n x e points inside for counter-clockwise triangles about n; turn any that point away
        flip = np.einsum("fkj,fj->fk", edge_n, tri.mean(axis=1)) - edge_c < 0
    edge_n[flip] *= -1.0
    edge_c[flip] *= -1.0
    return group, np.ascontiguousarray(edge_n), np.ascontiguousarray(edge_c)


def set_ray_threads(n: int) -> None:
    """Embree threads for every later ray cast of this process (0: all cores); see RAY_THREADS."""
    global RAY_THREADS
    RAY_THREADS = int(n)


def chessboard_corners(obj: dict) -> np.ndarray:
    """Site coordinates (cols*rows, 3) of a chessboard's inner corners, OpenCV order (i along x fastest).

    Board frame: front face z = 0 (normal +z), inner corner (i, j) at (i*s, j*s, 0); the face shows
    (cols+1) x (rows+1) squares, square (a, b) covering x in [(a-1)s, a s], y in [(b-1)s, b s], black
    where a + b is even (so the square before the first inner corner is black), then a white margin.
    ``obj`` is the object dict given to ``Scene.with_objects`` (or an entry of ``Scene.objects``)."""
    b = obj if isinstance(obj.get("T_site_board"), np.ndarray) else _chessboard_spec(obj, "chessboard")
    j, i = np.mgrid[0 : b["rows"], 0 : b["cols"]]
    local = np.stack([i.ravel() * b["square_m"], j.ravel() * b["square_m"], np.zeros(i.size)], 1)
    return _transform(np.asarray(b["T_site_board"], float), local)


def _room_at(rooms, x, y):
    """Index of the room whose floor holds (x, y): indoor interiors first, then outdoor grounds."""
    for outdoor in (False, True):
        for k, r in enumerate(rooms):
            m = r["margin_m"] if r["outdoor"] else 0.0
            if r["outdoor"] == outdoor and r["x"][0] - m <= x <= r["x"][1] + m and r["y"][0] - m <= y <= r["y"][1] + m:
                return k
    return -1


def _ceiling_z(room, x, y):
    """Underside of the ceiling at (x, y) (the springing line plus the barrel's height for vaults)."""
    z = room["floor_z"] + room["height_m"]
    if room["ceiling"] == "vault":
        c = y if room["vault_axis"] == 0 else x
        lo, hi = room["y"] if room["vault_axis"] == 0 else room["x"]
        R = room["vault_rise"]
        z += math.sqrt(max(R * R - (c - (lo + hi) / 2) ** 2, 0.0))
    return z


def _facing(rooms, pts):
    """Room each test point (K,2) lies in (-1 none): indoor interiors win over outdoor grounds."""
    idx = np.full(len(pts), -1, np.int64)
    order = [k for k, r in enumerate(rooms) if r["outdoor"]] + [k for k, r in enumerate(rooms) if not r["outdoor"]]
    for k in order:
        r = rooms[k]
        m = r["margin_m"] if r["outdoor"] else 0.0
        inside = (
            (pts[:, 0] > r["x"][0] - m)
            & (pts[:, 0] < r["x"][1] + m)
            & (pts[:, 1] > r["y"][0] - m)
            & (pts[:, 1] < r["y"][1] + m)
        )
        idx[inside] = k
    return idx


def _walls_of(room):
    """The 4 wall slabs outside the interior: along-axis, footprint, inner plane, inner side sign."""
    (x0, x1), (y0, y1), t = room["x"], room["y"], room["wall_thickness_m"]
    return [
        {"name": "S", "axis": 0, "lo": (x0 - t, y0 - t), "hi": (x1 + t, y0), "inner": y0, "sign": +1, "span": (x0, x1)},
        {"name": "N", "axis": 0, "lo": (x0 - t, y1), "hi": (x1 + t, y1 + t), "inner": y1, "sign": -1, "span": (x0, x1)},
        {"name": "W", "axis": 1, "lo": (x0 - t, y0), "hi": (x0, y1), "inner": x0, "sign": +1, "span": (y0, y1)},
        {"name": "E", "axis": 1, "lo": (x1, y0), "hi": (x1 + t, y1), "inner": x1, "sign": -1, "span": (y0, y1)},
    ]


def _contains(wall, x, y, eps=1e-9):
    return wall["lo"][0] - eps <= x <= wall["hi"][0] + eps and wall["lo"][1] - eps <= y <= wall["hi"][1] + eps


def build_scene(spec: dict, seed: int, path: str = "scene") -> Scene:
    """Build the site from the ``simulation.scene`` block (keys and defaults: the module doc, the schema)."""
    _mapping(spec, path, ("wall_thickness_m", "rooms", "doors", "windows", "occluders", "markers"), ("rooms",))
    seed = _int(seed, "seed", 0)
    default_t = _num(spec.get("wall_thickness_m", 0.3), f"{path}.wall_thickness_m", positive=True)
    rooms_in = _list(spec["rooms"], f"{path}.rooms")
    if not rooms_in:
        _fail(f"{path}.rooms", "expected at least one room")
    rooms = [_room_spec(r, f"{path}.rooms[{k}]", default_t) for k, r in enumerate(rooms_in)]
    ids = [r["id"] for r in rooms]
    for k, rid in enumerate(ids):
        if rid in ids[:k]:
            _fail(f"{path}.rooms[{k}].id", f"duplicate room id {rid!r}")

    params = [
        {"kind": "room", "id": r["id"], "floor_z": r["floor_z"], "height_m": r["height_m"], "x": r["x"], "y": r["y"]}
        for r in rooms
    ]
    for k, r in enumerate(rooms):
        if r["floor"] == "mosaic":
            params[k]["motifs"] = _mosaic_motifs(r, seed)

    walls = [
        [dict(w, room=k, openings=[]) for w in _walls_of(r)] if not r["outdoor"] else [] for k, r in enumerate(rooms)
    ]
    all_walls = [w for ws in walls for w in ws]

    # -- openings: doors and windows cut every wall slab that holds their point ----------------------
    doors, window_openings = [], []
    for kind, items in (("doors", spec.get("doors")), ("windows", spec.get("windows"))):
        for i, o in enumerate(_list(items, f"{path}.{kind}")):
            p = f"{path}.{kind}[{i}]"
            if kind == "doors":
                _mapping(o, p, ("at", "width_m", "height_m"), ("at",))
                width = _num(o.get("width_m", 1.0), f"{p}.width_m", positive=True)
                height = _num(o.get("height_m", 2.2), f"{p}.height_m", positive=True)
                zr = (0.0, height)
            else:
                _mapping(o, p, ("at", "z", "width_m"), ("at",))
                width = _num(o.get("width_m", 1.2), f"{p}.width_m", positive=True)
                zr = _range(o.get("z", [1.5, 2.7]), f"{p}.z")  # above the floor of the wall's room
                if zr[0] < 0:
                    _fail(f"{p}.z", "expected heights above the floor (>= 0)")
            ax_, ay_ = _vec(o["at"], 2, f"{p}.at", "[x, y]")
            hit = [w for w in all_walls if _contains(w, ax_, ay_)]
            if not hit:
                _fail(f"{p}.at", "not inside any wall slab")
            for w in hit:
                fz = rooms[w["room"]]["floor_z"]
                c = ax_ if w["axis"] == 0 else ay_
                w["openings"].append((c - width / 2, c + width / 2, fz + zr[0], fz + zr[1], kind))
            w = hit[0]
            t = rooms[w["room"]]["wall_thickness_m"]
            mid = (w["lo"][1 - w["axis"]] + w["hi"][1 - w["axis"]]) / 2
            centre = [ax_, mid] if w["axis"] == 0 else [mid, ay_]
            normal = [0.0, 1.0] if w["axis"] == 0 else [1.0, 0.0]
            fz = rooms[w["room"]]["floor_z"]
            if kind == "doors":
                sides = []
                for s in (-1, 1):
                    q = np.array(centre) + s * (t / 2 + 0.05) * np.array(normal)
                    k = _room_at(rooms, q[0], q[1])
                    sides.append(rooms[k]["id"] if k >= 0 else None)
                doors.append(
                    {"at": centre, "z": fz, "width_m": width, "height_m": height, "normal": normal, "rooms": sides}
                )
            else:
                window_openings.append(
                    {
                        "centre": [centre[0], centre[1], fz + (zr[0] + zr[1]) / 2],
                        "normal": normal,
                        "width_m": width,
                        "z": [fz + zr[0], fz + zr[1]],
                    }
                )

    mesh = _Mesh()
    stone = MAT["stone"]
    obst_rects, obst_circles = [], []
    plan = {"walls": [], "columns": [], "objects": [], "object_circles": []}
    wall_mat = {k: MAT[r["walls"]] for k, r in enumerate(rooms)}

    # -- pilasters and niches (need the openings) ------------------------------------------------------
    extra_boxes = []  # (lo, hi, mats6, owns6, floor_z)
    for k, r in enumerate(rooms):
        if r["outdoor"]:
            continue
        fz, h, t = r["floor_z"], r["height_m"], r["wall_thickness_m"]
        rng = np.random.default_rng([seed, 3, zlib.crc32(r["id"].encode())])
        niche_spots = []
        for w in walls[k]:
            a0, a1 = w["span"]
            n = max(1, round((a1 - a0) / PILASTER_STEP_M))
            step = (a1 - a0) / n
            holes = [(o[0], o[1]) for o in w["openings"]]
            if r["pilasters"]:
                for j in range(1, n):
                    c = a0 + j * step
                    if any(
                        c + PILASTER_WIDTH_M / 2 + 0.1 > h0 and c - PILASTER_WIDTH_M / 2 - 0.1 < h1 for h0, h1 in holes
                    ):
                        continue  # no pilaster across a door or window
                    d0, d1 = sorted((w["inner"], w["inner"] + w["sign"] * PILASTER_DEPTH_M))
                    lo, hi = _along_box(
                        w["axis"], c - PILASTER_WIDTH_M / 2, c + PILASTER_WIDTH_M / 2, d0, d1, fz, fz + h
                    )
                    extra_boxes.append((lo, hi, [wall_mat[k]] * 6, [k] * 6, fz))
            if r["niches"]:
                for j in range(n):
                    c = a0 + (j + 0.5) * step
                    lo_n, hi_n = c - NICHE_WIDTH_M / 2, c + NICHE_WIDTH_M / 2
                    if lo_n < a0 + 0.3 or hi_n > a1 - 0.3 or fz + NICHE_SILL_M + NICHE_HEIGHT_M + 0.1 > fz + h:
                        continue
                    if any(hi_n + 0.3 > h0 and lo_n - 0.3 < h1 for h0, h1 in holes):
                        continue
                    if r["pilasters"] and n > 1 and step < NICHE_WIDTH_M + PILASTER_WIDTH_M + 0.2:
                        continue
                    # the niche's back bulges outward by its depth: only where nothing lies behind the wall
                    out = w["inner"] - w["sign"] * (t + NICHE_DEPTH_M + 0.05)
                    probe = np.array([[q, out] if w["axis"] == 0 else [out, q] for q in (lo_n, c, hi_n)])
                    if any(_inside_footprint(rr, probe) for rr in rooms if not rr["outdoor"]):
                        continue
                    niche_spots.append((w, c))
        if r["niches"]:
            if len(niche_spots) < r["niches"]:
                _fail(
                    f"{path}.rooms[{k}].niches",
                    f"room {r['id']!r} has room for only {len(niche_spots)} niches "
                    "(exterior wall stretches clear of doors, windows and corners)",
                )
            for j in sorted(rng.choice(len(niche_spots), r["niches"], replace=False)):
                w, c = niche_spots[j]
                lo_n, hi_n = c - NICHE_WIDTH_M / 2, c + NICHE_WIDTH_M / 2
                zs = (fz + NICHE_SILL_M, fz + NICHE_SILL_M + NICHE_HEIGHT_M)
                w["openings"].append((lo_n, hi_n, zs[0], zs[1], "niche"))
                back0 = w["inner"] - w["sign"] * NICHE_DEPTH_M
                back1 = back0 - w["sign"] * t
                d0, d1 = sorted((back0, back1))
                lo, hi = _along_box(w["axis"], lo_n, hi_n, d0, d1, zs[0], zs[1])
                mats, owns = [stone] * 6, [-1] * 6
                face = 2 * (1 - w["axis"]) + (1 if w["sign"] > 0 else 0)  # the face looking into the room
                mats[face], owns[face] = wall_mat[k], k
                extra_boxes.append((lo, hi, mats, owns, fz))

    # -- wall slabs split around openings and where the room behind changes ---------------------------
    thinnest = math.inf
    for k, r in enumerate(rooms):
        if r["outdoor"]:
            continue
        fz, h, t = r["floor_z"], r["height_m"], r["wall_thickness_m"]
        thinnest = min(thinnest, t)
        for w in walls[k]:
            ax = w["axis"]
            a_lo, a_hi = w["lo"][ax], w["hi"][ax]
            top = fz + h
            if r["ceiling"] == "vault":
                top += r["vault_rise"] + 0.05 if ax != r["vault_axis"] else 0.05  # end walls close the lunettes
            breaks = {a_lo, a_hi, *w["span"]}
            for o in w["openings"]:
                breaks.update((o[0], o[1]))
            for k2, r2 in enumerate(rooms):  # split where the room behind the outer face changes
                if k2 != k:
                    m = r2["margin_m"] if r2["outdoor"] else r2["wall_thickness_m"] + t
                    if _rects_touch(w["lo"], w["hi"], r2, m):
                        breaks.update(r2["x"] if ax == 0 else r2["y"])
            bks = sorted(b for b in breaks if a_lo - 1e-12 <= b <= a_hi + 1e-12)
            los, his = [], []
            for a, b in zip(bks[:-1], bks[1:]):
                if b - a < 1e-9:
                    continue
                mid = (a + b) / 2
                holes = sorted(
                    (min(max(o[2], fz), top), min(max(o[3], fz), top)) for o in w["openings"] if o[0] < mid < o[1]
                )
                z = fz
                for h0, h1 in holes + [(top, top)]:
                    if h0 > z + 1e-9:
                        lo, hi = _along_box(ax, a, b, w["lo"][1 - ax], w["hi"][1 - ax], z, h0)
                        los.append(lo)
                        his.append(hi)
                    z = max(z, h1)
            if not los:
                continue
            los, his = np.array(los), np.array(his)
            mats, owns = _face_materials(rooms, wall_mat, los, his)
            mesh.boxes(los, his, mats, owns)
            for lo, hi in zip(los, his):
                if lo[2] < fz + ROBOT_HEIGHT_M:
                    obst_rects.append(_rect(lo, hi))
                if lo[2] <= fz + 1.0 < hi[2]:
                    plan["walls"].append((lo[0], lo[1], hi[0], hi[1]))
    for lo, hi, mats, owns, fz in extra_boxes:
        mesh.boxes(lo, hi, mats, owns, dedup=False)
        if lo[2] < fz + ROBOT_HEIGHT_M:
            obst_rects.append(_rect(lo, hi))
        if lo[2] <= fz + 1.0 < hi[2]:
            plan["walls"].append((lo[0], lo[1], hi[0], hi[1]))

    # -- floors, ceilings, vaults ---------------------------------------------------------------------
    def slab(lo, hi, top=None, bottom=None, dedup=True):
        """A horizontal slab, split where the room beside it changes so that its sides follow the
        facing rule like wall pieces (a slab edge coplanar with a wall face must agree with it);
        top/bottom given as (material, owner), else stone."""
        cuts = [sorted({lo[a], hi[a], *[e for rr in rooms for e in rr["xy"[a]] if lo[a] < e < hi[a]]}) for a in (0, 1)]
        los, his = [], []
        for xa, xb in zip(cuts[0][:-1], cuts[0][1:]):
            for ya, yb in zip(cuts[1][:-1], cuts[1][1:]):
                los.append([xa, ya, lo[2]])
                his.append([xb, yb, hi[2]])
        los, his = np.array(los, float), np.array(his, float)
        mats, owns = _face_materials(rooms, wall_mat, los, his)
        for face, spec_ in ((5, top), (4, bottom)):
            if spec_ is not None:
                mats[:, face], owns[:, face] = spec_
        mesh.boxes(los, his, mats, owns, dedup=dedup)

    for k, r in enumerate(rooms):
        (x0, x1), (y0, y1), fz, h = r["x"], r["y"], r["floor_z"], r["height_m"]
        floor = (MAT[r["floor"]], k)
        if r["outdoor"]:
            m = r["margin_m"]
            cut = [
                (
                    rr["x"][0] - rr["wall_thickness_m"],
                    rr["y"][0] - rr["wall_thickness_m"],
                    rr["x"][1] + rr["wall_thickness_m"],
                    rr["y"][1] + rr["wall_thickness_m"],
                )
                for rr in rooms
                if not rr["outdoor"]
            ]
            cut += [
                (
                    rr["x"][0] - rr["margin_m"],
                    rr["y"][0] - rr["margin_m"],
                    rr["x"][1] + rr["margin_m"],
                    rr["y"][1] + rr["margin_m"],
                )
                for rr in rooms[:k]
                if rr["outdoor"]
            ]  # earlier grounds win where margins overlap
            for cx0, cy0, cx1, cy1 in _rect_minus((x0 - m, y0 - m, x1 + m, y1 + m), cut):
                slab([cx0, cy0, fz - FLOOR_THICKNESS_M], [cx1, cy1, fz], top=floor, dedup=False)
            continue
        t = r["wall_thickness_m"]
        # interior slab with the room's floor; the strips under the walls and thresholds in stone, so
        # that two rooms' overlapping strips never show two different materials
        slab([x0, y0, fz - FLOOR_THICKNESS_M], [x1, y1, fz], top=floor, dedup=False)
        strips_lo = [[x0 - t, y0 - t], [x0 - t, y1], [x0 - t, y0], [x1, y0]]
        strips_hi = [[x1 + t, y0], [x1 + t, y1 + t], [x0, y1], [x1 + t, y1]]
        for slo, shi in zip(strips_lo, strips_hi):
            slab(slo + [fz - FLOOR_THICKNESS_M], shi + [fz])
        if r["ceiling"] == "flat":
            slab([x0 - t, y0 - t, fz + h], [x1 + t, y1 + t, fz + h + CEILING_THICKNESS_M], bottom=(MAT["ceiling"], k))
        elif r["ceiling"] == "vault":
            v, f = _vault(r)
            mesh.add(v, f, MAT["ceiling"], k)

    # -- columns ------------------------------------------------------------------------------------
    for k, r in enumerate(rooms):
        for cx, cy in r["columns"]:
            z0 = r["floor_z"]
            z1 = (
                z0 + OUTDOOR_COLUMN_HEIGHT_M
                if r["outdoor"]
                else (_ceiling_z(r, cx, cy) + (0.05 if r["ceiling"] != "none" else 0.0))
            )
            v, f = _cylinder([cx, cy, z0], [cx, cy, z1], COLUMN_RADIUS_M)
            mesh.add(v, f, MAT["column"], k)
            obst_circles.append((cx, cy, COLUMN_RADIUS_M))
            plan["columns"].append((cx, cy, COLUMN_RADIUS_M))

    # -- occluders ----------------------------------------------------------------------------------
    chandeliers = []
    for i, o in enumerate(_list(spec.get("occluders"), f"{path}.occluders")):
        occ = _occluder_spec(o, f"{path}.occluders[{i}]")
        obst = {"rects": obst_rects, "circles": obst_circles}
        _add_occluder(
            mesh,
            occ,
            f"{path}.occluders[{i}]",
            rooms,
            params,
            obst,
            plan,
            chandeliers,
            np.random.default_rng([seed, 5, i]),
        )

    # -- markers ------------------------------------------------------------------------------------
    markers = []
    for i, mk in enumerate(_list(spec.get("markers"), f"{path}.markers")):
        p = f"{path}.markers[{i}]"
        _mapping(mk, p, ("id", "at", "normal", "radius_m"), ("id", "at", "normal"))
        if not isinstance(mk["id"], str):
            _fail(f"{p}.id", "expected a string")
        at = np.array(_vec(mk["at"], 3, f"{p}.at", "[x, y, z]"))
        nrm = np.array(_vec(mk["normal"], 3, f"{p}.normal", "[nx, ny, nz]"))
        if np.linalg.norm(nrm) < 1e-9:
            _fail(f"{p}.normal", "expected a non-zero vector")
        nrm /= np.linalg.norm(nrm)
        radius = _num(mk.get("radius_m", 0.05), f"{p}.radius_m", positive=True)
        centre = at + MARKER_OFFSET_M * nrm
        params.append({"kind": "marker", "id": mk["id"]})
        v, f = _disc(centre, nrm, radius)
        mesh.add(v, f, MAT["marker"], len(params) - 1)
        markers.append({"id": mk["id"], "centre": centre.tolist(), "normal": nrm.tolist(), "radius_m": radius})

    v, f, mat, own = mesh.arrays()
    facts = {
        "rooms": [
            {
                "id": r["id"],
                "x": list(r["x"]),
                "y": list(r["y"]),
                "floor_z": r["floor_z"],
                "height_m": r["height_m"],
                "top_m": r["top_m"],
                "outdoor": r["outdoor"],
                "ceiling": r["ceiling"],
                "floor": r["floor"],
                "walls": r["walls"],
                "wall_thickness_m": r["wall_thickness_m"],
                "margin_m": r["margin_m"],
                "columns": [list(c) for c in r["columns"]],
            }
            for r in rooms
        ],
        "doors": doors,
        "windows": [w["centre"] for w in window_openings],
        "window_openings": window_openings,
        "chandeliers": chandeliers,
        "markers": markers,
        "thinnest_wall_m": thinnest if math.isfinite(thinnest) else None,
        "objects": [],
        "room_specs": rooms,
    }
    obstacles = {
        "rects": np.array(obst_rects, float).reshape(-1, 6),
        "circles": np.array(obst_circles, float).reshape(-1, 3),
    }
    return Scene(v, f, mat, own, params, seed, facts, obstacles, plan)


def _along_box(axis, a0, a1, d0, d1, z0, z1):
    """Box from along-wall [a0, a1], across [d0, d1], height [z0, z1]."""
    if axis == 0:
        return np.array([a0, d0, z0]), np.array([a1, d1, z1])
    return np.array([d0, a0, z0]), np.array([d1, a1, z1])


def _rect(lo, hi):
    return ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, 1.0, 0.0)


def _rects_touch(lo, hi, room, m):
    return (
        room["x"][0] - m <= hi[0] + 1e-9
        and room["x"][1] + m >= lo[0] - 1e-9
        and room["y"][0] - m <= hi[1] + 1e-9
        and room["y"][1] + m >= lo[1] - 1e-9
    )


def _inside_footprint(room, pts):
    t = room["wall_thickness_m"]
    return bool(
        np.any(
            (pts[:, 0] > room["x"][0] - t)
            & (pts[:, 0] < room["x"][1] + t)
            & (pts[:, 1] > room["y"][0] - t)
            & (pts[:, 1] < room["y"][1] + t)
        )
    )


def _face_materials(rooms, wall_mat, lo, hi):
    """Per face of wall pieces (M boxes): the wall material of the room the face looks into, stone
    (owner -1) where it looks into no room (jambs, tops, exterior faces). Decided by geometry alone,
    so coincident faces of two rooms' pieces get the same material and owner."""
    M_ = len(lo)
    centre = (lo + hi) / 2
    tests = np.repeat(centre[:, None, :2], 6, axis=1).copy()
    for face in range(4):  # -x +x -y +y; the horizontal faces look into no room
        axis, side = divmod(face, 2)
        tests[:, face, axis] = (hi if side else lo)[:, axis] + (1e-3 if side else -1e-3)
    room = _facing(rooms, tests.reshape(-1, 2)).reshape(M_, 6)
    room[:, 4:] = -1
    mats = np.full((M_, 6), MAT["stone"], np.int32)
    for k in np.unique(room[room >= 0]):
        mats[room == k] = wall_mat[int(k)]
    return mats, room.astype(np.int32)


def _rect_minus(rect, cuts):
    """Rectangle minus rectangles, as a list of rectangles (grid decomposition, row-merged)."""
    x0, y0, x1, y1 = rect
    xs = sorted({x0, x1, *[min(max(c[i], x0), x1) for c in cuts for i in (0, 2)]})
    ys = sorted({y0, y1, *[min(max(c[i], y0), y1) for c in cuts for i in (1, 3)]})
    out = []
    for ya, yb in zip(ys[:-1], ys[1:]):
        run = None
        for xa, xb in zip(xs[:-1], xs[1:]):
            mx, my = (xa + xb) / 2, (ya + yb) / 2
            blocked = any(c[0] < mx < c[2] and c[1] < my < c[3] for c in cuts)
            if not blocked and xb - xa > 1e-9 and yb - ya > 1e-9:
                run = [run[0], xb] if run else [xa, xb]
            else:
                if run:
                    out.append((run[0], ya, run[1], yb))
                run = None
        if run:
            out.append((run[0], ya, run[1], yb))
    return out


def _vault(room):
    """Barrel vault over the interior, springing at height_m, half-circle across the short side; it
    reaches half a wall thickness into the end walls so that no seam opens at the lunettes."""
    ax = room["vault_axis"]
    R = room["vault_rise"]
    t = room["wall_thickness_m"]
    (a0, a1), (c0, c1) = (room["x"], room["y"]) if ax == 0 else (room["y"], room["x"])
    th = np.linspace(0.0, np.pi, VAULT_SEGMENTS + 1)
    c = (c0 + c1) / 2 - R * np.cos(th)
    z = room["floor_z"] + room["height_m"] + R * np.sin(th)
    n = len(th)
    along = np.concatenate([np.full(n, a0 - t / 2), np.full(n, a1 + t / 2)])
    across = np.concatenate([c, c])
    zz = np.concatenate([z, z])
    v = np.stack([along, across, zz], 1) if ax == 0 else np.stack([across, along, zz], 1)
    k = np.arange(VAULT_SEGMENTS)
    f = np.concatenate([np.stack([k, n + k, n + k + 1], 1), np.stack([k, n + k + 1, k + 1], 1)])
    return v, f


def _floor_under(rooms, x, y, path):
    k = _room_at(rooms, x, y)
    if k < 0:
        _fail(f"{path}.at", "not inside any room")
    return k, rooms[k]["floor_z"]


def _add_tripod(mesh, head, floor_z, rng, own, obst, plan, spread=0.35, mat=MAT["metal"]):
    """Three legs (r 15 mm) from ``head`` to the floor at ``spread`` around it, random yaw."""
    yaw = rng.uniform(0, 2 * np.pi)
    for j in range(3):
        a = yaw + j * 2 * np.pi / 3
        foot = [head[0] + spread * math.cos(a), head[1] + spread * math.sin(a), floor_z]
        v, f = _cylinder(head, foot, 0.015, 8)
        mesh.add(v, f, mat, own)
    obst["circles"].append((head[0], head[1], spread))
    plan["object_circles"].append((head[0], head[1], spread))


def _add_occluder(mesh, occ, path, rooms, params, obst, plan, chandeliers, rng):
    kind, at, size = occ["type"], occ["at"], occ["size"]
    yaw = math.radians(occ["yaw_deg"])
    k, fz = _floor_under(rooms, at[0], at[1], path)
    params.append({"kind": kind, "room": k})
    own = len(params) - 1
    if kind == "tripod":
        z_head = fz + 1.4
        _add_tripod(mesh, [at[0], at[1], z_head], fz, rng, own, obst, plan)
        mesh.oriented_box(
            yaw_matrix(at[0], at[1], z_head, rng.uniform(0, 2 * np.pi)),
            [-0.075, -0.075, 0.0],
            [0.075, 0.075, 0.12],
            MAT["metal"],
            own,
        )
    elif kind == "chandelier":
        c = np.array(at, float)
        r = rooms[k]
        top = _ceiling_z(r, c[0], c[1]) + (0.05 if r["ceiling"] != "none" else 0.0)
        if top <= c[2] + 0.05:
            _fail(f"{path}.at", "chandelier at or above the ceiling")
        v, f = _torus(c, 0.5, 0.02)
        mesh.add(v, f, MAT["metal"], own)
        v, f = _cylinder(c - [0, 0, 0.15], [c[0], c[1], top], 0.015, 12)  # the rod, with a drop below the ring
        mesh.add(v, f, MAT["metal"], own)
        a0 = rng.uniform(0, 2 * np.pi)
        for j in range(6):  # arms to the ring and a candle on each
            a = a0 + j * np.pi / 3
            rim = c + [0.5 * math.cos(a), 0.5 * math.sin(a), 0.0]
            v, f = _cylinder(c, rim, 0.008, 8)
            mesh.add(v, f, MAT["metal"], own)
            v, f = _cylinder(rim + [0, 0, 0.02], rim + [0, 0, 0.14], 0.015, 10)
            mesh.add(v, f, MAT["marble"], own)
        chandeliers.append(c.tolist())
    elif kind in ("cabinet", "statue"):
        sx, sy, sz = size
        T = yaw_matrix(at[0], at[1], fz, yaw)
        if kind == "cabinet":
            mesh.oriented_box(T, [-sx / 2, -sy / 2, 0], [sx / 2, sy / 2, sz], MAT["wood"], own)
        else:
            plinth = 0.4 * sz
            mesh.oriented_box(T, [-sx / 2, -sy / 2, 0], [sx / 2, sy / 2, plinth], MAT["stone"], own)
            rb = 0.3 * min(sx, sy)
            v, f = _cylinder([at[0], at[1], fz + plinth], [at[0], at[1], fz + 0.86 * sz], rb, 16)
            mesh.add(v, f, MAT["marble"], own)
            v, f = _cylinder([at[0], at[1], fz + 0.86 * sz], [at[0], at[1], fz + sz], 0.45 * rb, 12)
            mesh.add(v, f, MAT["marble"], own)
        c, s = math.cos(yaw), math.sin(yaw)
        obst["rects"].append((at[0], at[1], sx / 2, sy / 2, c, s))
        corners = np.array([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
        plan["objects"].append((corners @ np.array([[c, s], [-s, c]]) + at[:2]).tolist())


def _add_chessboard(mesh, b, params, rooms, obst, plan, rng):
    T = b["T_site_board"]
    s, m, th = b["square_m"], b["margin_m"], b["thickness_m"]
    params.append(
        {"kind": "chessboard", "T_board_site": np.linalg.inv(T), "cols": b["cols"], "rows": b["rows"], "square_m": s}
    )
    own = len(params) - 1
    mats = [MAT["board"]] * 5 + [MAT["chessboard"]]
    mesh.oriented_box(T, [-s - m, -s - m, -th], [b["cols"] * s + m, b["rows"] * s + m, 0.0], mats, own)
    # mount: an arm out of the back, a post down, a tripod to the floor
    back = _transform(T, np.array([[(b["cols"] - 1) * s / 2, (b["rows"] - 1) * s / 2, -th]]))[0]
    stub = back - _arm_length(T, b, back) * T[:3, 2]
    v, f = _cylinder(back, stub, 0.015, 8)
    mesh.add(v, f, MAT["metal"], own)
    k = _room_at(rooms, stub[0], stub[1])
    fz = rooms[k]["floor_z"] if k >= 0 else 0.0
    if stub[2] - fz > 0.3:
        head = np.array([stub[0], stub[1], fz + min(1.0, 0.7 * (stub[2] - fz))])
        v, f = _cylinder(stub, head, 0.015, 8)
        mesh.add(v, f, MAT["metal"], own)
    else:
        head = stub
    _add_tripod(mesh, head, fz, rng, own, obst, plan)


BOARD_ARM_M = 0.06  # the mount's arm behind an upright board
BOARD_POST_CLEARANCE_M = 0.02  # the post stays this far behind a tilted board's back


def _arm_length(T, b, back) -> float:
    """Length of the arm from the board's back centre (along -z of the board) to the vertical post, so that
    the post clears the board down to the board's lowest point. A board facing downwards leans its lower
    half back over the post: with a 6 cm arm the post came through the face of a 40-degree tilted board
    (the demo's board_00.jpg), covering two corners."""
    s, m, th = b["square_m"], b["margin_m"], b["thickness_m"]
    corners = np.array([[x, y, z] for x in (-s - m, b["cols"] * s + m) for y in (-s - m, b["rows"] * s + m) for z in (-th, 0.0)])
    z_low = _transform(T, corners)[:, 2].min()
    nz = float(T[2, 2])  # the up component of the board's front normal
    if nz >= 0:  # facing level or up: going down the post moves away from the board
        return BOARD_ARM_M
    # The post point at height z lies L (1 - nz^2) + (back_z - z) nz behind the back face (the arm leaves it
    # along -n, the post drops along -up); at the board's lowest point that must be the clearance.
    need = (BOARD_POST_CLEARANCE_M - nz * (back[2] - z_low)) / max(1.0 - nz * nz, 1e-3)
    return max(BOARD_ARM_M, need)


# ---------------------------------------------------------------------------------------------------
# materials: f(scene, points (n,3), triangle normals (n,3), owners (n,)) -> (reflectance, rgb float 0-255)
def _shade(base, refl, ref0):
    return np.asarray(base, np.float32)[None, :] * np.clip(refl / ref0, 0.3, 1.25)[:, None]


# mosaic tesserae classes, dark to bright: colour follows reflectance
_TESSERA_REFL = np.array([0.10, 0.22, 0.36, 0.52, 0.78], np.float32)
_TESSERA_RGB = np.array([[45, 42, 40], [105, 112, 95], [168, 80, 50], [208, 158, 78], [238, 232, 218]], np.float32)
_TESSERA_CUTS = np.array([0.40, 0.47, 0.53, 0.60], np.float32)
TESSERA_M = 0.025


def _mosaic_motifs(room, seed):
    """Large motifs of one room's pavement, drawn from the seed and the room id: rings, emblems,
    a frame, meander bands with irregular steps and chirped wave bands."""
    rng = np.random.default_rng([seed, 11, zlib.crc32(room["id"].encode())])
    (x0, x1), (y0, y1) = room["x"], room["y"]
    short = min(x1 - x0, y1 - y0)
    mot = {"rings": [], "discs": [], "frame": None, "meanders": [], "waves": []}
    for _ in range(rng.integers(2, 6)):
        R = rng.uniform(0.3, max(0.35, min(1.6, short / 2)))
        mot["rings"].append(
            (rng.uniform(x0, x1), rng.uniform(y0, y1), R, rng.uniform(0.04, 0.14), int(rng.choice([0, 4, 2])))
        )
    for _ in range(rng.integers(1, 4)):
        mot["discs"].append(
            (rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(0.1, 0.3), int(rng.choice([0, 4, 3])))
        )
    if rng.random() < 0.8 and short > 1.5:
        mot["frame"] = (rng.uniform(0.25, 0.5), rng.uniform(0.06, 0.15), int(rng.choice([0, 2])))
    for _ in range(rng.integers(0, 3)):
        axis = int(rng.integers(2))
        lo, hi = (y0, y1) if axis == 0 else (x0, x1)
        mot["meanders"].append((axis, rng.uniform(lo, hi), rng.uniform(0.15, 0.3), int(rng.integers(1 << 30))))
    for _ in range(rng.integers(0, 3)):
        axis = int(rng.integers(2))
        lo, hi = (y0, y1) if axis == 0 else (x0, x1)
        mot["waves"].append(
            (
                axis,
                rng.uniform(lo, hi),
                rng.uniform(0.1, 0.4),
                rng.uniform(0.6, 2.0),
                rng.uniform(0, 2 * np.pi),
                rng.uniform(-0.08, 0.08),
                rng.uniform(0.04, 0.1),
            )
        )
    return mot


MOSAIC_NOISE = ((0.05, 0.1, 0.2, 0.4), (0.32, 0.22, 0.14, 0.09), 2.2)  # over tessera centres: scales (m), weights, contrast


def _mat_mosaic(sc, p, n, own):
    """The mosaic floors (compiled loops kernels.mosaic_centres and mosaic_paint; the bits of
    _mat_mosaic_numpy, which documents them)."""
    salt = _salt(sc.seed, "mosaic")
    x, y = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    cx, cy = np.empty(len(x)), np.empty(len(x))
    kernels.mosaic_centres(x, y, salt, TESSERA_M, cx, cy)
    scales, weights, contrast = MOSAIC_NOISE
    noise = _fbm(cx, cy, scales, weights, salt ^ 0x77, contrast=contrast)
    motifs, motif_start = _motif_table(sc)
    refl, rgb = np.empty(len(x), np.float32), np.empty((len(x), 3), np.float32)
    kernels.mosaic_paint(x, y, cx, cy, noise, _c_writable(np.asarray(own, np.int32)), salt, TESSERA_M, motifs, motif_start,
                 _TESSERA_CUTS, _TESSERA_REFL, _TESSERA_RGB, refl, rgb)  # fmt: skip
    return refl, rgb


def _motif_table(sc):
    """The pavements' motifs as rows for kernels.mosaic_paint: (m, 8) float64 (kind 0 ring, 1 disc, 2 frame,
    3 meander, 4 wave, then its parameters) and the rows of owner k at start[k]:start[k + 1], each owner's
    in the order _apply_motifs applies them. Built once per scene."""
    table = getattr(sc, "_motifs", None)
    if table is None:
        rows, start = [], [0]
        for prm in sc._params:
            mot = prm.get("motifs")
            if mot is not None:
                rows += [(0, x0, y0, R, w, c, 0, 0) for x0, y0, R, w, c in mot["rings"]]
                rows += [(1, x0, y0, R, c, 0, 0, 0) for x0, y0, R, c in mot["discs"]]
                if mot["frame"] is not None:
                    d0, w, c = mot["frame"]
                    rows.append((2, d0, w, c, prm["x"][0], prm["x"][1], prm["y"][0], prm["y"][1]))
                rows += [(3, axis, q0, w, salt, 0, 0, 0) for axis, q0, w, salt in mot["meanders"]]
                rows += [(4, *wave) for wave in mot["waves"]]
            start.append(len(rows))
        table = sc._motifs = (np.array(rows, np.float64).reshape(-1, 8), np.array(start, np.int64))
    return table


def _mat_mosaic_numpy(sc, p, n, own):
    """The numpy reference of _mat_mosaic: 2.5 cm tesserae in rows with a random shift per row, five
    classes from dark to bright (colour follows reflectance) drawn from a per-tessera value and an fBm over
    the tessera centres, each room's motifs on top, 1.5 mm mortar joints."""
    salt = _salt(sc.seed, "mosaic")
    x, y = p[:, 0], p[:, 1]
    # tesserae in rows with a random shift per row, so grout lines do not form a periodic lattice
    gy = y / TESSERA_M
    row = np.floor(gy).astype(np.int64)
    shift = _rand2(row, 0, salt ^ 0x51)
    gx = x / TESSERA_M + shift
    col = np.floor(gx).astype(np.int64)
    fx, fy = gx - col, gy - row
    cx = (col + 0.5 - shift) * TESSERA_M
    cy = (row + 0.5) * TESSERA_M
    tess = _rand2(col, row, salt)
    jitter = _rand2(col, row, salt ^ 0xA5A5)
    scales, weights, contrast = MOSAIC_NOISE
    v = 0.35 * tess + 0.65 * _fbm(cx, cy, scales, weights, salt ^ 0x77, contrast=contrast)
    cls = np.searchsorted(_TESSERA_CUTS, v).astype(np.int64)
    for k, prm in enumerate(sc._params):
        if "motifs" not in prm:
            continue
        sel = np.flatnonzero(own == k)
        if not len(sel):
            continue
        cls[sel] = _apply_motifs(prm, cx[sel], cy[sel], cls[sel], sc.seed)
    refl = _TESSERA_REFL[cls] + (jitter - 0.5) * np.float32(0.06)
    rgb = _TESSERA_RGB[cls] * (np.float32(0.92) + np.float32(0.16) * jitter)[:, None]
    grout = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy)) < 0.06  # ~1.5 mm mortar joints
    refl = np.where(grout, np.float32(0.3), refl)
    rgb[grout] = (150, 140, 125)
    return refl, rgb


def _apply_motifs(prm, cx, cy, cls, seed):
    mot = prm["motifs"]
    for x0, y0, R, w, c in mot["rings"]:
        d = np.hypot(cx - x0, cy - y0)
        cls = np.where(np.abs(d - R) < w / 2, c, cls)
    for x0, y0, R, c in mot["discs"]:
        d = np.hypot(cx - x0, cy - y0)
        cls = np.where(d < R, np.where(d < 0.45 * R, 4 - c // 2, c), cls)
    if mot["frame"] is not None:
        d0, w, c = mot["frame"]
        (x0, x1), (y0, y1) = prm["x"], prm["y"]
        e = np.minimum(np.minimum(cx - x0, x1 - cx), np.minimum(cy - y0, y1 - cy))
        cls = np.where(np.abs(e - d0) < w / 2, c, cls)
    for axis, q0, w, salt in mot["meanders"]:
        along, across = (cx, cy) if axis == 0 else (cy, cx)
        q = (across - q0) / w + 0.5
        inband = (q >= 0) & (q < 1)
        step = np.floor(along / 0.1).astype(np.int64)
        bit = (_hash(step, 0, salt) & _U(1)).astype(bool)
        black = (q < 0.12) | (q > 0.88) | ((q > 0.25) & (q < 0.75) & ((q > 0.5) ^ bit))
        cls = np.where(inband, np.where(black, 0, 4), cls)
    for axis, q0, amp, lam, phi, chirp, w in mot["waves"]:
        along, across = (cx, cy) if axis == 0 else (cy, cx)
        centre = q0 + amp * np.sin(2 * np.pi * along / lam + phi + chirp * along * along)
        cls = np.where(np.abs(across - centre) < w / 2, 2, cls)
    return cls


_FRESCO_RGB = np.array(
    [[150, 38, 32], [196, 146, 62], [72, 112, 78], [52, 82, 132], [36, 30, 30], [226, 214, 188]], np.float32
)
FRESCO_PANEL_M = 2.2


def _fresco_panels(sc, k, key, salt):
    """What is constant on one panel (``k`` along the wall face ``key``): an elementwise function of (k, key)."""
    pan = {}
    hk = _hash(k, key, salt ^ 0x1234)
    pan["base"] = _FRESCO_RGB[(hk & _U(3)).astype(np.int64)]
    pan["border"] = np.where((hk >> _U(8)) & _U(1), 5, 4)
    ztop = np.maximum(sc._own_height[key // 8 - 1] - 0.5, 1.6)  # key // 8 - 1: the owner
    pan["ztop"] = ztop
    # figures: two ellipses (filled or rings) per panel
    for j in range(2):
        h1 = _hash(k * 2 + j, key, salt ^ (0x9E37 + j))
        h2 = _mix(h1 ^ _U(0x5BD1E995))
        h3 = _mix(h2 ^ _U(0x27D4EB2F))
        pan[f"lc{j}"] = 0.4 + _unit(h1) * (FRESCO_PANEL_M - 0.8)
        pan[f"zc{j}"] = 1.2 + _unit(h2) * np.maximum(ztop - 1.5, 0.1)
        pan[f"a{j}"] = 0.08 + 0.3 * _unit(h3)
        pan[f"b{j}"] = 0.08 + 0.3 * _unit(_mix(h3 ^ _U(0x165667B1)))
        pan[f"ring{j}"] = (h3 & _U(1)).astype(bool)
        pan[f"paint{j}"] = ((h3 >> _U(4)) % _U(6)).astype(np.int64)
    return pan


FRESCO_MOTTLE = ((0.05, 0.15, 0.5), (0.4, 0.35, 0.25), 2.0)  # the lime's noise: scales (m), weights, contrast


def _mat_fresco(sc, p, n, own):
    salt = _salt(sc.seed, "fresco")
    u, z, ax, side = _plane_coords(p, n)
    z = z - sc._own_floor[own]
    # one key per wall face: owner room, axis and side, so that opposite walls differ
    key = (own.astype(np.int64) + 1) * 8 + ax * 2 + side
    rgb, mottle = _fresco_paint(sc, u, z, key, salt)
    # reflectance 0.3-0.7 from the paint's lightness and the mottle
    lum = (rgb @ np.float32([0.3, 0.59, 0.11])) / np.float32(255)
    refl = np.float32(0.3) + np.float32(0.4) * np.clip(0.55 * lum + 0.45 * mottle + 0.1, 0, 1)
    rgb *= (np.float32(0.85) + np.float32(0.3) * mottle)[:, None]
    return refl, rgb


def _fresco_paint(sc, u, z, key, salt):
    """The paint (rgb float32 before the lime's shading) and the lime's mottle in [0, 1] at wall points
    (u along the wall, z above the room's floor, float32; key: the wall face): the compiled loop
    kernels.fresco_paint, which gives the bits of _fresco_paint_numpy."""
    scales, weights, contrast = FRESCO_MOTTLE
    mottle = _fbm(u, z, scales, weights, salt ^ 0x2222, contrast=contrast)
    rgb = np.empty((len(u), 3), np.float32)
    kernels.fresco_paint(np.ascontiguousarray(u, np.float32), np.ascontiguousarray(z, np.float32), np.ascontiguousarray(key, np.int64),
                 mottle, sc._own_height, salt, _FRESCO_RGB, rgb)  # fmt: skip
    return rgb, mottle


def _fresco_paint_numpy(sc, u, z, key, salt):
    """The numpy reference of _fresco_paint (same bits; the specification of the paint): panels 2.2 m wide
    with a base colour, two figures (ellipses, filled or rings), a frame and a dark rule between panels;
    a marbled dado below 0.9 m, an ochre frieze with rosettes under the ceiling."""
    off = _on_lattice(lambda kk, one: _rand2(kk, one, salt), key, 1) * FRESCO_PANEL_M
    gu = (u + off) / FRESCO_PANEL_M
    k = np.floor(gu).astype(np.int64)
    lu = (gu - k) * FRESCO_PANEL_M
    # the panels' values once per panel of the box (k, key) spans, gathered (same bits as per point)
    lat = _lattice(k, key)
    if lat is None:
        pan, index = _fresco_panels(sc, k, key, salt), None
    else:
        index, ks, keys = lat
        gk, gkey = np.meshgrid(ks, keys, indexing="ij")
        pan = _fresco_panels(sc, gk.ravel(), gkey.ravel(), salt)

    def at(name, sel=None):
        """A panel value at every point, or at the points ``sel`` (a boolean mask)."""
        v = pan[name]
        if index is None:
            return v if sel is None else v[sel]
        return v.take(index if sel is None else index[sel], axis=0)

    rgb = at("base")
    ztop = at("ztop")
    for j in range(2):
        e = ((lu - at(f"lc{j}")) / at(f"a{j}")) ** 2 + ((z - at(f"zc{j}")) / at(f"b{j}")) ** 2
        inside = np.where(at(f"ring{j}"), (e < 1) & (e > 0.55), e < 1)
        rgb[inside] = _FRESCO_RGB[at(f"paint{j}", inside)]
    # frame inside each panel, and a dark rule between panels
    inset = np.minimum(np.minimum(lu, FRESCO_PANEL_M - lu), np.minimum(z - 0.9, ztop - z))
    border = (inset > 0.06) & (inset < 0.095)
    rgb[border] = _FRESCO_RGB[at("border", border)]
    rgb[inset <= 0.03] = _FRESCO_RGB[4]
    # one 5-50 cm mottle field (weathered lime) serves the dado's marbling and the reflectance
    scales, weights, contrast = FRESCO_MOTTLE
    mottle = _fbm(u, z, scales, weights, salt ^ 0x2222, contrast=contrast)
    # dado: marbled dark red; frieze: ochre band with rosettes
    vein = mottle
    dado = z < 0.9
    rgb[dado] = np.float32([110, 34, 30])[None] * (0.5 + vein[dado])[:, None]
    frieze = np.flatnonzero(z > ztop)  # (the rosettes evaluated there only)
    uf = u[frieze]
    cell = np.floor(uf / 0.4).astype(np.int64)
    hr = _hash(cell, key[frieze], salt ^ 0x7777)
    rc = (cell + 0.5) * 0.4 + (_unit(hr) - 0.5) * 0.2
    rz = ztop[frieze] + 0.25
    ros = np.hypot(uf - rc, z[frieze] - rz) < 0.05 + 0.1 * _unit(_mix(hr ^ _U(99)))
    rgb[frieze] = _FRESCO_RGB[1]
    rgb[frieze[ros]] = _FRESCO_RGB[((hr[ros] >> _U(3)) % _U(5)).astype(np.int64)]
    return rgb, mottle


def _mat_stone(sc, p, n, own):
    """Ashlar: 0.64 x 0.32 m blocks, running bond shifted per course, 8 mm joints."""
    salt = _salt(sc.seed, "stone")
    u, v, _ = _uv(p, n)
    gv = v / 0.32
    course = np.floor(gv).astype(np.int64)
    gu = u / 0.64 + _rand2(course, 3, salt)
    blk = np.floor(gu).astype(np.int64)
    ju, jv = (gu - blk) * 0.64, (gv - course) * 0.32
    joint = (np.minimum(ju, 0.64 - ju) < 0.004) | (np.minimum(jv, 0.32 - jv) < 0.004)
    nz = _fbm(u, v, (0.03, 0.12), (0.6, 0.4), salt ^ 0x99)
    refl = np.float32(0.34) + np.float32(0.14) * _rand2(blk, course, salt) + np.float32(0.1) * (nz - 0.5)
    refl = np.where(joint, np.float32(0.22), refl)
    return refl, _shade([196, 184, 160], refl, 0.42)


def _mat_plain(sc, p, n, own):
    """Stone flags 0.6 m square with joints, mild noise."""
    salt = _salt(sc.seed, "plain")
    u, v, _ = _uv(p, n)
    iu, iv = np.floor(u / 0.6).astype(np.int64), np.floor(v / 0.6).astype(np.int64)
    fu, fv = u / 0.6 - iu, v / 0.6 - iv
    joint = np.minimum(np.minimum(fu, 1 - fu), np.minimum(fv, 1 - fv)) < 0.006
    nz = _fbm(u, v, (0.03, 0.1, 0.3), (0.4, 0.35, 0.25), salt ^ 0x3)
    refl = np.float32(0.36) + np.float32(0.1) * _rand2(iu, iv, salt) + np.float32(0.12) * (nz - 0.5)
    refl = np.where(joint, np.float32(0.2), refl)
    return refl, _shade([172, 166, 154], refl, 0.42)


def _mat_gravel(sc, p, n, own):
    salt = _salt(sc.seed, "gravel")
    u, v, _ = _uv(p, n)
    grain = _rand2(np.floor(u / 0.012).astype(np.int64), np.floor(v / 0.012).astype(np.int64), salt)
    nz = _fbm(u, v, (0.08, 0.5), (0.6, 0.4), salt ^ 0x5)
    refl = np.float32(0.22) + np.float32(0.22) * grain + np.float32(0.1) * (nz - 0.5)
    return refl, _shade([152, 140, 118], refl, 0.33)


def _smooth(base_refl, amp, rgb, scales=(0.05, 0.2, 0.8)):
    def f(sc, p, n, own):
        u, v, _ = _uv(p, n)
        nz = _fbm(u, v, scales, (0.4, 0.35, 0.25), _salt(sc.seed, "smooth", int(base_refl * 1000)))
        refl = np.float32(base_refl) + np.float32(amp) * (nz - 0.5)
        return refl, _shade(rgb, refl, base_refl)

    return f


def _mat_column(sc, p, n, own):
    """Veined marble (veins: thin level sets of a noise field)."""
    u, v, _ = _uv(p, n)
    nz = _fbm(u, v, (0.05, 0.2, 0.6), (0.3, 0.4, 0.3), _salt(sc.seed, "column"))
    vein = np.abs(nz - 0.5) < 0.02
    refl = np.where(vein, np.float32(0.45), np.float32(0.64) + np.float32(0.08) * (nz - 0.5))
    return refl, _shade([228, 222, 212], refl, 0.64)


def _mat_wood(sc, p, n, own):
    u, v, _ = _uv(p, n)
    nz = _fbm(u, v * 0.1, (0.02, 0.08), (0.5, 0.5), _salt(sc.seed, "wood"))  # stretched: grain runs along z
    refl = np.float32(0.2) + np.float32(0.1) * nz
    return refl, _shade([112, 72, 42], refl, 0.25)


def _mat_marker(sc, p, n, own):
    return np.full(len(p), MARKER_REFLECTANCE, np.float32), np.full((len(p), 3), 255, np.float32)


def _mat_chessboard(sc, p, n, own):
    refl = np.full(len(p), 0.85, np.float32)
    rgb = np.full((len(p), 3), 235, np.float32)
    for k in np.unique(own):
        prm = sc._params[k]
        sel = np.flatnonzero(own == k)
        q = _transform(prm["T_board_site"], p[sel])
        s = prm["square_m"]
        a = np.floor(q[:, 0] / s).astype(np.int64) + 1  # squares 0..cols along x; (0,0) spans [-s, 0]^2
        b = np.floor(q[:, 1] / s).astype(np.int64) + 1
        black = (a >= 0) & (a <= prm["cols"]) & (b >= 0) & (b <= prm["rows"]) & ((a + b) % 2 == 0)
        refl[sel[black]] = 0.05
        rgb[sel[black]] = 20
    return refl, rgb


_MATERIAL_FUNCS = {
    "mosaic": _mat_mosaic,
    "plain": _mat_plain,
    "gravel": _mat_gravel,
    "fresco": _mat_fresco,
    "plaster": _smooth(0.62, 0.12, [230, 222, 202]),
    "stone": _mat_stone,
    "ceiling": _smooth(0.7, 0.08, [238, 234, 224]),
    "column": _mat_column,
    "wood": _mat_wood,
    "metal": _smooth(0.14, 0.06, [96, 76, 44], (0.02, 0.1, 0.3)),
    "marble": _smooth(0.74, 0.06, [236, 232, 224]),
    "marker": _mat_marker,
    "chessboard": _mat_chessboard,
    "board": _smooth(0.4, 0.04, [120, 120, 120]),
    "mortar": _smooth(0.46, 0.05, [178, 170, 152], (0.01, 0.04, 0.15)),  # lime mortar: greyer, finer-grained than the fresco
}
