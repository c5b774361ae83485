"""Reflective markers in a scan: blob detection on the scanner grid, and matching to known positions.

Detection works on the scanner's row/column grid (every imported scan keeps its grid, CONTRACT.md).
Range-corrected reflectance still falls with the angle of incidence (a Lambert-like ``a + (1 - a)
cos(incidence)`` factor), so a marker seen obliquely is darker than a bright wall seen head-on: the
threshold is applied to the reflectance divided by that factor, with the incidence from the local
surface normal (grid neighbours on the same surface, per pixel, then one plane per blob). ``a = 1``
turns the correction off (markers whose return does not depend on incidence).

A blob's centre is only as good as the grid: on a 0.25 degree grid a 10 cm disc 10 m away has about
four returns, and any estimate is off by a good part of the spacing. Each pixel's ray is cut with
the marker's plane (no range noise), and the centre is the centroid of the set of disc centres that
are consistent with the grid: every marker pixel inside, every neighbouring non-marker pixel on the
plane outside, for some radius (``radius_m`` narrows it when known). That is the mean position given
what the grid saw; on a regular grid it is close to the mean of the points (10-40 % better on the
simulated sites, most for blobs of few points whose ring of neighbours is uneven). Its spread is the
blob's uncertainty (``sigma_m``, close to the true error there), the weight of the blob in the fit.

Matching needs no prior pose: triangles of blobs are compared with triangles of markers by their
side lengths (rigid motions keep distances), each consistent pair of triangles gives a pose (Horn),
the pose with most markers within tolerance wins, and it is refined on all of them (weighted Horn).
"""

from __future__ import annotations

import dataclasses
import itertools
import logging

import numpy as np
from scipy import ndimage as ndi

from scanflow.params import params_from_dict
from scanflow import se3
from scanflow.horn import horn, horn_batch

log = logging.getLogger("scanflow.markers")


# ---------------------------------------------------------------------------------------------------
# parameters
@dataclasses.dataclass(frozen=True)
class DetectParams:
    threshold: float = 0.9  # incidence-corrected reflectance of a marker pixel
    incidence_floor: float = 0.35  # a in a + (1 - a) cos(incidence); 1 = no correction
    min_reflectance: float = 0.25  # raw reflectance below this is never a marker (noise at grazing angles)
    max_incidence_deg: float = 65.0  # beyond, the incidence correction amplifies normal errors too much
    max_corrected: float = 1.1  # a blob brighter than this after the correction has a wrong normal
    min_points: int = 1
    max_diameter_m: float = 0.4  # blobs wider than this are bright surfaces, not markers
    radius_m: float | None = None  # the markers' radius when known (tightens the centre of small blobs)
    plane_tolerance_m: float = 0.02  # a pixel within this of the marker's plane is on it
    centre_samples: int = 41  # candidate centres per axis in the feasible-set search
    sigma_floor_m: float = 0.001

    @classmethod
    def from_dict(cls, values: dict | None) -> "DetectParams":
        return params_from_dict(cls, values)


@dataclasses.dataclass(frozen=True)
class MatchParams:
    tolerance_m: float = 0.02  # a side length / marker distance within tolerance_m + 3 sigma agrees
    min_markers: int = 3
    min_side_m: float = 0.5  # triangles with a shorter side are not used (their rotation is poor)
    max_triangles: int = 20000  # blob triangles tried (a seeded sample beyond that)
    seed: int = 0

    @classmethod
    def from_dict(cls, values: dict | None) -> "MatchParams":
        return params_from_dict(cls, values)




# ---------------------------------------------------------------------------------------------------
# the scanner grid
@dataclasses.dataclass
class Grid:
    index: np.ndarray  # (R, C) point index or -1
    xyz: np.ndarray  # (R, C, 3), NaN where no return
    range: np.ndarray  # (R, C), NaN where no return
    step_rad: float  # angular step between neighbouring rows/columns
    wraps: bool  # the columns cover a full turn: column C-1 neighbours column 0


def make_grid(xyz: np.ndarray, row: np.ndarray, column: np.ndarray) -> Grid:
    """The scan's points on its row/column grid; the angular step is measured from the data."""
    xyz = np.asarray(xyz, float)
    row = np.asarray(row, np.int64)
    column = np.asarray(column, np.int64)
    if row.size == 0:
        raise ValueError("the scan has no points")
    if row.min() < 0 or column.min() < 0:
        raise ValueError("negative row or column")
    shape = (int(row.max()) + 1, int(column.max()) + 1)
    index = np.full(shape, -1, np.int64)
    index[row, column] = np.arange(len(row))
    g = np.full(shape + (3,), np.nan)
    g[row, column] = xyz
    rng = np.linalg.norm(g, axis=2)
    step = _angular_step(g)
    wraps = bool(abs(step * shape[1] - 2 * np.pi) < 0.5 * step)
    return Grid(index, g, rng, step, wraps)


def _angular_step(g: np.ndarray) -> float:
    """Median angle between horizontally and vertically adjacent rays."""
    u = g / np.linalg.norm(g, axis=2, keepdims=True)
    angles = []
    for a, b in ((u[:, 1:], u[:, :-1]), (u[1:], u[:-1])):
        c = np.einsum("ijk,ijk->ij", a, b)
        c = c[np.isfinite(c)]
        if c.size:
            angles.append(np.arccos(np.clip(c, -1, 1)))
    if not angles:
        raise ValueError("no neighbouring points on the grid")
    step = float(np.median(np.concatenate(angles)))
    if not step > 0:
        raise ValueError("cannot measure the angular step")
    return step


def _shift(a: np.ndarray, k: int, axis: int, wraps: bool) -> np.ndarray:
    """a shifted so that out[i] = a[i + k] along axis (NaN / -1 beyond the edge unless it wraps)."""
    out = np.roll(a, -k, axis=axis)
    if not (wraps and axis == 1):
        fill = np.nan if np.issubdtype(a.dtype, np.floating) else -1
        sl = [slice(None)] * a.ndim
        sl[axis] = slice(-k, None) if k > 0 else slice(None, -k)
        out[tuple(sl)] = fill
    return out


def incidence_cosine(grid: Grid, baseline: int = 2) -> np.ndarray:
    """cos(incidence) per pixel from the normal of the surface around it (NaN where unknown).

    Tangents from neighbours ``baseline`` pixels away on each side; at a depth edge the side on the
    same surface (the smaller range jump) is used alone; a pixel with no neighbour on its surface in a
    direction has no normal.
    """
    p, r = grid.xyz, grid.range
    # the range change between neighbours on a plane is about r * dphi * tan(incidence): allow ~83 deg
    tol = r * baseline * grid.step_rad * 8.0 + 0.01
    tangents = []
    for axis in (1, 0):
        pa, pb = _shift(p, -baseline, axis, grid.wraps), _shift(p, baseline, axis, grid.wraps)
        ja = np.abs(_shift(r, -baseline, axis, grid.wraps) - r)
        jb = np.abs(_shift(r, baseline, axis, grid.wraps) - r)
        ja, jb = np.where(np.isfinite(ja), ja, np.inf), np.where(np.isfinite(jb), jb, np.inf)
        ok_a, ok_b = ja < tol, jb < tol
        t = np.where((ok_a & ok_b)[..., None], pb - pa, np.nan)
        t = np.where((ok_b & ~ok_a)[..., None], pb - p, t)
        t = np.where((ok_a & ~ok_b)[..., None], p - pa, t)
        tangents.append(t)
    n = np.cross(tangents[0], tangents[1])
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    return np.abs(np.einsum("ijk,ijk->ij", n, p)) / r


# ---------------------------------------------------------------------------------------------------
# detection
def detect_blobs(xyz, reflectance, row, column, params: DetectParams | None = None) -> list[dict]:
    """Marker blobs of one scan (scanner frame), in grid order.

    Each blob: ``centre`` (3,), ``sigma_m`` (centre uncertainty per axis), ``points``, ``mean_reflectance``
    (raw), ``corrected_reflectance`` (divided by the incidence factor), ``normal`` (towards the
    scanner), ``incidence_deg``, ``range_m``, ``diameter_m`` (extent of the pixels on the plane),
    ``rows`` and ``columns`` ([first, last]; first > last for a blob across the column seam of a full
    turn), ``radius_m`` (the disc radius the grid suggests) and ``point_mean`` (the plain mean of its points).
    """
    p = params or DetectParams()
    refl = np.asarray(reflectance, float)
    grid = make_grid(xyz, row, column)
    R = np.full(grid.index.shape, np.nan)
    R[np.asarray(row), np.asarray(column)] = refl
    cos = incidence_cosine(grid)
    factor = p.incidence_floor + (1.0 - p.incidence_floor) * cos
    with np.errstate(invalid="ignore", divide="ignore"):
        seeds = (
            (R >= p.min_reflectance) & (cos >= np.cos(np.radians(p.max_incidence_deg))) & (R / factor >= p.threshold)
        )
    shift = 0
    if grid.wraps:  # cut the turn at a column without seeds: no region then crosses the seam
        shift = int(np.argmin(seeds.sum(axis=0))) + 1
        grid = Grid(*(np.roll(a, -shift, axis=1) for a in (grid.index, grid.xyz, grid.range)), grid.step_rad, True)
        R, seeds = np.roll(R, -shift, axis=1), np.roll(seeds, -shift, axis=1)
    labels, n = ndi.label(seeds, structure=np.ones((3, 3), bool))
    blobs = []
    for label, sl in enumerate(ndi.find_objects(labels), start=1):
        if sl is None:
            continue
        b = _blob(grid, R, labels, label, sl, p)
        if b is not None:
            b["columns"] = [(c + shift) % grid.index.shape[1] for c in b["columns"]]
            blobs.append(b)
    blobs = _dedupe(blobs)
    log.debug("%d seed regions, %d blobs", n, len(blobs))
    return blobs


def _window(grid: Grid, sl, margin: int):
    """Rows and columns (arrays) of the region's bounding box grown by ``margin``; columns wrap."""
    R, C = grid.index.shape
    rows = np.arange(max(0, sl[0].start - margin), min(R, sl[0].stop + margin))
    c0, c1 = sl[1].start - margin, sl[1].stop + margin
    cols = np.arange(c0, c1) % C if grid.wraps else np.arange(max(0, c0), min(C, c1))
    return rows, cols


def _blob(grid: Grid, R: np.ndarray, labels: np.ndarray, label: int, sl, p: DetectParams) -> dict | None:
    rows, cols = _window(grid, sl, margin=3)
    W = np.ix_(rows, cols)
    seed = labels[W] == label
    P = grid.xyz[W]
    refl = R[W]
    valid = np.isfinite(refl)
    seed &= valid
    if not seed.any():
        return None
    # plane of the marker: seed points and their surroundings at a similar range, refined on inliers
    c0 = P[seed].mean(axis=0)
    near = valid & (np.linalg.norm(np.where(valid[..., None], P, 0) - c0, axis=2) < max(0.3, 3 * _extent(P[seed])))
    normal, d = _plane(P[near | seed])
    for _ in range(2):
        dist = np.abs(np.where(valid, P @ normal - d, np.inf))
        on = valid & (dist < p.plane_tolerance_m)
        if on.sum() < 3:
            return None
        normal, d = _plane(P[on])
    if normal @ c0 > 0:  # towards the scanner
        normal, d = -normal, -d
    u_c = c0 / np.linalg.norm(c0)
    cos_b = float(abs(normal @ u_c))
    if cos_b < np.cos(np.radians(p.max_incidence_deg)):
        return None
    factor = p.incidence_floor + (1.0 - p.incidence_floor) * cos_b
    dist = np.where(valid, P @ normal - d, np.inf)
    on = valid & (np.abs(dist) < p.plane_tolerance_m)
    bright = on & (refl / factor >= p.threshold)
    comp, _ = ndi.label(bright, structure=np.ones((3, 3), bool))
    keep_labels = np.unique(comp[seed & bright])
    keep_labels = keep_labels[keep_labels > 0]
    if keep_labels.size == 0:
        return None
    inside = np.isin(comp, keep_labels)
    n_in = int(inside.sum())
    if n_in < p.min_points:
        return None
    ring = ndi.binary_dilation(inside, structure=np.ones((3, 3), bool)) & ~inside & on
    # the marker's own plane: the wall's normal, the offset of the marker points (it may stand proud)
    d_marker = float(np.mean(P[inside] @ normal))
    # rays of the grid cut with the plane: no range noise in the in-plane positions
    U = P / grid.range[W][..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = d_marker / (U @ normal)
    Q = U * s[..., None]
    q_in, q_out = Q[inside], Q[ring]
    centre, sigma, rad = _feasible_centre(q_in, q_out, normal, grid.step_rad * float(np.mean(s[inside])) / cos_b, p)
    diameter = 2.0 * float(np.max(np.linalg.norm(q_in - centre, axis=1))) if n_in > 1 else 0.0
    if diameter > p.max_diameter_m or float(np.mean(refl[inside])) / factor > p.max_corrected:
        return None
    rr, cc = np.nonzero(inside)
    mean_refl = float(np.mean(refl[inside]))
    return {
        "centre": [float(v) for v in centre],
        "sigma_m": float(max(sigma, p.sigma_floor_m)),
        "points": n_in,
        "mean_reflectance": mean_refl,
        "corrected_reflectance": mean_refl / factor,
        "normal": [float(v) for v in normal],
        "incidence_deg": float(np.degrees(np.arccos(min(1.0, cos_b)))),
        "range_m": float(np.linalg.norm(centre)),
        "diameter_m": diameter,
        "radius_m": rad,
        "rows": [int(rows[rr].min()), int(rows[rr].max())],
        "columns": [int(cols[cc].min()), int(cols[cc].max())],
        "point_mean": [float(v) for v in P[inside].mean(axis=0)],
    }


def _extent(points: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(points - points.mean(axis=0), axis=1))) if len(points) > 1 else 0.0


def _plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit normal n and offset d of the least-squares plane n . x = d."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    return n, float(n @ c)


def _feasible_centre(q_in, q_out, normal, spacing, p: DetectParams):
    """Centroid and spread of the disc centres consistent with the grid (see the module doc).

    Candidates on the plane around the inside points' mean, +-1.5 grid spacings; a candidate c is
    consistent when some radius separates the inside points (closer) from the ring (farther) - and
    lies within ``radius_m`` +- 10 % when that is given. Without any consistent candidate (noise) the
    one with the largest margin is used.
    """
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.1:
        e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    m = q_in.mean(axis=0)
    a_in = np.stack([(q_in - m) @ e1, (q_in - m) @ e2], axis=1)
    a_out = np.stack([(q_out - m) @ e1, (q_out - m) @ e2], axis=1) if len(q_out) else np.zeros((0, 2))
    half = 1.5 * spacing
    g = np.linspace(-half, half, p.centre_samples)
    cu, cv = np.meshgrid(g, g, indexing="ij")
    cand = np.stack([cu.ravel(), cv.ravel()], axis=1)
    d_in = np.linalg.norm(cand[:, None] - a_in[None], axis=2).max(axis=1)
    d_out = (
        np.linalg.norm(cand[:, None] - a_out[None], axis=2).min(axis=1) if len(a_out) else np.full(len(cand), np.inf)
    )
    lo, hi = d_in, d_out
    if p.radius_m is not None:
        lo, hi = np.maximum(lo, 0.9 * p.radius_m), np.minimum(hi, 1.1 * p.radius_m)
    margin = hi - lo
    ok = margin > 0
    if ok.sum() >= 1:
        c2 = cand[ok].mean(axis=0)
        spread = cand[ok].std(axis=0)
        sigma = float(np.sqrt(np.mean(spread**2) + (g[1] - g[0]) ** 2 / 12))
        radius = float(np.mean(0.5 * (lo[ok] + np.minimum(hi[ok], lo[ok] + spacing))))
    else:
        k = int(np.argmax(margin))
        c2 = cand[k]
        sigma = float(spacing / np.sqrt(12))
        radius = float(lo[k])
    centre = m + c2[0] * e1 + c2[1] * e2
    return centre, sigma, radius


def _dedupe(blobs: list[dict]) -> list[dict]:
    """Seed regions of one marker split by noise give the same blob twice: keep the one with more points."""
    out: list[dict] = []
    for b in sorted(blobs, key=lambda b: -b["points"]):
        c = np.asarray(b["centre"])
        if all(np.linalg.norm(c - np.asarray(o["centre"])) > max(0.5 * o["diameter_m"], 0.01) for o in out):
            out.append(b)
    return sorted(out, key=lambda b: (b["rows"][0], b["columns"][0]))


# ---------------------------------------------------------------------------------------------------
# matching
@dataclasses.dataclass
class Match:
    status: str  # "matched" or "failed"
    reason: str | None
    T: np.ndarray | None  # T_markers_blobs: marker frame <- blob (scanner) frame
    pairs: list[tuple[int, str]]  # (blob index, marker id)
    residuals_m: list[float]  # |T c_blob - marker| per pair
    rms_m: float | None
    weighted_rms_m: float | None  # weights 1 / sigma^2: what the fit minimised
    candidates: int  # consistent triangle pairs tried


def match_markers(centres, sigmas, markers: dict[str, np.ndarray], params: MatchParams | None = None) -> Match:
    """Which blob is which marker, and the rigid T (T @ centre ~= marker), without a prior pose.

    ``centres`` (n, 3) in the scanner frame, ``sigmas`` (n,) their uncertainties, ``markers`` id ->
    (3,) position in the target frame. Fails (status "failed", reason) with fewer than
    ``min_markers`` consistent markers, or when two different assignments fit equally well.
    """
    p = params or MatchParams()
    C = np.asarray(centres, float).reshape(-1, 3)
    S = np.asarray(sigmas, float).reshape(-1)
    ids = list(markers)
    M = np.array([markers[i] for i in ids], float).reshape(-1, 3)
    fail = lambda why, k=0: Match("failed", why, None, [], [], None, None, k)  # noqa: E731
    if len(C) < p.min_markers:
        return fail(f"{len(C)} blob(s) found, at least {p.min_markers} needed")
    if len(M) < p.min_markers:
        return fail(f"{len(M)} marker(s) known, at least {p.min_markers} needed")
    DB = np.linalg.norm(C[:, None] - C[None], axis=2)
    DM = np.linalg.norm(M[:, None] - M[None], axis=2)
    TB = np.sqrt(S[:, None] ** 2 + S[None] ** 2)  # per blob pair, the distance's uncertainty
    # blob triangles with long enough sides, best-localised blobs first
    tri = np.array(list(itertools.combinations(np.argsort(S, kind="stable"), 3)), dtype=np.int64).reshape(-1, 3)
    if len(tri):
        i, j, k = tri.T
        sides = np.stack([DB[i, j], DB[j, k], DB[i, k]], axis=1)
        good = sides.min(axis=1) >= p.min_side_m
        tri = tri[good]
    if len(tri) == 0:
        return fail(f"no triangle of blobs with sides of at least {p.min_side_m} m")
    if len(tri) > p.max_triangles:
        rng = np.random.default_rng(p.seed)
        tri = tri[np.sort(rng.choice(len(tri), p.max_triangles, replace=False))]
    # marker triangles (ordered: the blob triangle's vertex order is fixed)
    mt = np.array([t for t in itertools.permutations(range(len(M)), 3)], dtype=np.int64)
    ms = np.stack([DM[mt[:, 0], mt[:, 1]], DM[mt[:, 1], mt[:, 2]], DM[mt[:, 0], mt[:, 2]]], axis=1)
    hyp_b, hyp_m = [], []
    for s0 in range(0, len(tri), 512):
        tb = tri[s0 : s0 + 512]
        i, j, k = tb.T
        bs = np.stack([DB[i, j], DB[j, k], DB[i, k]], axis=1)
        tol = p.tolerance_m + 3 * np.stack([TB[i, j], TB[j, k], TB[i, k]], axis=1)
        ok = np.all(np.abs(bs[:, None, :] - ms[None]) <= tol[:, None, :], axis=2)
        a, b = np.nonzero(ok)
        hyp_b.append(tb[a])
        hyp_m.append(mt[b])
    hb, hm = np.concatenate(hyp_b), np.concatenate(hyp_m)
    if len(hb) == 0:
        return fail("no triangle of blobs matches a triangle of markers")
    best = None
    for s0 in range(0, len(hb), 4096):
        T = horn_batch(C[hb[s0 : s0 + 4096]], M[hm[s0 : s0 + 4096]])
        for t in range(len(T)):
            cand = _associate(T[t], C, S, M, p)
            key = (len(cand[0]), -cand[2])
            if best is None or key > best[0]:
                best = (key, T[t], cand)
    T, (pairs_b, pairs_m, _) = best[1], best[2]
    if len(pairs_b) < p.min_markers:
        return fail(f"only {len(pairs_b)} blob(s) agree with one marker pose, at least {p.min_markers} needed", len(hb))
    # refine on all consistent pairs, weights 1 / sigma^2, re-associating until stable
    for _ in range(5):
        T = horn(C[pairs_b], M[pairs_m], 1.0 / S[pairs_b] ** 2)
        nb, nm, _ = _associate(T, C, S, M, p)
        if len(nb) < p.min_markers:
            break
        same = np.array_equal(nb, pairs_b) and np.array_equal(nm, pairs_m)
        pairs_b, pairs_m = nb, nm
        if same:
            break
    w = 1.0 / S[pairs_b] ** 2
    T = horn(C[pairs_b], M[pairs_m], w)
    res = np.linalg.norm(se3.transform_points(T, C[pairs_b]) - M[pairs_m], axis=1)
    ambiguity = _ambiguous(hb, hm, C, S, M, p, set(zip(pairs_b.tolist(), pairs_m.tolist())))
    if ambiguity and len(pairs_b) <= 3:
        return fail(f"ambiguous: {ambiguity}", len(hb))
    return Match(
        "matched",
        None,
        T,
        [(int(b), ids[m]) for b, m in zip(pairs_b, pairs_m)],
        [float(r) for r in res],
        float(np.sqrt(np.mean(res**2))),
        float(np.sqrt(np.sum(w * res**2) / np.sum(w))),
        int(len(hb)),
    )


def _associate(T, C, S, M, p: MatchParams):
    """One-to-one blob-marker pairs within tolerance under T (greedy, closest first) and their cost."""
    X = se3.transform_points(T, C)
    D = np.linalg.norm(X[:, None] - M[None], axis=2)
    tol = p.tolerance_m + 3 * S
    cb, cm = np.nonzero(D <= tol[:, None])
    order = np.argsort(D[cb, cm], kind="stable")
    used_b, used_m, pb, pm = set(), set(), [], []
    for o in order:
        b, m = int(cb[o]), int(cm[o])
        if b not in used_b and m not in used_m:
            used_b.add(b)
            used_m.add(m)
            pb.append(b)
            pm.append(m)
    pb, pm = np.array(pb, np.int64), np.array(pm, np.int64)
    cost = float(np.sum((D[pb, pm] / np.sqrt(S[pb] ** 2 + p.tolerance_m**2)) ** 2)) if len(pb) else 0.0
    return pb, pm, cost


def _ambiguous(hb, hm, C, S, M, p, chosen: set) -> str | None:
    """A different assignment of at least as many blobs (only checked for minimal matches)."""
    if len(chosen) > 3:
        return None
    T = horn_batch(C[hb], M[hm])
    for t in range(len(T)):
        pb, pm, _ = _associate(T[t], C, S, M, p)
        other = set(zip(pb.tolist(), pm.tolist()))
        if len(other) >= len(chosen) and other != chosen and not other <= chosen:
            return f"blobs {sorted(b for b, _ in other)} also fit another set of markers"
    return None
