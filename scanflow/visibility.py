"""Occlusion tests for colouring a scan from photos taken near the scanner (a camera on its head).

A scan point P is *hidden* from a camera centre C when something of the scan lies on the segment
from P to C. Two implementations take the same decisions from the same inputs (the colour stage's
``method``):

- "kdtree", :func:`hidden_by_points`: the point-to-segment test of the issue. P is hidden when a
  scan point O lies near the segment: its squared distance to the line,
  ``|P-O|^2 - ((P-O).(P-C))^2 / |P-C|^2``, is below ``t^2``, its foot on the ray lies between C and
  P, and more than a margin before P (P's own surface neighbours are not occluders). The threshold
  is the scanner's point spacing at the range where the ray passes: ``t = alpha * f``, ``f`` the
  distance from C to O's foot on the ray, ``alpha`` an angle (the scan's angular step times a
  factor): the volume searched around a segment is a thin cone with its apex at C. The spatial
  index is a camera-centred angular voxel grid (a flat k-d partition of directions from C): cells
  are pyramids with apex C, ``atan(alpha)`` wide, so a segment to C lies in one column of cells
  and only the 3 x 3 columns around it can hold an occluder. Each cell keeps its nearest point; a
  target whose 3 x 3 neighbourhood holds nothing nearer than P (less the margin) is decided without
  looking at a single point (about 95 % of them); the others are checked exactly, pair by pair,
  vectorised. The decisions equal brute force over all points (tests/stages/test_colour.py).
- "embree", :class:`SurfaceScene`: a triangle surface built from the scan itself (its organised
  grid: two triangles per cell of four neighbouring returns; an unorganised cloud: a Delaunay
  triangulation of the directions) in Open3D's Embree ``RaycastingScene``; P is hidden when the ray
  from C towards P meets a triangle more than the margin before P. A triangle that bridges a range
  jump (an occluder's silhouette and the wall behind it) is not surface: it becomes a *fin* at the
  occluder's range, one cell wide (:meth:`ScanSurface.mesh`), as the point test's cone reaches one
  step beyond the occluder's last return.

The margin along the ray (:func:`along_ray_margins`) grows at grazing incidence: on a surface seen at
a grazing angle beta the surface's own points within the cone reach ``alpha |P-C| / (tan beta +
alpha)`` before P, so a fixed margin would let floors seen from afar hide themselves.

Frames: the scan's points in the scanner frame (the scanner at the origin, metres);
:func:`hidden_by_points` takes vectors from C in the camera frame (OpenCV: x right, y down, z
forward; only the orientation of its grid depends on it).
"""

from __future__ import annotations

import numpy as np

NORMALS_CHUNK = 1_000_000  # points whose normals are computed at once (10 M at once: 1 GB of temporaries)

# -- properties of the scan ---------------------------------------------------------------------


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between unit vectors, accurate for small angles."""
    return 2.0 * np.arcsin(np.clip(np.linalg.norm(u - v, axis=-1) / 2.0, 0.0, 1.0))


def _unit(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.linalg.norm(xyz, axis=1)
    return xyz / np.where(r > 0, r, 1.0)[:, None], r


class ScanSurface:
    """What both tests need from one scan: ranges, the angular step, the grid, normals, a surface.

    ``xyz`` in the scanner frame (the scanner at the origin); ``row``/``column`` its grid or None (an
    unorganised cloud). ``spacing_rad``: the scanner's angular step (None: measured, see
    :meth:`measure_spacing`). ``min_grazing_deg``: a surface seen at a smaller angle is not trusted
    as one. Two neighbours an angle theta apart whose ranges differ by more than a surface at that
    angle allows (``r tan(theta) / tan(min_grazing)``; ``max_jump`` for theta = the spacing) lie on
    two surfaces (a silhouette); the same angle caps the grazing margin.
    """

    def __init__(
        self,
        xyz,
        row=None,
        column=None,
        spacing_rad: float | None = None,
        min_grazing_deg: float = 1.0,
    ):
        self.xyz = np.asarray(xyz, dtype=float)
        self.range = np.linalg.norm(self.xyz, axis=1)
        self.min_grazing_deg = float(min_grazing_deg)
        self.row = None if row is None else np.asarray(row, dtype=np.int64)
        self.column = None if column is None else np.asarray(column, dtype=np.int64)
        self.index = None
        if self.row is not None and self.column is not None:
            self.index = np.full((int(self.row.max()) + 1, int(self.column.max()) + 1), -1, dtype=np.int64)
            self.index[self.row, self.column] = np.arange(len(self.xyz))
        self.spacing = float(spacing_rad) if spacing_rad else self.measure_spacing()
        if not (np.isfinite(self.spacing) and self.spacing > 0):
            raise ValueError(f"angular spacing must be positive, got {self.spacing}")
        self.max_jump = float(np.tan(self.spacing) / np.tan(np.radians(self.min_grazing_deg)))
        self.wrap = self._wraps() if self.index is not None else False
        self._delaunay = None
        self._vertex_normals = None

    # -- the scanner's sampling ------------------------------------------------------------------

    def _pairs(self, axis: int, sample: int):
        """Up to ``sample`` pairs of grid neighbours along ``axis`` (1: columns), as index arrays."""
        idx = self.index
        a, b = (idx[:, :-1], idx[:, 1:]) if axis == 1 else (idx[:-1, :], idx[1:, :])
        ok = np.flatnonzero(((a >= 0) & (b >= 0)).ravel())
        if ok.size > sample:
            ok = ok[np.linspace(0, ok.size - 1, sample).astype(np.int64)]
        return a.ravel()[ok], b.ravel()[ok]

    def measure_spacing(self, sample: int = 100_000) -> float:
        """The scanner's angular step (radians): median angle between neighbouring returns.

        With a grid, the larger of the medians along rows and along columns; without one, the median
        angle to the nearest other direction (for a multi-beam lidar: its horizontal step).
        """
        xyz, r = self.xyz, np.maximum(self.range, 1e-12)
        if self.index is not None:
            medians = []
            for axis in (0, 1):
                a, b = self._pairs(axis, sample)
                if a.size >= 10:
                    ang = _angle(xyz[a] / r[a, None], xyz[b] / r[b, None])
                    ang = ang[ang > 0]
                    if ang.size:
                        medians.append(float(np.median(ang)))
            if medians:
                return max(medians)
        from scipy.spatial import cKDTree

        u = xyz / r[:, None]
        pick = np.linspace(0, len(u) - 1, min(sample, len(u))).astype(np.int64)
        dist, _ = cKDTree(u).query(u[pick], k=2, workers=-1)
        chord = dist[:, 1]
        chord = chord[np.isfinite(chord) & (chord > 0)]
        if chord.size == 0:
            raise ValueError("cannot measure the angular spacing: all points lie in one direction")
        return float(np.median(2.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0))))

    def _wraps(self) -> bool:
        """True when the grid's last column neighbours its first (a full 360 degree sweep)."""
        a, b = self.index[:, -1], self.index[:, 0]
        ok = (a >= 0) & (b >= 0)
        if self.index.shape[1] < 3 or ok.sum() < 3:
            return False
        u, _ = _unit(self.xyz[np.concatenate([a[ok], b[ok]])])
        n = int(ok.sum())
        return bool(np.median(_angle(u[:n], u[n:])) < 1.5 * self.spacing)

    # -- normals ---------------------------------------------------------------------------------

    def normals(self, which: np.ndarray) -> np.ndarray:
        """Unit normals (len(which), 3) facing the scanner.

        Grid: along each grid axis the one-sided difference to the neighbour with the smaller range
        step (P's own surface, not the silhouette beside it); an axis without a neighbour within
        ``max_jump`` makes the normal the reverse viewing ray (frontal). Unorganised: the mean normal
        of the surface triangles around the point (the Delaunay surface of :meth:`mesh`; a k-nearest
        PCA fails on a multi-beam lidar, whose nearest neighbours all lie on one beam's line).
        """
        which = np.asarray(which, dtype=np.int64)
        if which.size > NORMALS_CHUNK:  # each normal is its own point's: chunks bound the temporaries
            return np.concatenate([self.normals(which[s : s + NORMALS_CHUNK]) for s in range(0, which.size, NORMALS_CHUNK)])
        p_xyz = self.xyz[which]
        u = p_xyz / np.maximum(self.range[which], 1e-12)[:, None]
        if self.index is None:
            n = self._mesh_normals()[which]
        else:
            rows, cols = self.index.shape
            rw, cl = self.row[which], self.column[which]
            r_p = self.range[which]
            axes = []
            for axis in (1, 0):
                best = np.zeros_like(p_xyz)
                best_jump = np.full(which.size, np.inf)
                for step in (1, -1):
                    if axis == 1:
                        c2 = cl + step
                        c2 = c2 % cols if self.wrap else c2
                        ok = (c2 >= 0) & (c2 < cols)
                        q = np.full(which.size, -1, dtype=np.int64)
                        q[ok] = self.index[rw[ok], c2[ok]]
                    else:
                        r2 = rw + step
                        ok = (r2 >= 0) & (r2 < rows)
                        q = np.full(which.size, -1, dtype=np.int64)
                        q[ok] = self.index[r2[ok], cl[ok]]
                    has = q >= 0
                    jump = np.full(which.size, np.inf)
                    jump[has] = np.abs(self.range[q[has]] - r_p[has]) / np.maximum(r_p[has], 1e-12)
                    better = has & (jump < best_jump) & (jump <= self.max_jump)
                    best[better] = (self.xyz[q[better]] - p_xyz[better]) * step
                    best_jump[better] = jump[better]
                axes.append((best, np.isfinite(best_jump)))
            (d_col, ok_col), (d_row, ok_row) = axes
            n = np.cross(d_col, d_row)
            length = np.linalg.norm(n, axis=1)
            good = ok_col & ok_row & (length > 0)
            n = np.where(good[:, None], n / np.where(good, length, 1.0)[:, None], -u)
        flip = np.einsum("ij,ij->i", n, u) > 0
        n[flip] *= -1.0
        return n

    # -- the surface -----------------------------------------------------------------------------

    def mesh(self, near: np.ndarray | None = None, fin: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (V, 3) and triangles (T, 3) of the scan's surface, near the points flagged ``near``.

        Grid: two triangles per cell of four neighbouring returns (split along the diagonal through
        the nearest corner; one where a corner has no return); unorganised: Delaunay over the directions (see
        :func:`delaunay_triangles`). A triangle with a corner much farther than its nearest corner
        (:meth:`_far_corners`) bridges a silhouette: it is not a surface. It becomes a *fin*: its far
        corners are moved to the near corner's range, along their own scanner rays (``fin`` = 1) or
        along directions ``fin`` of the way from the near corner's to theirs, so that the occluder's
        outline reaches the next return, between which and the last the true silhouette lies (the
        point test's cone reaches as far); thin structures one return wide (tripod legs) become
        strips instead of vanishing.
        """
        n = len(self.xyz)
        near = np.ones(n, dtype=bool) if near is None else np.asarray(near, dtype=bool)
        if self.index is not None:
            tri = self._grid_triangles(near)
        else:
            tri = self._all_delaunay()
            tri = tri[near[tri].any(axis=1)]
        if tri.size == 0:
            return self.xyz[:0], tri.reshape(0, 3)
        far = self._far_corners(tri)
        jump = far.any(axis=1)
        vertices = [self.xyz]
        triangles = [tri[~jump]]
        fins = tri[jump]
        if fins.size and fin > 0:
            rr = self.range[fins]
            k_near = rr.argmin(axis=1)
            nearest = fins[np.arange(len(fins)), k_near]
            near_r = rr[np.arange(len(fins)), k_near][:, None]
            u_near = self.xyz[nearest] / np.maximum(near_r, 1e-12)
            pts = self.xyz[fins]  # (F, 3, 3)
            u = pts / np.maximum(rr, 1e-12)[:, :, None]
            u_fin = u_near[:, None, :] + fin * (u - u_near[:, None, :])
            u_fin /= np.linalg.norm(u_fin, axis=2, keepdims=True)
            moved = np.where(far[jump][:, :, None], u_fin * near_r[:, :, None], pts)
            vertices.append(moved.reshape(-1, 3))
            triangles.append(n + np.arange(3 * len(fins)).reshape(-1, 3))
        return np.concatenate(vertices), np.concatenate(triangles)

    def _far_corners(self, tri: np.ndarray) -> np.ndarray:
        """(T, 3) bool: corners farther than the triangle's nearest corner by more than a surface at
        ``min_grazing_deg`` would put them: ``r - r_near > r_near tan(angle between them) / tan(min_grazing)``
        (the angle at least the spacing). A triangle with a far corner bridges a silhouette."""
        far = np.zeros(tri.shape, dtype=bool)
        if tri.size == 0:
            return far
        rr = self.range[tri]
        r_near = rr.min(axis=1)
        # The angle is at least the spacing, so only triangles beyond max_jump can have a far corner.
        maybe = np.flatnonzero(rr.max(axis=1) > r_near * (1.0 + self.max_jump))
        if maybe.size == 0:
            return far
        t, rr, r_near = tri[maybe], rr[maybe], r_near[maybe]
        near_idx = t[np.arange(len(t)), rr.argmin(axis=1)]
        u = self.xyz[t] / np.maximum(rr, 1e-12)[:, :, None]
        u_near = self.xyz[near_idx] / np.maximum(r_near, 1e-12)[:, None]
        ang = np.maximum(_angle(u, u_near[:, None, :]), self.spacing)
        allowed = r_near[:, None] * np.tan(np.minimum(ang, 1.0)) / np.tan(np.radians(self.min_grazing_deg))
        far[maybe] = rr - r_near[:, None] > allowed
        return far

    def _all_delaunay(self) -> np.ndarray:
        if self._delaunay is None:
            self._delaunay = delaunay_triangles(self.xyz, self.spacing, max_edge_steps=12.0)
        return self._delaunay

    def _mesh_normals(self) -> np.ndarray:
        """Per point: the area-weighted mean normal of its triangles without a range jump, facing the
        scanner; the reverse viewing ray where it has none."""
        if self._vertex_normals is None:
            tri = self._all_delaunay()
            tri = tri[~self._far_corners(tri).any(axis=1)]
            p = self.xyz
            u = p / np.maximum(self.range, 1e-12)[:, None]
            acc = np.zeros_like(p)
            if tri.size:
                fn = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])  # |fn| = 2 area
                centre = p[tri].mean(axis=1)
                fn[np.einsum("ij,ij->i", fn, centre) > 0] *= -1.0  # every face towards the scanner
                for j in range(3):
                    for c in range(3):
                        acc[:, c] += np.bincount(tri[:, j], weights=fn[:, c], minlength=len(p))
            length = np.linalg.norm(acc, axis=1)
            good = length > 0
            normals = -u
            normals[good] = acc[good] / length[good, None]
            self._vertex_normals = normals
        return self._vertex_normals

    def _grid_triangles(self, near: np.ndarray) -> np.ndarray:
        index = np.concatenate([self.index, self.index[:, :1]], axis=1) if self.wrap else self.index
        flag = np.zeros(index.shape, dtype=bool)
        flag[self.row[near], self.column[near]] = True
        if self.wrap:
            flag[:, -1] = flag[:, 0]
        cell = flag[:-1, :-1] | flag[:-1, 1:] | flag[1:, :-1] | flag[1:, 1:]
        a, b = index[:-1, :-1][cell], index[:-1, 1:][cell]
        c, d = index[1:, :-1][cell], index[1:, 1:][cell]
        full = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
        af, bf, cf, df = a[full], b[full], c[full], d[full]
        # Each full cell is split along the diagonal through its nearest corner: where the cell
        # bridges a silhouette both halves then hold an occluder's corner and become fins, so that
        # the fins cover every cell around an occluder's return (a thin leg one return wide too).
        r = self.range
        near_ad = np.minimum(r[af], r[df]) <= np.minimum(r[bf], r[cf])
        s = near_ad
        tris = [
            np.column_stack([af[s], bf[s], df[s]]),
            np.column_stack([af[s], df[s], cf[s]]),
            np.column_stack([af[~s], bf[~s], cf[~s]]),
            np.column_stack([bf[~s], df[~s], cf[~s]]),
        ]
        three = ((a >= 0).astype(np.int8) + (b >= 0) + (c >= 0) + (d >= 0)) == 3
        if three.any():
            quad = np.column_stack([a, b, d, c])[three]  # around the cell: dropping one corner keeps the order
            tris.append(quad[quad >= 0].reshape(-1, 3))
        return np.concatenate(tris)


def delaunay_triangles(xyz: np.ndarray, spacing: float, max_edge_steps: float = 12.0) -> np.ndarray:
    """Triangles (indices into ``xyz``) of an unorganised single-viewpoint cloud: Delaunay over
    (azimuth cos(elevation), elevation), without triangles whose edges span more than
    ``max_edge_steps`` times the angular ``spacing`` (holes, sky). The seam at azimuth +-180 deg is
    left open (a gap one step wide).
    """
    from scipy.spatial import Delaunay

    u, _ = _unit(np.asarray(xyz, dtype=float))
    az = np.arctan2(u[:, 1], u[:, 0])
    el = np.arcsin(np.clip(u[:, 2], -1.0, 1.0))
    plane = np.column_stack([az * np.cos(el), el])
    _, first = np.unique(np.round(plane / (spacing * 1e-3)), axis=0, return_index=True)  # Qhull dislikes duplicates
    keep = np.sort(first)
    if keep.size < 3:
        return np.zeros((0, 3), dtype=np.int64)
    tri = keep[Delaunay(plane[keep]).simplices]
    uu = u[tri]
    edge = np.maximum.reduce([_angle(uu[:, 0], uu[:, 1]), _angle(uu[:, 1], uu[:, 2]), _angle(uu[:, 2], uu[:, 0])])
    return tri[edge <= max_edge_steps * spacing].astype(np.int64)


def along_ray_margins(
    points: np.ndarray, normals: np.ndarray, C: np.ndarray, alpha: float, margin_m: float, min_grazing_deg: float = 1.0
) -> np.ndarray:
    """Per target: how far before P (along the ray to C) an occluder must lie to count (metres).

    ``margin_m`` (range noise) plus the reach of P's own surface into the search cone at its grazing
    angle beta (angle between the ray and the surface, from the normal; at least ``min_grazing_deg``):
    ``2 alpha |P-C| / (tan beta + alpha)``.
    """
    v = np.asarray(C, dtype=float) - np.asarray(points, dtype=float)
    rho = np.linalg.norm(v, axis=1)
    cos_inc = np.abs(np.einsum("ij,ij->i", normals, v)) / np.maximum(rho, 1e-12)  # = sin(beta)
    sin_b = np.clip(cos_inc, np.sin(np.radians(min_grazing_deg)), 1.0)
    tan_b = sin_b / np.sqrt(np.maximum(1.0 - sin_b * sin_b, 1e-12))
    return margin_m + 2.0 * alpha * rho / (tan_b + alpha)


# -- (a) the point-to-segment test with an angular voxel grid ---------------------------------------


def hidden_by_points(
    v: np.ndarray, targets: np.ndarray, margins: np.ndarray, alpha: float, stats: dict | None = None
) -> np.ndarray:
    """Which targets are hidden by a point near their segment to the camera centre.

    ``v`` (M, 3): vectors from the camera centre C to every point that may hide a target, in the
    camera frame (the targets are among them: ``targets`` indexes ``v``); ``margins`` per target;
    ``alpha``: t = alpha * (distance from C to O's foot on the ray). Returns (len(targets),) bool.
    """
    v = np.asarray(v, dtype=float)
    targets = np.asarray(targets, dtype=np.int64)
    hidden = np.zeros(targets.size, dtype=bool)
    if targets.size == 0:
        return hidden
    rho = np.sqrt(np.einsum("ij,ij->i", v, v))
    rho_safe = np.maximum(rho, 1e-12)
    a = np.arctan2(v[:, 0], v[:, 2])
    e = np.arcsin(np.clip(v[:, 1] / rho_safe, -1.0, 1.0))
    cone = float(np.arctan(alpha)) * 1.02  # half-angle of the search cone, with slack for rounding
    at, et = a[targets], e[targets]
    a_lo, a_hi = at.min() - 2 * cone, at.max() + 2 * cone
    e_lo, e_hi = et.min() - 2 * cone, et.max() + 2 * cone
    e_max = min(max(abs(e_lo), abs(e_hi)), np.radians(85.0))
    da, de = cone / np.cos(e_max) * 1.02, cone
    band = np.flatnonzero((a >= a_lo) & (a <= a_hi) & (e >= e_lo) & (e <= e_hi) & (rho > 0))
    # Cells may be larger than the cone (the 3 x 3 neighbourhood still covers it): keep the grid
    # no larger than a few cells per point, for very fine scans.
    cells = ((a_hi - a_lo) / da + 1) * ((e_hi - e_lo) / de + 1)
    grow = max(1.0, float(np.sqrt(cells / max(4.0 * band.size, 1e6))))
    da, de = da * grow, de * grow
    na = int((a_hi - a_lo) / da) + 1
    ne = int((e_hi - e_lo) / de) + 1
    ia = ((a[band] - a_lo) / da).astype(np.int64)
    ie = ((e[band] - e_lo) / de).astype(np.int64)
    cell = ie * na + ia
    order = np.argsort(cell, kind="stable")
    cell_sorted = cell[order]
    members = band[order]  # indices into v, grouped by cell
    starts = np.searchsorted(cell_sorted, np.arange(na * ne + 1))
    # Nearest point of every cell, then of every 3 x 3 neighbourhood.
    cell_min = np.full(na * ne, np.inf)
    nonempty = np.flatnonzero(starts[1:] > starts[:-1])
    if nonempty.size:
        cell_min[nonempty] = np.minimum.reduceat(rho[members], starts[nonempty])
    grid = np.pad(cell_min.reshape(ne, na), 1, constant_values=np.inf)
    nbr = grid[1:-1, 1:-1].copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                np.minimum(nbr, grid[1 + dy : 1 + dy + ne, 1 + dx : 1 + dx + na], out=nbr)
    t_ia = ((at - a_lo) / da).astype(np.int64)
    t_ie = ((et - e_lo) / de).astype(np.int64)
    rho_t = rho[targets]
    reach = rho_t - margins  # an occluder's foot must lie closer to C than this
    # O hides P only if f = (O-C).d_P < reach, and f >= |O-C| cos(cone): skip when no O is near enough.
    cand = np.flatnonzero(nbr[t_ie, t_ia] < reach / np.cos(cone))
    if stats is not None:
        stats["targets"] = stats.get("targets", 0) + int(targets.size)
        stats["exact_checked"] = stats.get("exact_checked", 0) + int(cand.size)
    if cand.size == 0:
        return hidden
    d_p = v[targets[cand]] / rho_safe[targets[cand], None]
    reach_c = reach[cand]
    c_ia, c_ie = t_ia[cand], t_ie[cand]
    hit = np.zeros(cand.size, dtype=bool)
    pairs = 0
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            y, x = c_ie + dy, c_ia + dx
            inside = np.flatnonzero((y >= 0) & (y < ne) & (x >= 0) & (x < na) & ~hit)
            if inside.size == 0:
                continue
            nc = y[inside] * na + x[inside]
            s0, s1 = starts[nc], starts[nc + 1]
            counts = s1 - s0
            total = int(counts.sum())
            if total == 0:
                continue
            pairs += total
            owner = np.repeat(inside, counts)  # index into cand
            ramp = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
            occ = members[np.repeat(s0, counts) + ramp]
            vo = v[occ]
            dp = d_p[owner]
            f = np.einsum("ij,ij->i", vo, dp)
            perp2 = np.einsum("ij,ij->i", vo, vo) - f * f
            ok = (f > 0.0) & (f < reach_c[owner]) & (perp2 < (alpha * f) ** 2)
            if ok.any():
                hit[np.unique(owner[ok])] = True
    if stats is not None:
        stats["pairs_checked"] = stats.get("pairs_checked", 0) + pairs
    hidden[cand] = hit
    return hidden


# -- (b) Embree against a surface built from the scan ------------------------------------------------


class SurfaceScene:
    """Open3D Embree scene of a triangle surface; :meth:`hidden` casts from C towards each target."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, threads: int = 0):
        import open3d as o3d

        self.threads = int(threads)
        self.triangles = int(len(triangles))
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=self.threads)
        if self.triangles:
            tri = np.asarray(triangles, dtype=np.int64)
            used = np.zeros(len(vertices), dtype=bool)
            used[tri.ravel()] = True
            remap = np.cumsum(used) - 1  # compact the vertex array without sorting
            self._scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(np.asarray(vertices)[used], dtype=np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(remap[tri], dtype=np.uint32)),
            )
        # Embree builds its BVH on the first query: do it now, so that building is timed as building.
        self._query(np.zeros((1, 6), dtype=np.float32))

    def _query(self, rays: np.ndarray) -> np.ndarray:
        import open3d as o3d

        if self.triangles == 0:
            return np.zeros(len(rays), dtype=bool)
        out = self._scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0, nthreads=self.threads)
        return out.numpy().astype(bool)

    def hidden(self, C: np.ndarray, points: np.ndarray, margins: np.ndarray) -> np.ndarray:
        """(M,) bool: a triangle lies on the ray from C towards each point, more than its margin before it.

        ``C``: one camera centre (3,) or one per point (M, 3).
        """
        points = np.asarray(points, dtype=float)
        C = np.broadcast_to(np.asarray(C, dtype=float), points.shape)
        vec = points - C
        rho = np.sqrt(np.einsum("ij,ij->i", vec, vec))
        reach = np.clip(rho - margins, 0.0, None) / np.maximum(rho, 1e-12)
        rays = np.empty((len(vec), 6), dtype=np.float32)
        rays[:, :3] = C
        rays[:, 3:] = vec * reach[:, None]  # t = 1 at the margin before P: tfar = 1 for every ray
        hidden = self._query(rays)
        hidden[reach <= 0] = False
        return hidden
