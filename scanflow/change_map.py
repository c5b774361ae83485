"""Change map: the picture of a change detection between two scan campaigns, for a conservator.

The input is an M3C2 result at core points (site frame, metres, z up): per point the distance from the
earlier to the later surface along the surface normal (positive: the later surface lies in front of the
earlier one, towards the room, i.e. material added or a bulge; negative: behind it, material lost), its
level of detection and whether the change is significant, and what kind of point it is (compared, gone,
new, not comparable).

One PNG shows

* a top view (x-y, true scale) of all core points: compared points coloured by distance on a diverging
  scale (red in front, blue behind, clipped at +-limit_m), those within the level of detection in light
  grey, gone in black, new in magenta, not comparable in very light grey. Points stack in a top view (a
  wall is a line there), so the more important a point the later it is drawn: significant over grey,
  larger changes over smaller ones, gone and new over all;
* each vertical wall found among the core points unrolled as an elevation at true aspect, as seen from the
  room (looking against the wall's normal; u grows to the right, v = z), with the same colouring. A wall is
  a set of points whose normals are near horizontal and point the same way (within AZ_TOL_DEG) and whose
  offset along that normal agrees within OFFSET_TOL_M;
* the wall numbers at their place in the top view, a legend, a colour bar in millimetres, and a note with
  what the sign means and the counts.

Azimuths are those of the wall's normal (the direction it faces, into the room), in degrees counter-
clockwise from +x; the compass words in the titles take +y as north and +x as east (the site frame's
axes, which need not be true north).
"""

from __future__ import annotations

import textwrap

import numpy as np

from scanflow.files import atomic_path

DPI = 120
MAX_TOP_POINTS = 400_000  # per panel: more does not show at this resolution and costs seconds in Agg
MAX_WALL_POINTS = 200_000  # a wall panel is a few hundred pixels across
VERTICAL_NZ = 0.3  # |n_z| below this: a candidate wall point
AZ_TOL_DEG = 10.0  # half-width of a facing direction (normals of a rough wall scatter a few degrees)
AZ_PEAK_HALF_BINS = 3  # 1-degree bins summed +-3 to find the direction with the most points
OFFSET_TOL_M = 0.05  # half-width of a wall plane along its normal (a bulge of a few cm stays in)
OFFSET_BIN_M = 0.01
OFFSET_PEAK_HALF_BINS = 2  # peak found on +-2 cm so that two planes 8 cm apart (a niche) stay apart
NOTE = ("distance: later minus earlier along the surface normal (positive: in front, towards the room); "
        "grey: within the level of detection")  # fmt: skip

GREY_NOT_SIGNIFICANT = (0.72, 0.72, 0.72, 1.0)
GREY_NOT_COMPARABLE = (0.90, 0.90, 0.90, 1.0)
COLOUR_GONE = (0.0, 0.0, 0.0, 1.0)
COLOUR_NEW = (0.85, 0.0, 0.85, 1.0)
CMAP = "RdBu_r"  # red = in front (added), blue = behind (lost)

# Draw classes, in drawing order (later on top).
NOT_COMPARABLE, NOT_SIGNIFICANT, SIGNIFICANT, GONE, NEW = range(5)

STYLE = {  # the same look whatever the user's matplotlibrc says
    "font.family": "DejaVu Sans",
    "font.size": 9,
    "axes.titlesize": 9,
    "path.simplify": False,
}


def draw_change_map(path_png: str, xyz, normals, distance_m, lod_m, significant, kind, *,
                    limit_m: float, title: str, max_walls: int = 6, wall_min_points: int = 200,
                    scan_positions=None) -> list[dict]:  # fmt: skip
    """Write the change map to ``path_png`` (atomically); returns one dict per wall drawn, in panel order.

    ``xyz``, ``normals`` (N, 3); ``distance_m``, ``lod_m`` (N,) with NaN where not computed;
    ``significant`` (N,) 0/1; ``kind`` (N,) 0 compared, 1 gone, 2 new, 3 not comparable;
    ``scan_positions`` optional (M, 2) xy of the later campaign's scanners. ``limit_m``: the colour scale
    runs over +-limit_m (larger values clipped). Walls: at most ``max_walls``, each of at least
    ``wall_min_points`` points, the largest first (ties by azimuth).

    Each dict: ``index`` (1-based panel number, written in the top view), ``azimuth_deg`` (direction the
    wall faces, counter-clockwise from +x), ``offset_m`` (the plane is cos(az) x + sin(az) y = offset_m),
    ``points``, ``significant_fraction`` (compared points with a significant change / all the wall's
    points), ``u_range_m`` (u = horizontal coordinate along the wall, growing to the right as seen from
    the room: u = -sin(az) x + cos(az) y) and ``z_range_m``."""
    checked = _check(xyz, normals, distance_m, lod_m, significant, kind, scan_positions, limit_m, max_walls,
                     wall_min_points)  # fmt: skip
    xyz, normals, distance, lod, sig, kind, scans = checked
    n = len(xyz)
    cls = _classes(distance, sig, kind)
    walls = _find_walls(xyz, normals, wall_min_points)[:max_walls] if n else []
    for i, w in enumerate(walls, start=1):
        w["index"] = i

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with matplotlib.rc_context(STYLE):
        if n == 0:
            fig = plt.figure(figsize=(8, 5), dpi=DPI)
            fig.text(0.5, 0.5, "no core points", ha="center", va="center", fontsize=16, color="0.3")
            fig.suptitle(title, fontsize=12)
            fig.text(0.5, 0.02, NOTE, ha="center", va="bottom", fontsize=7, wrap=True)
        else:
            fig = _draw(plt, xyz, distance, lod, cls, kind, walls, scans, float(limit_m), title)
        with atomic_path(path_png) as tmp:
            fig.savefig(tmp, format="png", metadata={"Software": None})
        plt.close(fig)

    return [_summary(w, cls) for w in walls]


# -- input -------------------------------------------------------------------------------------------


def _check(xyz, normals, distance_m, lod_m, significant, kind, scan_positions, limit_m, max_walls, wall_min_points):
    arrays = {
        "xyz": np.asarray(xyz, dtype=np.float64),
        "normals": np.asarray(normals, dtype=np.float64),
        "distance_m": np.asarray(distance_m, dtype=np.float64),
        "lod_m": np.asarray(lod_m, dtype=np.float64),
        "significant": np.asarray(significant),
        "kind": np.asarray(kind),
    }
    for name, a in arrays.items():
        want = 2 if name in ("xyz", "normals") else 1
        if a.ndim != want or (want == 2 and a.shape[1] != 3):
            raise ValueError(f"{name} must be {'(N, 3)' if want == 2 else '(N,)'}, got shape {a.shape}")
    lengths = {name: len(a) for name, a in arrays.items()}
    values = list(lengths.values())
    n = max(values, key=lambda v: (values.count(v), v == lengths["xyz"]))  # the majority (xyz on a tie)
    odd = [f"{name} has {k}" for name, k in lengths.items() if k != n]
    if odd:
        raise ValueError(f"arrays of different lengths: {', '.join(odd)}, the others {n} (one per core point)")
    xyz, normals, distance, lod, sig, kind = arrays.values()
    sig = sig.astype(bool)
    bad = ~np.isin(kind, (0, 1, 2, 3))
    if bad.any():
        raise ValueError(f"kind must hold 0 (compared), 1 (gone), 2 (new) or 3 (not comparable); "
                         f"found {kind[bad][0].item()!r}")  # fmt: skip
    kind = kind.astype(np.uint8)
    if not (np.isfinite(limit_m) and limit_m > 0):
        raise ValueError(f"limit_m must be a positive number of metres, got {limit_m!r}")
    if int(max_walls) < 0 or int(wall_min_points) < 1:
        raise ValueError(f"max_walls must be >= 0 and wall_min_points >= 1, got {max_walls}, {wall_min_points}")
    scans = None
    if scan_positions is not None:
        scans = np.asarray(scan_positions, dtype=np.float64)
        if scans.ndim != 2 or scans.shape[1] < 2:
            raise ValueError(f"scan_positions must be (M, 2) xy, got shape {scans.shape}")
        scans = scans[:, :2]
    return xyz, normals, distance, lod, sig, kind, scans


def _classes(distance, sig, kind) -> np.ndarray:
    cls = np.full(len(kind), NOT_COMPARABLE, dtype=np.uint8)
    compared = (kind == 0) & np.isfinite(distance)  # a compared point without a distance shows nothing
    cls[compared] = NOT_SIGNIFICANT
    cls[compared & sig] = SIGNIFICANT
    cls[kind == 1] = GONE
    cls[kind == 2] = NEW
    return cls


# -- walls -------------------------------------------------------------------------------------------


def _find_walls(xyz, normals, min_points: int) -> list[dict]:
    """Vertical planes: group by facing direction, then by offset along it; sorted by size, then azimuth."""
    length = np.linalg.norm(normals, axis=1)
    ok = np.isfinite(xyz).all(axis=1) & np.isfinite(normals).all(axis=1) & (length > 0)
    nz = np.zeros(len(xyz))
    nz[ok] = normals[ok, 2] / length[ok]
    h = normals[:, :2].copy()
    hlen = np.linalg.norm(h, axis=1)
    ok &= (np.abs(nz) < VERTICAL_NZ) & (hlen > 0)
    idx = np.flatnonzero(ok)  # ascending: every selection below keeps the input order (deterministic)
    h = h[idx] / hlen[idx, None]
    az = np.degrees(np.arctan2(h[:, 1], h[:, 0])) % 360.0
    walls = []
    for group in _direction_groups(az, min_points):
        g = h[group].sum(axis=0)
        g /= np.linalg.norm(g)
        for members in _offset_clusters(xyz[idx[group], :2] @ g, min_points):
            walls.append(_plane(xyz, idx[group[members]], h[group[members]], g))
    walls.sort(key=lambda w: (-w["points"], w["azimuth_deg"], w["offset_m"]))
    return walls


def _direction_groups(az: np.ndarray, min_points: int) -> list[np.ndarray]:
    """Indices into ``az`` of each facing direction with at least ``min_points`` within +-AZ_TOL_DEG."""
    pool = np.arange(len(az))
    groups = []
    kernel = np.ones(2 * AZ_PEAK_HALF_BINS + 1)
    for _ in range(360):
        if len(pool) < min_points:
            break
        hist = np.bincount(np.floor(az[pool]).astype(np.int64) % 360, minlength=360).astype(float)
        wrapped = np.concatenate([hist[-AZ_PEAK_HALF_BINS:], hist, hist[:AZ_PEAK_HALF_BINS]])
        smooth = np.convolve(wrapped, kernel, mode="valid")
        peak = int(np.argmax(smooth))
        if smooth[peak] < min_points:
            break
        centre = peak + 0.5
        for _refine in range(3):  # the circular mean of the window, so the window sits on the wall's normals
            sel = _angle_diff(az[pool], centre) <= AZ_TOL_DEG
            if not sel.any():
                break
            rad = np.radians(az[pool[sel]])
            centre = float(np.degrees(np.arctan2(np.sin(rad).sum(), np.cos(rad).sum())) % 360.0)
        sel = _angle_diff(az[pool], centre) <= AZ_TOL_DEG
        if not sel.any():
            break
        groups.append(pool[sel])
        pool = pool[~sel]
    return groups


def _offset_clusters(t: np.ndarray, min_points: int) -> list[np.ndarray]:
    """Indices into ``t`` (offsets along one direction) of each plane of at least ``min_points``."""
    pool = np.arange(len(t))
    clusters = []
    kernel = np.ones(2 * OFFSET_PEAK_HALF_BINS + 1)
    while len(pool) >= min_points:
        lo = t[pool].min()
        bins = np.floor((t[pool] - lo) / OFFSET_BIN_M).astype(np.int64)
        hist = np.pad(np.bincount(bins).astype(float), OFFSET_PEAK_HALF_BINS)
        smooth = np.convolve(hist, kernel, mode="valid")  # one value per bin, also with fewer bins than the kernel
        peak = int(np.argmax(smooth))
        if smooth[peak] < min_points:
            break
        centre = lo + (peak + 0.5) * OFFSET_BIN_M
        for _refine in range(3):  # the median of the window: the plane, not the bin edge
            sel = np.abs(t[pool] - centre) <= OFFSET_TOL_M
            if not sel.any():
                break
            centre = float(np.median(t[pool[sel]]))
        sel = np.abs(t[pool] - centre) <= OFFSET_TOL_M
        if not sel.any():
            break
        if sel.sum() >= min_points:
            clusters.append(pool[sel])
        pool = pool[~sel]
    return clusters


def _plane(xyz, members, h, g) -> dict:
    """The wall's normal from the spread of its points in x-y (exact for a long wall, whatever the
    scatter of the estimated normals); from the mean normal where the wall is too short to tell."""
    xy = xyz[members, :2]
    centred = xy - xy.mean(axis=0)
    values, vectors = np.linalg.eigh(centred.T @ centred / len(xy))
    n = vectors[:, 0] * (1.0 if vectors[:, 0] @ g >= 0 else -1.0)
    if not (values[1] > 100 * max(values[0], 1e-12) and n @ g > np.cos(np.radians(AZ_TOL_DEG))):
        n = h.mean(axis=0)
        n /= np.linalg.norm(n)
    right = np.array([-n[1], n[0]])  # looking against the normal (from the room), to the right
    u = xy @ right
    z = xyz[members, 2]
    return {
        "members": members,
        "normal": n,
        "azimuth_deg": float(np.degrees(np.arctan2(n[1], n[0])) % 360.0),
        "offset_m": float(np.median(xy @ n)),
        "points": int(len(members)),
        "u": u,
        "z": z,
        "centre_xy": xy.mean(axis=0),
        "median_xy": np.median(xy, axis=0),
    }


def _angle_diff(a, b):
    return np.abs((np.asarray(a) - b + 180.0) % 360.0 - 180.0)


def _summary(w: dict, cls: np.ndarray) -> dict:
    return {
        "index": int(w["index"]),
        "azimuth_deg": round(w["azimuth_deg"], 4),
        "offset_m": round(w["offset_m"], 5),
        "points": w["points"],
        "significant_fraction": float(np.count_nonzero(cls[w["members"]] == SIGNIFICANT) / w["points"]),
        "u_range_m": [round(float(w["u"].min()), 5), round(float(w["u"].max()), 5)],
        "z_range_m": [round(float(w["z"].min()), 5), round(float(w["z"].max()), 5)],
    }


COMPASS = ("east", "north-east", "north", "north-west", "west", "south-west", "south", "south-east")


def _wall_title(w: dict, cls: np.ndarray) -> str:
    az = w["azimuth_deg"]
    facing = COMPASS[int(((az + 22.5) % 360.0) // 45.0) % 8]
    axis = int(np.round(az / 90.0)) % 4
    if _angle_diff(az, 90.0 * axis) <= 1.0:  # near an axis: the plane as a coordinate, from its points
        plane = f", plane {'xy'[axis % 2]} = {_m(w['median_xy'][axis % 2])} m"
    else:  # the plane's equation on a line of its own: it is long
        c, s = np.cos(np.radians(az)), np.sin(np.radians(az))
        equation = f"{c:.3f} x {'−' if s < 0 else '+'} {abs(s):.3f} y = {_m(w['offset_m'])} m"
        plane = "\nplane " + equation.replace("-", "−")
    share = np.count_nonzero(cls[w["members"]] == SIGNIFICANT) / w["points"]
    return (f"wall {w['index']}: faces {facing} (azimuth {round(az) % 360}°){plane}\n"
            f"{_thousands(w['points'])} points, {100 * share:.1f} % significant")  # fmt: skip


def _u_shift(az: float, u: np.ndarray) -> float:
    """What the wall panel subtracts from u: nothing near an axis (the ticks are that site coordinate, as in
    the top view), else the left end (u, a projection on an oblique direction, would mean nothing)."""
    axis = int(np.round(az / 90.0)) % 4
    return 0.0 if _angle_diff(az, 90.0 * axis) <= 1.0 else float(u.min())


def _u_axis(ax, az: float) -> None:
    axis = int(np.round(az / 90.0)) % 4
    if _angle_diff(az, 90.0 * axis) <= 1.0:
        name, sign = (("y", 1.0), ("x", -1.0), ("y", -1.0), ("x", 1.0))[axis]  # u = sign * coordinate
        if sign < 0:  # the coordinate decreases to the right: label the ticks with it, not with u
            from matplotlib.ticker import FuncFormatter

            ax.xaxis.set_major_formatter(FuncFormatter(lambda u, _pos: f"{-u + 0.0:g}"))
        ax.set_xlabel(f"{name} (m){', decreasing to the right' if sign < 0 else ''}; seen from the room", fontsize=8)
    else:
        ax.set_xlabel("from the left end of the wall (m); seen from the room", fontsize=8)


def _m(v: float) -> str:
    return f"{round(float(v), 2) + 0.0:.2f}"  # + 0.0: no "-0.00"


def _thousands(k: int) -> str:
    return f"{k:,}".replace(",", " ")


# -- drawing -----------------------------------------------------------------------------------------


def _colours(cls, distance, limit_m, cmap) -> np.ndarray:
    rgba = np.empty((len(cls), 4))
    rgba[:] = GREY_NOT_COMPARABLE
    rgba[cls == NOT_SIGNIFICANT] = GREY_NOT_SIGNIFICANT
    rgba[cls == GONE] = COLOUR_GONE
    rgba[cls == NEW] = COLOUR_NEW
    s = cls == SIGNIFICANT
    rgba[s] = cmap((np.clip(distance[s] / limit_m, -1.0, 1.0) + 1.0) / 2.0)
    return rgba


def _pick(idx: np.ndarray, cls: np.ndarray, distance: np.ndarray, limit_m: float, cap: int) -> np.ndarray:
    """At most ``cap`` of ``idx`` (even steps, keeping the changes before the grey), in drawing order:
    by class, then by |distance| (largest last), input order for ties."""
    if len(idx) > cap:
        important = cls[idx] >= SIGNIFICANT  # a handful of changes must not vanish in the thinning
        first, rest = idx[important], idx[~important]
        if len(first) >= cap:
            idx = first[:: -(-len(first) // cap)]
        else:
            room = cap - len(first)
            idx = np.sort(np.concatenate([first, rest[:: -(-len(rest) // room)]]))
    c = cls[idx]
    mag = np.where(c == SIGNIFICANT, np.minimum(np.abs(np.nan_to_num(distance[idx])) / limit_m, 1.0), 0.0)
    return idx[np.argsort(c + 0.999 * mag, kind="stable")]


def _marker_size(ax, fig, uv: np.ndarray) -> float:
    """Marker area (pt^2) so that neighbouring points just touch: the typical spacing (median over
    coarse cells of cell / sqrt(points in it), robust to the stacks a top view has) in pixels."""
    ax.apply_aspect()
    pos = ax.get_position()
    span = max(np.diff(ax.get_xlim())[0], 1e-9)
    px_per_m = pos.width * fig.get_figwidth() * fig.dpi / span
    extent = float(np.ptp(uv, axis=0).max()) if len(uv) else 0.0
    if extent <= 0:
        return 4.0
    for k in range(8):  # cells large enough to hold a few points each, else the estimate is the cell
        cell = extent / 60.0 * 2**k
        keys = np.floor((uv - uv.min(axis=0)) / cell).astype(np.int64)
        _, counts = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_counts=True)
        if np.median(counts) >= 4:
            break
    spacing = float(np.median(cell / np.sqrt(counts)))
    side_px = float(np.clip(1.4 * spacing * px_per_m, 1.0, 40.0))  # 1.4: no seams, also on a grid at 45 degrees
    return (side_px * 72.0 / fig.dpi) ** 2


def _scatter(ax, fig, uv, colours):
    s = _marker_size(ax, fig, uv)
    ax.scatter(uv[:, 0], uv[:, 1], s=s, c=colours, marker="s", linewidths=0, rasterized=True)


def _spans(u, v, margin=0.03):
    lo_u, hi_u, lo_v, hi_v = float(u.min()), float(u.max()), float(v.min()), float(v.max())
    pad = margin * max(hi_u - lo_u, hi_v - lo_v, 0.1)
    return (lo_u - pad, hi_u + pad), (lo_v - pad, hi_v + pad)


def _aspect(spans) -> float:
    (u0, u1), (v0, v1) = spans
    return (v1 - v0) / (u1 - u0)


def _set_limits(ax, spans):
    ax.set_xlim(*spans[0])
    ax.set_ylim(*spans[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_axisbelow(True)
    ax.grid(True, alpha=0.3, lw=0.5)


# Layout, inches: the figure's height follows what it shows (true-aspect panels leave no wide gaps).
FIG_W, FIG_W_NO_WALLS = 18.0, 10.0
MARGIN_L, MARGIN_R, MARGIN_T, MARGIN_B, COL_GAP = 0.7, 0.3, 0.85, 0.7, 0.8  # bottom: the note, up to 3 lines
TOP_EXTRA = 2.1  # title, x label, colour bar with its label, legend
WALL_EXTRA_T, WALL_EXTRA_B, WALL_COL_GAP = 0.6, 0.5, 0.7  # top: a title of up to 3 lines
FIG_H_MIN, FIG_H_MAX = 6.0, 15.0


def _layout(top_spans, wall_spans, ncols):
    """Rectangles (inches, from the bottom left) of the top view and the wall panels, the figure size,
    and a score: the area the walls get per inch of figure height (to choose the number of columns)."""
    n_w = len(wall_spans)
    width = FIG_W if n_w else FIG_W_NO_WALLS
    inner = width - MARGIN_L - MARGIN_R
    top_w = (inner - COL_GAP) * 0.5 if n_w else inner
    top_h = top_w * float(np.clip(_aspect(top_spans), 0.25, 3.0))
    col_w = ((inner - COL_GAP - top_w) - (ncols - 1) * WALL_COL_GAP) / ncols if n_w else 0.0
    rows = [wall_spans[r * ncols : (r + 1) * ncols] for r in range(-(-n_w // ncols))] if n_w else []
    row_h = [col_w * max(float(np.clip(_aspect(sp), 0.1, 2.0)) for sp in row) for row in rows]
    walls_h = sum(row_h) + len(rows) * (WALL_EXTRA_T + WALL_EXTRA_B)
    content = float(np.clip(max(top_h + TOP_EXTRA, walls_h), FIG_H_MIN - MARGIN_T - MARGIN_B,
                            FIG_H_MAX - MARGIN_T - MARGIN_B))  # fmt: skip
    height = content + MARGIN_T + MARGIN_B
    top_h = min(top_h, content - TOP_EXTRA)
    y_top = height - MARGIN_T
    top_rect = (MARGIN_L, y_top - 0.3 - top_h, top_w, top_h)
    wall_rects = []
    area = 0.0
    if n_w:
        scale = min(1.0, max(content - len(rows) * (WALL_EXTRA_T + WALL_EXTRA_B), 0.5) / max(sum(row_h), 1e-9))
        area = sum((col_w * scale) ** 2 * min(float(np.clip(_aspect(sp), 0.1, 2.0)), 2.0) for sp in wall_spans)
        x0 = MARGIN_L + top_w + COL_GAP
        y = y_top
        for r, row in enumerate(rows):
            h = row_h[r] * scale
            for c in range(len(row)):
                wall_rects.append((x0 + c * (col_w + WALL_COL_GAP), y - WALL_EXTRA_T - h, col_w, h))
            y -= h + WALL_EXTRA_T + WALL_EXTRA_B
    return (width, height), top_rect, wall_rects, area / height


def _draw(plt, xyz, distance, lod, cls, kind, walls, scans, limit_m, title):
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D

    cmap = plt.get_cmap(CMAP)
    finite = np.isfinite(xyz).all(axis=1)
    every = np.flatnonzero(finite)
    top_spans = _spans(xyz[every, 0], xyz[every, 1]) if len(every) else ((0.0, 1.0), (0.0, 1.0))
    shifts = [_u_shift(w["azimuth_deg"], w["u"]) for w in walls]
    wall_spans = [_spans(w["u"] - shift, w["z"]) for w, shift in zip(walls, shifts)]
    # One column suits long low walls (a nave), two or three a room's walls; the best use of the space wins.
    layouts = [_layout(top_spans, wall_spans, k) for k in range(1, min(3, max(len(walls), 1)) + 1)]
    (fw, fh), top_rect, wall_rects, _score = max(layouts, key=lambda lay: lay[3])  # first of equals
    fig = plt.figure(figsize=(fw, fh), dpi=DPI)

    def axes(rect):
        x, y, w, h = rect
        return fig.add_axes((x / fw, y / fh, w / fw, h / fh))

    # Top view.
    ax = axes(top_rect)
    _set_limits(ax, top_spans)
    idx = _pick(every, cls, distance, limit_m, MAX_TOP_POINTS)
    if len(idx):
        _scatter(ax, fig, xyz[idx, :2], _colours(cls[idx], distance[idx], limit_m, cmap))
    else:
        ax.text(0.5, 0.5, "no core point with finite coordinates", ha="center", va="center", transform=ax.transAxes)
    span = np.diff(ax.get_xlim())[0]
    for w in walls:  # the panel number where the wall is, a little into the room
        p = w["centre_xy"] + 0.03 * span * w["normal"]
        ax.text(p[0], p[1], str(w["index"]), ha="center", va="center", fontsize=9, fontweight="bold", zorder=5,
                bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.3", lw=0.6, alpha=0.85))  # fmt: skip
    if scans is not None and len(scans):
        ax.plot(scans[:, 0], scans[:, 1], "^", ms=6, mfc="tab:orange", mec="black", mew=0.6, zorder=6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("top view: largest changes drawn on top; numbers: the walls on the right" if walls else "top view")

    # Colour bar and legend under the top view (where the equal aspect put it).
    ax.apply_aspect()
    box = ax.get_position()
    bar_ax = fig.add_axes((box.x0 + 0.1 * box.width, box.y0 - 0.75 / fh, 0.8 * box.width, 0.14 / fh))
    sm = ScalarMappable(norm=Normalize(-limit_m * 1000, limit_m * 1000), cmap=cmap)
    bar = fig.colorbar(sm, cax=bar_ax, orientation="horizontal", extend="both")
    bar.set_label(f"distance (mm), later minus earlier: red in front (added), blue behind (lost); "
                  f"clipped at ±{limit_m * 1000:g} mm", fontsize=8)  # fmt: skip
    bar.ax.tick_params(labelsize=8)
    labels = {NOT_SIGNIFICANT: ("within the level of detection", GREY_NOT_SIGNIFICANT),
              GONE: ("gone (earlier surface disappeared)", COLOUR_GONE),
              NEW: ("new (surface not there before)", COLOUR_NEW),
              NOT_COMPARABLE: ("not comparable", GREY_NOT_COMPARABLE)}  # fmt: skip
    handles = []
    for c in (NOT_SIGNIFICANT, GONE, NEW, NOT_COMPARABLE):
        text, colour = labels[c]
        handles.append(Line2D([], [], ls="", marker="s", ms=8, mfc=colour, mec="0.5", mew=0.4,
                              label=f"{text}: {_thousands(int(np.count_nonzero(cls == c)))}"))  # fmt: skip
    if scans is not None and len(scans):
        handles.append(Line2D([], [], ls="", marker="^", ms=6, mfc="tab:orange", mec="black", mew=0.6,
                              label=f"scan positions, later campaign: {len(scans)}"))  # fmt: skip
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(box.x0 + box.width / 2, box.y0 - 1.25 / fh),
               ncol=3, fontsize=8, frameon=False, handletextpad=0.3, columnspacing=1.5)  # fmt: skip

    # Walls.
    for w, shift, spans, rect in zip(walls, shifts, wall_spans, wall_rects):
        wa = axes(rect)
        _set_limits(wa, spans)
        sel = _pick(np.arange(w["points"]), cls[w["members"]], distance[w["members"]], limit_m, MAX_WALL_POINTS)
        members = w["members"][sel]
        _scatter(wa, fig, np.column_stack([w["u"][sel] - shift, w["z"][sel]]),
                 _colours(cls[members], distance[members], limit_m, cmap))  # fmt: skip
        wa.set_title(_wall_title(w, cls), fontsize=8)
        _u_axis(wa, w["azimuth_deg"])
        wa.set_ylabel("z (m)", fontsize=8)
        wa.tick_params(labelsize=7)

    fig.suptitle(title, fontsize=13, y=1 - 0.3 / fh)
    compared = int(np.count_nonzero(kind == 0))
    n_sig = int(np.count_nonzero(cls == SIGNIFICANT))
    share = f"{100 * n_sig / compared:.1f} %" if compared else "none"
    lods = lod[np.isfinite(lod)]
    lod_text = f"; median level of detection {1000 * np.median(lods):.1f} mm" if len(lods) else ""
    counts = (f"{_thousands(len(xyz))} core points, {_thousands(compared)} compared, of which {share} with a "
              f"significant change{lod_text}; {len(walls)} wall{'s' if len(walls) != 1 else ''} shown "
              f"(vertical planes of at least the minimum number of points, the largest first)")  # fmt: skip
    lines = [textwrap.fill(line, width=int(fw * 15)) for line in (NOTE, counts)]  # ~15 characters an inch at 8 pt
    fig.text(0.5, 0.1 / fh, "\n".join(lines), ha="center", va="bottom", fontsize=8, color="0.2")
    return fig
