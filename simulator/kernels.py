"""Compiled (numba) loops of the simulator's hot path: the textures (value noise, the fresco walls' paint,
the mosaic floors), the float64 refinement of Embree's hits, and the grouping of points by material.

The numpy versions (``scene._vnoise_numpy``, ``scene._fresco_paint_numpy``, ``scene._mat_mosaic_numpy``,
``Scene._refine_numpy``) make dozens of full-length temporaries; at 1-2 M points a photo they are bound by
memory traffic (the fresco alone took a quarter of a photo's render time). These loops do the same
float32 / float64 and uint32 arithmetic in the same order, so they give the same bits (tested against
the numpy versions). Compiled on first use (about 5 s), in the parent before the simulator forks, and
cached on disk (numba's cache, invalidated when this file changes) in the user's cache folder: later
runs load them in about a second.
"""

import os
import sys
import tempfile
import zlib
from pathlib import Path

import numba
import numpy as np


def _cache_dir() -> str:
    """$NUMBA_CACHE_DIR if set, else $XDG_CACHE_HOME/scanflow/numba (~/.cache by default), else a temporary
    folder: never the source tree, which may be read-only (a container) and is not the place for binaries."""
    if numba.config.CACHE_DIR:
        return numba.config.CACHE_DIR
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    for folder in (base / "scanflow" / "numba", Path(tempfile.gettempdir()) / f"scanflow-numba-{os.getuid()}"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if os.access(folder, os.W_OK):
                return str(folder)
        except OSError:
            continue
    return ""  # nowhere to write: compiled in each run, not cached


numba.config.CACHE_DIR = _cache_dir()
_CACHE = bool(numba.config.CACHE_DIR)
CACHED = _CACHE  # compiled loops persist on disk (simulate.compile_in_background relies on it)


def compiled_stamp() -> Path:
    """A file in numba's cache folder that says every loop of this kernels.py (its path, size and time, as
    numba keys its cache) has been compiled there by this numba and Python."""
    st = os.stat(__file__)
    where = zlib.crc32(os.path.abspath(__file__).encode())
    key = f"{where:08x}-{st.st_size}-{st.st_mtime_ns}-{numba.__version__}-{sys.version_info[0]}.{sys.version_info[1]}"
    return Path(numba.config.CACHE_DIR) / f"scanflow-kernels-{key}.compiled"


def mark_compiled() -> None:
    """Write compiled_stamp() once the loops are compiled (or loaded) in the cache; best effort."""
    if CACHED:
        try:
            compiled_stamp().touch()
        except OSError:
            pass

_M32 = np.uint64(0xFFFFFFFF)  # numba widens uint32 products to 64 bits: mask back to uint32 wrap-around
_P1, _P2 = np.uint64(0x9E3779B1), np.uint64(0x85EBCA77)


@numba.njit(inline="always")
def _mix(h):
    """lowbias32, as scene._mix."""
    h = h ^ (h >> np.uint64(16))
    h = (h * np.uint64(0x7FEB352D)) & _M32
    h = h ^ (h >> np.uint64(15))
    h = (h * np.uint64(0x846CA68B)) & _M32
    return h ^ (h >> np.uint64(16))


@numba.njit(inline="always")
def _corner(hx, ry):
    """The lattice value at a corner from its column hash and row term, as scene._corner."""
    h = hx ^ ry
    h = (h * np.uint64(0x2C1B3C6D)) & _M32
    h = h ^ (h >> np.uint64(15))
    h = (h * np.uint64(0x297A2D39)) & _M32
    return np.float32(h) * np.float32(2.0**-32)


@numba.njit(inline="always")
def _vnoise_at(x, y, c, s, ox, oy, salt):
    """Value noise at (x, y) in lattice units after rotation (c, s) and shift (ox, oy); float32."""
    gx = c * x - s * y + ox
    gy = s * x + c * y + oy
    fx = np.floor(gx)
    fy = np.floor(gy)
    tx = np.float32(gx - fx)
    ty = np.float32(gy - fy)
    bx = (np.uint64(np.int64(fx)) & _M32) * _P1 & _M32
    hx0 = _mix(bx ^ salt)
    hx1 = _mix(((bx + _P1) & _M32) ^ salt)
    ry0 = (np.uint64(np.int64(fy)) & _M32) * _P2 & _M32
    ry1 = (ry0 + _P2) & _M32
    v00, v10 = _corner(hx0, ry0), _corner(hx1, ry0)
    v01, v11 = _corner(hx0, ry1), _corner(hx1, ry1)
    sx = tx * tx * (np.float32(3) - np.float32(2) * tx)
    sy = ty * ty * (np.float32(3) - np.float32(2) * ty)
    a0 = v00 + sx * (v10 - v00)
    a1 = v01 + sx * (v11 - v01)
    return a0 + sy * (a1 - a0)


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def vnoise_add(x, y, c, s, ox, oy, salt, weight, out):
    """out += weight * value noise at (x, y) in lattice units after rotation (c, s) and shift (ox, oy);
    c, s, ox, oy have the dtype of x and y (as numpy's weak Python scalars), the rest is float32."""
    salt = np.uint64(salt)
    for i in range(x.size):
        out[i] += weight * _vnoise_at(x[i], y[i], c, s, ox, oy, salt)


@numba.njit
def _hash(ix, iy, salt):
    """scene._hash of two int64 lattice coordinates (they wrap to uint32) and a uint64 salt."""
    h = _mix(((np.uint64(ix) & _M32) * _P1 & _M32) ^ salt)
    return _mix(h ^ ((np.uint64(iy) & _M32) * _P2 & _M32))


@numba.njit
def _unit(h):
    """uint32 (held in uint64) -> float32 in [0, 1), as scene._unit."""
    return np.float32(h >> np.uint64(8)) * np.float32(2.0**-24)


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def fresco_paint(u, z, key, mottle, own_height, salt, palette, rgb):
    """The fresco walls' paint before the lime's shading, as scene._fresco_paint_numpy (which documents it):
    ``rgb`` (n, 3) float32 is written. u, z: float32 wall coordinates (z above the room's floor); key: int64
    wall-face keys; mottle: the lime's float32 noise (vectorised passes of vnoise_add, which this scalar loop
    is not); own_height: float32 room height per owner (key // 8 - 1). Constants and float types follow the
    numpy version's promotions exactly."""
    f32 = np.float32
    salt = np.uint64(salt)
    s_off, s_pan, s_ros = salt, salt ^ np.uint64(0x1234), salt ^ np.uint64(0x7777)
    panel = f32(2.2)
    # What is constant on a wall face, a panel or a rosette cell is computed when the point's face, panel
    # or cell differs from the previous point's: a photo's points come in image order, so that is rare.
    lc, zc, a, b = np.empty(2, f32), np.empty(2, f32), np.empty(2, f32), np.empty(2, f32)
    ring, paint = np.empty(2, np.bool_), np.empty(2, np.int64)
    face, off = np.int64(-1), f32(0.0)
    pan_k, pan_face, hk, ztop = np.int64(0), np.int64(-1), np.uint64(0), f32(0.0)
    cell_k, cell_face, rc, radius, ros_c = np.int64(0), np.int64(-1), 0.0, f32(0.0), np.int64(0)
    for i in range(u.size):
        ui, zi, ki = u[i], z[i], key[i]
        # the panel along the wall face (float32), the point's place in it (float64: float32 - int64)
        if ki != face:
            face, off = ki, _unit(_hash(ki, 1, s_off)) * panel
        gu = (ui + off) / panel
        k = np.int64(np.floor(gu))
        lu = (np.float64(gu) - np.float64(k)) * 2.2
        if k != pan_k or ki != pan_face:
            pan_k, pan_face = k, ki
            hk = _hash(k, ki, s_pan)
            ztop = max(own_height[ki // 8 - 1] - f32(0.5), f32(1.6))
            for j in range(2):
                h1 = _hash(k * 2 + j, ki, salt ^ np.uint64(0x9E37 + j))
                h2 = _mix(h1 ^ np.uint64(0x5BD1E995))
                h3 = _mix(h2 ^ np.uint64(0x27D4EB2F))
                lc[j] = f32(0.4) + _unit(h1) * f32(1.4)
                zc[j] = f32(1.2) + _unit(h2) * max(ztop - f32(1.5), f32(0.1))
                a[j] = f32(0.08) + f32(0.3) * _unit(h3)
                b[j] = f32(0.08) + f32(0.3) * _unit(_mix(h3 ^ np.uint64(0x165667B1)))
                ring[j] = (h3 & np.uint64(1)) != 0
                paint[j] = np.int64((h3 >> np.uint64(4)) % np.uint64(6))
        c = np.int64(hk & np.uint64(3))
        for j in range(2):  # the panel's two figures: ellipses, filled or rings
            du = (lu - np.float64(lc[j])) / np.float64(a[j])
            dz = (zi - zc[j]) / b[j]
            e = du * du + np.float64(dz * dz)
            if e < 1.0 and (e > 0.55 or not ring[j]):
                c = paint[j]
        inset = min(min(lu, 2.2 - lu), np.float64(min(zi - f32(0.9), ztop - zi)))
        if inset > 0.06 and inset < 0.095:
            c = 5 if (hk >> np.uint64(8)) & np.uint64(1) else 4
        if inset <= 0.03:
            c = 4
        if zi > ztop:  # frieze: an ochre band with rosettes
            c = 1
            cell = np.int64(np.floor(ui / f32(0.4)))
            if cell != cell_k or ki != cell_face:
                cell_k, cell_face = cell, ki
                hr = _hash(cell, ki, s_ros)
                rc = (np.float64(cell) + 0.5) * 0.4 + np.float64((_unit(hr) - f32(0.5)) * f32(0.2))
                radius = f32(0.05) + f32(0.1) * _unit(_mix(hr ^ np.uint64(99)))
                ros_c = np.int64((hr >> np.uint64(3)) % np.uint64(5))
            if np.hypot(np.float64(ui) - rc, np.float64(zi - (ztop + f32(0.25)))) < np.float64(radius):
                c = ros_c
        if zi < f32(0.9):  # dado: marbled dark red
            w = f32(0.5) + mottle[i]
            rgb[i, 0], rgb[i, 1], rgb[i, 2] = f32(110.0) * w, f32(34.0) * w, f32(30.0) * w
        else:
            rgb[i, 0], rgb[i, 1], rgb[i, 2] = palette[c, 0], palette[c, 1], palette[c, 2]


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE, error_model="numpy")
def refine_hits(t_hit, prim_hit, origins, dirs, normals, plane, t, prim, normal):
    """Embree's float32 hits to scene.Hits, as Scene._refine_numpy (which documents it): ``t`` float64
    ranges recomputed on the hit triangle's plane, ``prim`` int64 (-1 on a miss), ``normal`` facing the
    origin (0 on a miss). origins: (1, 3) for one origin of every ray, else (n, 3)."""
    one = origins.shape[0] == 1
    for i in range(dirs.shape[0]):
        ti = np.float64(t_hit[i])
        if not np.isfinite(ti):
            t[i], prim[i] = np.inf, -1
            normal[i, 0], normal[i, 1], normal[i, 2] = 0.0, 0.0, 0.0
            continue
        p = np.int64(prim_hit[i])
        o = 0 if one else i
        n0, n1, n2 = normals[p, 0], normals[p, 1], normals[p, 2]
        # dot products summed as (x0 y0 + x2 y2) + x1 y1, as scene._dot3 (and as np.einsum on contiguous rows)
        den = (n0 * dirs[i, 0] + n2 * dirs[i, 2]) + n1 * dirs[i, 1]
        tr = (plane[p] - ((n0 * origins[o, 0] + n2 * origins[o, 2]) + n1 * origins[o, 1])) / den
        # grazing rays (and any disagreement with Embree) keep Embree's float32 range
        t[i] = tr if (abs(den) > 1e-7) and (abs(tr - ti) < 1e-3 + 1e-4 * ti) else ti
        prim[i] = p
        if den > 0:
            n0, n1, n2 = -n0, -n1, -n2
        normal[i, 0], normal[i, 1], normal[i, 2] = n0, n1, n2


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def points_along(origin, dirs, t, out):
    """out (n, 3) float32 = origin + dirs * t, computed in float64 as numpy would (dirs * t, then + origin)."""
    for i in range(dirs.shape[0]):
        for j in range(3):
            out[i, j] = np.float32(origin[j] + dirs[i, j] * t[i])


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def group_by_material(prim, material, counts, order):
    """A stable counting sort of the points by their triangle's material (prim -1: left out): ``order``
    (the points of material 0, then 1, ...; length the number of valid points) and ``counts`` per material
    are written. The order np.argsort(kind="stable") gives."""
    counts[:] = 0
    for i in range(prim.size):
        if prim[i] >= 0:
            counts[material[prim[i]]] += 1
    start = np.empty(counts.size, np.int64)
    s = 0
    for m in range(counts.size):
        start[m] = s
        s += counts[m]
    for i in range(prim.size):
        if prim[i] >= 0:
            m = material[prim[i]]
            order[start[m]] = i
            start[m] += 1


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def gather_rows(src, index, out):
    """out[k] = src[index[k]] for (n, c) arrays (np.take along axis 0, without its temporaries)."""
    for k in range(index.size):
        for j in range(src.shape[1]):
            out[k, j] = src[index[k], j]


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def scatter_rows(src, index, out):
    """out[index[k]] = src[k] for (n, c) arrays (fancy-index assignment, without its temporaries)."""
    for k in range(index.size):
        for j in range(src.shape[1]):
            out[index[k], j] = src[k, j]


@numba.njit(inline="always")
def _tessera(xi, yi, salt_row, tessera):
    """A floor point's tessera (side ``tessera`` m), as scene._mat_mosaic: its row and column, the row's shift
    (float32), the point's place in the tessera (fx, fy: float64, as numpy's float32 - int64)."""
    gy = yi / np.float32(tessera)
    row = np.int64(np.floor(gy))
    shift = _unit(_hash(row, 0, salt_row))
    gx = xi / np.float32(tessera) + shift
    col = np.int64(np.floor(gx))
    return row, col, shift, np.float64(gx) - np.float64(col), np.float64(gy) - np.float64(row)


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def mosaic_centres(x, y, salt, tessera, cx, cy):
    """The centre (float64) of each floor point's tessera (side ``tessera`` m), as scene._mat_mosaic."""
    salt_row = np.uint64(salt) ^ np.uint64(0x51)
    for i in range(x.size):
        row, col, shift, _, _ = _tessera(x[i], y[i], salt_row, tessera)
        cx[i] = (np.float64(col) + 0.5 - np.float64(shift)) * tessera
        cy[i] = (np.float64(row) + 0.5) * tessera


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def mosaic_paint(x, y, cx, cy, noise, own, salt, tessera, motifs, motif_start, cuts, class_refl, class_rgb, refl, rgb):
    """The mosaic floors, as scene._mat_mosaic and scene._apply_motifs (which document them): ``refl``
    (float32) and ``rgb`` ((n, 3) float32) are written. x, y: float32 floor points; cx, cy: their
    tesserae's centres (mosaic_centres); noise: the fBm at the centres (float32); own: the owner room;
    motifs: (m, 8) float64 rows (kind, then its parameters; scene._motif_table), those of owner k at
    motif_start[k]:motif_start[k + 1], in the order numpy applies them."""
    f32 = np.float32
    salt = np.uint64(salt)
    salt_row, salt_jitter = salt ^ np.uint64(0x51), salt ^ np.uint64(0xA5A5)
    # Everything but the mortar joint is a function of the tessera (its centre, the point's room): kept from
    # the previous point while that is the same tessera (a photo's points come in image order, ~10 a tessera).
    last_row, last_col, last_own = np.int64(0), np.int64(0), np.int32(-2)
    base, shade, cls = f32(0.0), f32(0.0), np.int64(0)
    for i in range(x.size):
        row, col, _, fx, fy = _tessera(x[i], y[i], salt_row, tessera)
        k = own[i]
        if row != last_row or col != last_col or k != last_own:
            last_row, last_col, last_own = row, col, k
            cls = _tessera_class(row, col, k, cx[i], cy[i], noise[i], salt, motifs, motif_start, cuts)
            jitter = _unit(_hash(col, row, salt_jitter))
            base = class_refl[cls] + (jitter - f32(0.5)) * f32(0.06)
            shade = f32(0.92) + f32(0.16) * jitter
        if min(min(fx, 1 - fx), min(fy, 1 - fy)) < 0.06:  # ~1.5 mm mortar joints
            refl[i] = f32(0.3)
            rgb[i, 0], rgb[i, 1], rgb[i, 2] = f32(150.0), f32(140.0), f32(125.0)
        else:
            refl[i] = base
            rgb[i, 0], rgb[i, 1], rgb[i, 2] = class_rgb[cls, 0] * shade, class_rgb[cls, 1] * shade, class_rgb[cls, 2] * shade


@numba.njit(boundscheck=False, nogil=True)
def _tessera_class(row, col, k, px, py, noise, salt, motifs, motif_start, cuts):
    """The class (0 dark .. 4 bright) of the tessera (row, col) of owner k, centred at (px, py)."""
    v = np.float32(0.35) * _unit(_hash(col, row, salt)) + np.float32(0.65) * noise
    cls = 0
    while cls < cuts.size and cuts[cls] < v:  # np.searchsorted(cuts, v), side "left"
        cls += 1
    if k < 0 or k + 1 >= motif_start.size:
        return np.int64(cls)
    for m in range(motif_start[k], motif_start[k + 1]):
        kind = motifs[m, 0]
        if kind == 0:  # ring: x0, y0, R, w, class
            if abs(np.hypot(px - motifs[m, 1], py - motifs[m, 2]) - motifs[m, 3]) < motifs[m, 4] / 2:
                cls = np.int64(motifs[m, 5])
        elif kind == 1:  # disc: x0, y0, R, class (its centre brighter)
            d = np.hypot(px - motifs[m, 1], py - motifs[m, 2])
            if d < motifs[m, 3]:
                c = np.int64(motifs[m, 4])
                cls = 4 - c // 2 if d < 0.45 * motifs[m, 3] else c
        elif kind == 2:  # frame: inset, width, class, room x0, x1, y0, y1
            e = min(min(px - motifs[m, 4], motifs[m, 5] - px), min(py - motifs[m, 6], motifs[m, 7] - py))
            if abs(e - motifs[m, 1]) < motifs[m, 2] / 2:
                cls = np.int64(motifs[m, 3])
        elif kind == 3:  # meander band: axis, q0, width, salt
            along, across = (px, py) if motifs[m, 1] == 0 else (py, px)
            q = (across - motifs[m, 2]) / motifs[m, 3] + 0.5
            if q >= 0 and q < 1:
                step = np.int64(np.floor(along / 0.1))
                bit = (_hash(step, 0, np.uint64(np.int64(motifs[m, 4]))) & np.uint64(1)) != 0
                black = (q < 0.12) or (q > 0.88) or ((q > 0.25) and (q < 0.75) and ((q > 0.5) != bit))
                cls = 0 if black else 4
        else:  # wave band: axis, q0, amplitude, wavelength, phase, chirp, width
            along, across = (px, py) if motifs[m, 1] == 0 else (py, px)
            arg = 2 * np.pi * along / motifs[m, 4] + motifs[m, 5] + motifs[m, 6] * along * along
            if abs(across - (motifs[m, 2] + motifs[m, 3] * np.sin(arg))) < motifs[m, 7] / 2:
                cls = 2
    return np.int64(cls)


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def grid_from_samples(
    width, rows, keep0, keep1, ring, origin, dirs, c_t, c_prim, c_normal, group, normals, plane, edge_n, edge_c, margin,
    t, prim, normal, todo,
):
    """The first hits of an image block's rows keep0 to keep1 from the hits of the block's even rows' even
    columns (Scene.cast_grid documents the rule). ``dirs`` (rows * width, 3) the block's rays, row-major,
    from one ``origin``; c_* the hits of the samples, (ceil(rows / 2) * ceil(width / 2)) row-major. Writes
    t, prim, normal ((keep1 - keep0) * width) of every kept pixel it can decide and returns how many it
    wrote into ``todo``, as indices into the block: the pixels to cast for real."""
    hc, wc = (rows + 1) // 2, (width + 1) // 2
    # per sample: its surface (-1: a miss), and whether every sample within ``ring`` of it is on that surface
    # (-1 where that window leaves the block); a pixel's window is the union of its block corners' windows
    g = np.empty(hc * wc, np.int64)
    for s in range(hc * wc):
        g[s] = group[c_prim[s]] if c_prim[s] >= 0 else -1
    uniform = np.full(hc * wc, -1, np.int64)
    for a in range(ring, hc - ring):
        for b in range(ring, wc - ring):
            gs = g[a * wc + b]
            if gs < 0:
                continue
            same = True
            for a2 in range(a - ring, a + ring + 1):
                for b2 in range(b - ring, b + ring + 1):
                    if g[a2 * wc + b2] != gs:
                        same = False
                        break
                if not same:
                    break
            if same:
                uniform[a * wc + b] = gs
    n_todo = 0
    for r in range(keep0, keep1):
        r0, odd_r = r // 2, r % 2
        for c in range(width):
            i = r * width + c  # in the block (dirs, todo)
            j = i - keep0 * width  # in the kept rows (t, prim, normal)
            c0, odd_c = c // 2, c % 2
            if odd_r == 0 and odd_c == 0:  # a sample
                s = r0 * wc + c0
                t[j], prim[j] = c_t[s], c_prim[s]
                normal[j, 0], normal[j, 1], normal[j, 2] = c_normal[s, 0], c_normal[s, 1], c_normal[s, 2]
                continue
            found = False
            if r0 + odd_r < hc and c0 + odd_c < wc:
                s0 = r0 * wc + c0
                gs = uniform[s0]
                if gs >= 0 and uniform[s0 + odd_c] == gs and uniform[s0 + odd_r * wc] == gs and uniform[s0 + odd_r * wc + odd_c] == gs:
                    d0, d1, d2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
                    # the triangles of the pixel's block corners, in turn: the first that holds the ray
                    for k in range(4):
                        p = c_prim[s0 + (k >> 1) * odd_r * wc + (k & 1) * odd_c]
                        n0, n1, n2 = normals[p, 0], normals[p, 1], normals[p, 2]
                        den = (n0 * d0 + n2 * d2) + n1 * d1  # summed as refine_hits
                        if abs(den) < 1e-3:  # grazing (the whole surface): left to Embree
                            break
                        tr = (plane[p] - ((n0 * origin[0] + n2 * origin[2]) + n1 * origin[1])) / den
                        if not tr > 0:
                            break
                        x0, x1, x2 = origin[0] + tr * d0, origin[1] + tr * d1, origin[2] + tr * d2
                        inside = True
                        for e in range(3):
                            if edge_n[p, e, 0] * x0 + edge_n[p, e, 1] * x1 + edge_n[p, e, 2] * x2 - edge_c[p, e] < margin:
                                inside = False
                                break
                        if inside:
                            found = True
                            t[j], prim[j] = tr, p
                            if den > 0:
                                n0, n1, n2 = -n0, -n1, -n2
                            normal[j, 0], normal[j, 1], normal[j, 2] = n0, n1, n2
                            break
            if not found:
                todo[n_todo] = i
                n_todo += 1
    return n_todo


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def add_noise_to_uint8(values, draws, table, out):
    """out = clip(rint(values + table[draws]), 0, 255) as uint8 (rint: half to even, as np.rint)."""
    for i in range(values.shape[0]):
        v = np.rint(values[i] + table[draws[i]])
        out[i] = np.uint8(min(max(v, np.float32(0.0)), np.float32(255.0)))


@numba.njit(boundscheck=False, nogil=True, cache=_CACHE)
def plane_coords(p, n, u, v, ax, side):
    """scene._uv_numpy in one pass: ax = argmax |n| (the first of equal components), (u, v) = p without
    that axis (x dropped: y, z; y dropped: x, z; z dropped: x, y), side = n[ax] > 0."""
    for i in range(p.shape[0]):
        k, m = 0, abs(n[i, 0])
        if abs(n[i, 1]) > m:
            k, m = 1, abs(n[i, 1])
        if abs(n[i, 2]) > m:
            k = 2
        ax[i] = k
        u[i] = p[i, 1] if k == 0 else p[i, 0]
        v[i] = p[i, 1] if k == 2 else p[i, 2]
        side[i] = n[i, k] > 0
