"""Feature-based registration (FBR): SIFT on reflectance panoramas, triangle RANSAC with Horn's method.

A panorama is a reflectance image with a per-pixel index back to the scan's points (the panorama
stage's npz, or the scanner's own row/column grid: :func:`grid_panorama`). Per scan: the reflectance
is stretched to 8 bits (:func:`to_uint8`), SIFT finds keypoints inside the non-empty pixels and each
keypoint takes the 3D point under it (:func:`keypoint_points`). Per pair: Lowe's ratio test on the
nearest two descriptors (exact, brute force by matrix products: deterministic, unlike FLANN's randomised
trees), then RANSAC over triples of matches. A triple's two triangles must be non-degenerate (every side at least
``min_triangle_side_m``, height at least half that) and congruent (a rigid motion keeps side
lengths: they may differ by at most ``side_tolerance_m``), which rejects most wrong triples before
any pose is computed. The survivors get Horn's closed-form pose all at once (scanflow.horn), each is
scored by the matches whose 3D points agree within ``inlier_m`` (one matrix product for all), and
the best is refined on its inliers (Horn again, until the inlier set settles).

Repeated structure (pilasters every 2.5 m, one wall texture on several walls) can outvote the true
pose: on the demo 9 of 21 pairs had a wrong pose with more inliers than the right one. So every pose
passes a free-space test (:class:`FreeSpace`): neither scan's points may sit where the other scan's
rays went through. A pose that fails it is rejected, its inliers set aside, and RANSAC runs again.
A pair with fewer than ``min_inliers`` ends ``failed`` with the reason and the numbers.

``T_a_b`` maps scan b's scanner frame into a's (p_a = T_a_b p_b, CONTRACT.md).
"""

from __future__ import annotations

import copy
import json
import logging
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.horn import horn, horn_batch

log = logging.getLogger("scanflow.fbr")

# Defaults of the stage's parameters (config/schema/fbr.schema.yaml repeats them with the reasons).
DEFAULTS = {
    "ratio": 0.8,
    "max_features": 0,
    "ransac_iterations": 20000,
    "inlier_m": 0.05,
    "min_inliers": 12,
    "min_triangle_side_m": 0.5,
    "side_tolerance_m": 0.05,
    "seed": 0,
    "free_space_tolerance_m": 0.1,
    "max_free_space_violation": 0.05,
    "reconnect_candidates": 3,
}
PAIR_KEYS = tuple(k for k in DEFAULTS if k != "reconnect_candidates")  # what a per-pair override may set
STAGE_DEFAULTS = {"projection": "equirectangular"}  # which panorama npz to read ("grid": the scanner's grid)
STRETCH_PERCENTILES = (1.0, 99.0)
MASK_ERODE_PX = 2  # keypoints this close to an empty pixel describe the hole's edge, not the surface
SUBPIXEL_RANGE_SPREAD = 0.03  # four pixels whose ranges differ by less than 3 % are one surface
HEIGHT_PER_SIDE = 0.5  # a triangle lower than this times min_triangle_side_m is near-collinear
REFINE_ROUNDS = 10
VERIFY_ROUNDS = 4  # poses tried per pair: a rejected pose's inliers are set aside, RANSAC runs again
FREE_SPACE_BIN_DEG = 0.5  # direction bins of the free-space test (twice the demo scanner's step)
FREE_SPACE_SAMPLE = 20000  # points per scan tested against the other scan's free space
FREE_SPACE_MIN_RANGE_M = 0.3
MATCH_BLOCK_ELEMENTS = 1 << 25  # query x train distances at once in matching (128 MB of float32)
CHUNK_ELEMENTS = 1 << 22  # hypotheses x matches scored at once (32 MB of float64 distances)


# -- panoramas -----------------------------------------------------------------------------------------


@dataclass
class Panorama:
    """``reflectance`` (H, W) float32 0..1 (0 empty), ``range_m`` (H, W) float32, ``index`` (H, W)
    int32 into the scan's points (-1 empty), ``meta`` (dict)."""

    reflectance: np.ndarray
    range_m: np.ndarray
    index: np.ndarray
    meta: dict = field(default_factory=dict)


def grid_panorama(scan) -> Panorama:
    """The scanner's own grid as a panorama: image[row, column] = reflectance, index = the point."""
    if scan.row is None or scan.column is None:
        raise ScanflowError(scan.meta.get("source_file"), "row/column", "the scan has no scanner grid")
    if scan.reflectance is None:
        raise ScanflowError(scan.meta.get("source_file"), "reflectance", "the scan has no reflectance")
    H, W = scan.grid_shape()
    reflectance = np.zeros((H, W), np.float32)
    range_m = np.zeros((H, W), np.float32)
    index = np.full((H, W), -1, np.int32)
    reflectance[scan.row, scan.column] = scan.reflectance
    range_m[scan.row, scan.column] = np.linalg.norm(scan.xyz, axis=1)
    index[scan.row, scan.column] = np.arange(len(scan), dtype=np.int32)
    lo, hi = scan.meta.get("reflectance_range", [0.0, 1.0])
    if hi > lo and (lo, hi) != (0.0, 1.0):
        reflectance = np.where(index >= 0, np.clip((reflectance - lo) / (hi - lo), 0, 1), 0).astype(np.float32)
    return Panorama(reflectance, range_m, index, {"projection": "grid", "width": W, "height": H})


def load_panorama(path, n_points: int) -> Panorama:
    """A panorama npz of the panorama stage; ``n_points`` is the scan's point count (checks ``index``)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ScanflowError(path, None, "file not found") from None
    except Exception as e:  # zipfile / numpy raise several types for damaged files
        raise ScanflowError(path, None, f"cannot read panorama npz: {e}") from None
    for key in ("reflectance", "index"):
        if key not in arrays:
            raise ScanflowError(path, key, f"missing array (have {', '.join(sorted(arrays)) or 'none'})")
    refl, index = arrays["reflectance"], arrays["index"]
    if refl.ndim != 2 or index.shape != refl.shape:
        raise ScanflowError(path, "index", f"expected 2-D arrays of one shape, got {refl.shape} and {index.shape}")
    if not np.issubdtype(index.dtype, np.integer) or index.min() < -1 or index.max() >= n_points:
        raise ScanflowError(path, "index", f"must be integers from -1 to {n_points - 1} (the scan's points)")
    range_m = arrays.get("range_m", np.zeros(refl.shape, np.float32))
    meta = _npz_meta(arrays.get("meta"))
    return Panorama(np.nan_to_num(refl.astype(np.float32)), range_m.astype(np.float32), index.astype(np.int32), meta)


def _npz_meta(value) -> dict:
    if value is None:
        return {}
    try:
        text = value.item() if value.shape == () else bytes(value).decode()
        meta = json.loads(text) if isinstance(text, (str, bytes)) else {}
        return meta if isinstance(meta, dict) else {}
    except (ValueError, TypeError, UnicodeDecodeError):
        return {}


def to_uint8(reflectance: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """8-bit image for SIFT: a linear stretch of the valid pixels' 1st..99th percentile to 0..255.

    Reflectance fills only part of 0..1 (the demo: 90 % between 0.13 and 0.62), so a plain x255 gives
    SIFT a low-contrast image; the percentile stretch doubled the features and gave 3-7x the correct
    matches on the demo pairs. It is monotone and global, so the same surface keeps the same grey in
    both scans up to gain and offset, which SIFT's normalised descriptors absorb; CLAHE (local
    equalisation) found 40 % more features again but only 10-40 % more correct matches at 2-3x the
    matching time. Empty pixels are 0 and masked out of detection anyway.
    """
    values = reflectance[valid]
    if values.size == 0:
        return np.zeros(reflectance.shape, np.uint8)
    lo, hi = np.percentile(values, STRETCH_PERCENTILES)
    if hi <= lo:
        hi = lo + 1e-6
    u = np.clip((reflectance - lo) / (hi - lo), 0.0, 1.0) * 255.0
    return np.where(valid, np.rint(u), 0).astype(np.uint8)


# -- features and matches ------------------------------------------------------------------------------


@dataclass
class Features:
    """SIFT keypoints of one panorama that have a 3D point: ``pixels`` (K, 2) x, y; ``descriptors``
    (K, 128) float32; ``points`` (K, 3) in the scanner frame; ``point_index`` (K,) into the scan."""

    pixels: np.ndarray
    descriptors: np.ndarray
    points: np.ndarray
    point_index: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


def detect_features(pano: Panorama, xyz: np.ndarray, max_features: int = 0) -> Features:
    """SIFT (OpenCV) on the stretched reflectance, masked to non-empty pixels; ``max_features`` 0: all."""
    valid = pano.index >= 0
    image = to_uint8(pano.reflectance, valid)
    mask = valid.astype(np.uint8) * 255
    if MASK_ERODE_PX:
        mask = cv2.erode(mask, np.ones((2 * MASK_ERODE_PX + 1,) * 2, np.uint8))
    sift = cv2.SIFT_create(nfeatures=int(max_features))
    keypoints, descriptors = sift.detectAndCompute(image, mask)
    if not keypoints:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros((0, 3)), np.zeros(0, np.int64))
    pixels = np.array([k.pt for k in keypoints], dtype=float)
    points, point_index = keypoint_points(pano.index, xyz, pixels)
    keep = point_index >= 0
    return Features(pixels[keep], descriptors[keep], points[keep], point_index[keep])


def keypoint_points(index: np.ndarray, xyz: np.ndarray, pixels: np.ndarray):
    """3D point of each keypoint (x, y pixel; OpenCV's centre of pixel (0, 0) at 0, 0) and the index of
    the point at its rounded pixel (-1: empty, the keypoint is dropped).

    Where the four pixels around the keypoint hold points on one surface (ranges within
    SUBPIXEL_RANGE_SPREAD of each other) the point is their bilinear blend at the sub-pixel position:
    the rounded pixel alone is up to half a pixel off (1 cm at 10 m on the demo's 0.25 degree grid),
    which costs the weak pairs' rotation most. Elsewhere (edges, holes) it is the rounded pixel's point."""
    H, W = index.shape
    col = np.clip(np.rint(pixels[:, 0]).astype(np.int64), 0, W - 1)
    row = np.clip(np.rint(pixels[:, 1]).astype(np.int64), 0, H - 1)
    point_index = index[row, col].astype(np.int64)
    points = np.zeros((len(pixels), 3))
    ok = point_index >= 0
    points[ok] = xyz[point_index[ok]]
    x0 = np.clip(np.floor(pixels[:, 0]).astype(np.int64), 0, W - 2)
    y0 = np.clip(np.floor(pixels[:, 1]).astype(np.int64), 0, H - 2)
    fx = np.clip(pixels[:, 0] - x0, 0.0, 1.0)[:, None]
    fy = np.clip(pixels[:, 1] - y0, 0.0, 1.0)[:, None]
    corners = np.stack([index[y0, x0], index[y0, x0 + 1], index[y0 + 1, x0], index[y0 + 1, x0 + 1]], axis=1)
    full = ok & (corners >= 0).all(axis=1)
    c = xyz[np.where(corners[full] >= 0, corners[full], 0)]  # (n, 4, 3)
    r = np.linalg.norm(c, axis=2)
    same = (r.max(axis=1) - r.min(axis=1)) <= SUBPIXEL_RANGE_SPREAD * r.min(axis=1)
    fx, fy = fx[full], fy[full]
    blend = (1 - fy) * ((1 - fx) * c[:, 0] + fx * c[:, 1]) + fy * ((1 - fx) * c[:, 2] + fx * c[:, 3])
    target = np.flatnonzero(full)[same]
    points[target] = blend[same]
    return points, point_index


def nearest_two(query: np.ndarray, train: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact nearest and second-nearest ``train`` row of every ``query`` row (L2): (index of the nearest,
    its distance, the second distance), float32 distances as OpenCV's brute-force matcher gives them.

    Squared distances come from one matrix product per block of queries (|t|^2 - 2 q.t, then + |q|^2),
    which BLAS does about four times faster than OpenCV's BFMatcher at 50 000 x 50 000 SIFT features
    (bench/fbr_matching.py). SIFT's descriptors are whole numbers 0..255, so every product and sum stays
    an integer below 2^24 and float32 holds it exactly: the result is the brute-force matcher's, bit
    for bit, whatever order BLAS adds in. Other descriptors are matched in float64. Ties go to the
    lower train index, as in OpenCV."""
    exact32 = all(d.size == 0 or (d.min() >= 0 and d.max() <= 255 and np.array_equal(d, np.rint(d)))
                  for d in (query, train))  # fmt: skip
    dtype = np.float32 if exact32 else np.float64
    q_all, t = np.asarray(query, dtype), np.asarray(train, dtype)
    t_norm = np.einsum("ij,ij->i", t, t)
    n = len(q_all)
    nearest, first, second = np.empty(n, np.int64), np.empty(n, dtype), np.empty(n, dtype)
    block = max(1, MATCH_BLOCK_ELEMENTS // max(1, len(t)))
    for s in range(0, n, block):
        q = q_all[s : s + block]
        d = q @ t.T
        d *= -2.0
        d += t_norm
        rows = np.arange(len(q))
        i1 = d.argmin(axis=1)
        d1 = d[rows, i1]
        d[rows, i1] = np.inf
        d2 = d.min(axis=1)
        q_norm = np.einsum("ij,ij->i", q, q)
        nearest[s : s + block] = i1
        first[s : s + block] = np.maximum(d1 + q_norm, 0.0)
        second[s : s + block] = np.maximum(d2 + q_norm, 0.0)
    return nearest, np.sqrt(first).astype(np.float32), np.sqrt(second).astype(np.float32)


def match_features(fa: Features, fb: Features, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Lowe's ratio test, a's features against b's: index arrays (ia, ib) of the kept matches.

    A b-feature claimed by several a-features keeps only the closest (one point, one partner)."""
    if len(fa) == 0 or len(fb) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nearest, d1, d2 = nearest_two(fa.descriptors, fb.descriptors)
    rows = np.column_stack([np.arange(len(fa), dtype=float), nearest, d1, d2]).astype(float)
    rows = rows[rows[:, 2] < ratio * rows[:, 3]]
    if rows.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.lexsort((rows[:, 0], rows[:, 2], rows[:, 1]))  # by b index, then distance (then a index)
    rows = rows[order]
    first = np.ones(len(rows), bool)
    first[1:] = rows[1:, 1] != rows[:-1, 1]
    rows = rows[first]
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    return rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)


# -- triangle RANSAC -----------------------------------------------------------------------------------


@dataclass
class RansacResult:
    T: np.ndarray | None  # T_a_b (maps B onto A), None when no triangle survived the filters
    inliers: np.ndarray  # bool per match
    rms_m: float | None
    triangles: int  # sampled triples that were non-degenerate and congruent (each got a pose)
    reason: str | None = None  # why there is no pose (None when T is set)


def triangle_filter(A: np.ndarray, B: np.ndarray, triples: np.ndarray, min_side: float, side_tol: float):
    """Boolean per triple (rows of 3 match indices): both triangles non-degenerate and congruent."""
    a = A[triples]  # (n, 3, 3)
    b = B[triples]
    da = np.linalg.norm(a - np.roll(a, -1, axis=1), axis=2)  # sides 01, 12, 20
    db = np.linalg.norm(b - np.roll(b, -1, axis=1), axis=2)
    ok = (triples[:, 0] != triples[:, 1]) & (triples[:, 1] != triples[:, 2]) & (triples[:, 0] != triples[:, 2])
    ok &= (da.min(axis=1) >= min_side) & (db.min(axis=1) >= min_side)
    ok &= np.abs(da - db).max(axis=1) <= side_tol
    area2 = np.linalg.norm(np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]), axis=1)  # twice the area
    height = area2 / np.maximum(da.max(axis=1), 1e-12)  # the smallest of the triangle's heights
    ok &= height >= HEIGHT_PER_SIDE * min_side
    return ok


def count_inliers(T: np.ndarray, A: np.ndarray, B: np.ndarray, inlier_m: float) -> np.ndarray:
    """Inliers per hypothesis: T (H, 4, 4) applied to B compared with A, as one matrix product.

    |R b + t - a|^2 = |a|^2 + |b|^2 + |t|^2 - 2 a.R b - 2 a.t + 2 b.R^T t: the terms that mix a match
    with a hypothesis are a row [a (x) b, a, b] of the match times a column [vec R, t, -R^T t] of the
    hypothesis (in float64 the cancellation costs ~1e-13 m^2 at 100 m, far below any threshold)."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    X = np.hstack([(A[:, :, None] * B[:, None, :]).reshape(-1, 9), A, B])  # (M, 15)
    W = np.hstack([R.reshape(-1, 9), t, -np.einsum("hji,hj->hi", R, t)])  # (H, 15)
    base = np.einsum("ij,ij->i", A, A) + np.einsum("ij,ij->i", B, B)
    tt = np.einsum("ij,ij->i", t, t)
    counts = np.empty(len(T), np.int64)
    step = max(1, CHUNK_ELEMENTS // max(len(A), 1))
    for s in range(0, len(T), step):
        d2 = base[:, None] + tt[None, s : s + step] - 2.0 * (X @ W[s : s + step].T)
        counts[s : s + step] = np.count_nonzero(d2 <= inlier_m**2, axis=0)
    return counts


def triangle_ransac(A: np.ndarray, B: np.ndarray, params: dict, rng: np.random.Generator) -> RansacResult:
    """Pose T with T @ B ~= A from matched 3D points A (M, 3) of scan a and B (M, 3) of scan b.

    ``ransac_iterations`` triples are drawn at once; the filters keep the congruent non-degenerate
    ones, Horn gives each a pose, the pose with the most inliers (the first of equals) is refined."""
    M = len(A)
    none = np.zeros(M, bool)
    if M < 3:
        return RansacResult(None, none, None, 0, f"only {M} matches (< 3)")
    iterations = int(params["ransac_iterations"])
    triples = rng.integers(0, M, size=(iterations, 3))
    triples = triples[triangle_filter(A, B, triples, params["min_triangle_side_m"], params["side_tolerance_m"])]
    if len(triples) == 0:
        return RansacResult(
            None, none, None, 0,
            f"none of {iterations} sampled triangles of {M} matches had sides >= {params['min_triangle_side_m']} m "
            f"that agree within {params['side_tolerance_m']} m",
        )  # fmt: skip
    T = horn_batch(B[triples], A[triples])
    counts = count_inliers(T, A, B, params["inlier_m"])
    T_best = T[int(np.argmax(counts))]  # the first of equals: deterministic
    inliers = _inliers(T_best, A, B, params["inlier_m"])
    for _ in range(REFINE_ROUNDS):  # least squares on the inliers until the set settles
        if inliers.sum() < 3:
            break
        T_best = horn(B[inliers], A[inliers])
        new = _inliers(T_best, A, B, params["inlier_m"])
        if np.array_equal(new, inliers):
            break
        inliers = new
    d = se3.transform_points(T_best, B[inliers]) - A[inliers]
    rms = float(np.sqrt(np.mean(np.einsum("ij,ij->i", d, d)))) if inliers.any() else None
    return RansacResult(T_best, inliers, rms, len(triples))


def _inliers(T: np.ndarray, A: np.ndarray, B: np.ndarray, inlier_m: float) -> np.ndarray:
    d = se3.transform_points(T, B) - A
    return np.einsum("ij,ij->i", d, d) <= inlier_m**2


# -- free-space verification ---------------------------------------------------------------------------


class FreeSpace:
    """What a scan saw through: the nearest range per direction bin (FREE_SPACE_BIN_DEG square bins of
    azimuth and elevation about the scanner's origin), and an even subsample of its points.

    A point of another scan, put into this frame by a candidate pose, that lies nearer than this
    scan's nearest surface in its direction (by more than a tolerance) sits where this scan's rays
    passed freely: the pose contradicts this scan. The nearest range per bin keeps the test
    conservative at depth edges (a bin holding a foreground edge and the background behind it)."""

    def __init__(self, xyz: np.ndarray):
        xyz = np.asarray(xyz, dtype=float)
        self.step = np.radians(FREE_SPACE_BIN_DEG)
        self.shape = (int(np.ceil(np.pi / self.step)), int(np.ceil(2 * np.pi / self.step)))
        bins, r, _ = self._bins(xyz)
        nearest = np.full(self.shape[0] * self.shape[1], np.inf)
        np.minimum.at(nearest, bins, r)
        self.nearest = nearest
        stride = max(1, int(np.ceil(len(xyz) / FREE_SPACE_SAMPLE)))
        self.sample = xyz[::stride].copy()

    def _bins(self, xyz):
        """Direction bins and ranges of the points beyond the minimum range, and which points those are."""
        r = np.linalg.norm(xyz, axis=1)
        keep = r > FREE_SPACE_MIN_RANGE_M
        xyz, r = xyz[keep], r[keep]
        elevation = np.arcsin(np.clip(xyz[:, 2] / r, -1.0, 1.0))
        azimuth = np.arctan2(xyz[:, 1], xyz[:, 0])
        i = np.clip(((elevation + np.pi / 2) / self.step).astype(np.int64), 0, self.shape[0] - 1)
        j = np.clip(((azimuth + np.pi) / self.step).astype(np.int64), 0, self.shape[1] - 1)
        return i * self.shape[1] + j, r, keep

    def _surface(self, points: np.ndarray):
        """For the points beyond the minimum range (this scan's frame): which they are, their ranges, and
        the nearest surface this scan measured in their directions (inf where it measured none)."""
        bins, r, keep = self._bins(points)
        return np.flatnonzero(keep), r, self.nearest[bins]

    def violation(self, T_this_other: np.ndarray, other_points: np.ndarray, tolerance_m: float) -> float:
        """Share of ``other_points`` (other frame) in directions this scan saw, that lie in its free space."""
        _, r, surface = self._surface(se3.transform_points(T_this_other, other_points))
        seen = np.isfinite(surface)
        return float(np.count_nonzero(r[seen] < surface[seen] - tolerance_m) / max(np.count_nonzero(seen), 1))

    def seen_through(self, points: np.ndarray, tolerance_m: float) -> np.ndarray:
        """Per point (this scan's frame): does it lie in this scan's free space (nearer than the nearest
        surface the scan measured in its direction, by more than the tolerance)? Directions with no
        return (outside the field of view) and points within the minimum range are not judged (False)."""
        points = np.asarray(points, dtype=float)
        out = np.zeros(len(points), bool)
        keep, r, surface = self._surface(points)
        out[keep] = np.isfinite(surface) & (r < surface - tolerance_m)
        return out


def free_space_violation(fa: FreeSpace, fb: FreeSpace, T_a_b: np.ndarray, tolerance_m: float) -> float:
    """The larger of b's points in a's free space and a's points in b's (a pose must satisfy both)."""
    return max(
        fa.violation(T_a_b, fb.sample, tolerance_m), fb.violation(se3.inverse(T_a_b), fa.sample, tolerance_m)
    )


# -- pairs ---------------------------------------------------------------------------------------------


def pair_params(params: dict, a: str, b: str) -> dict:
    """Effective parameters of pair (a, b): the stage's, then the first matching ``pairs`` override."""
    out = {k: params[k] for k in PAIR_KEYS}
    for override in params.get("pairs") or []:
        if sorted(override["pair"]) == sorted([a, b]):
            out.update({k: v for k, v in override.items() if k != "pair"})
            break
    return out


def register_pair(fa: Features, fb: Features, params: dict, matches=None, free_space=None) -> dict:
    """Register b onto a. ``params``: the pair's effective parameters (:func:`pair_params`);
    ``free_space``: (FreeSpace of a, of b) to verify each pose, or None to skip the test.

    A pose with enough inliers that fails the free-space test is rejected, its inliers are set
    aside and RANSAC runs again on the other matches (at most VERIFY_ROUNDS poses), which recovers
    the true pose when a repeated structure (pilasters, a wall texture) outvotes it.
    Returns ``status``, ``reason``, ``T_a_b`` (rows or None), ``matches``, ``inliers``, ``rms_m``,
    ``triangles``, ``free_space_violation``, ``rejected`` and ``seconds`` (matching + RANSAC)."""
    t0 = time.perf_counter()
    ia, ib = matches if matches is not None else match_features(fa, fb, params["ratio"])
    A, B = fa.points[ia], fb.points[ib]
    rng = np.random.default_rng(params["seed"])
    record = {"status": "failed", "reason": None, "T_a_b": None, "matches": int(len(ia)), "inliers": 0,
              "rms_m": None, "triangles": 0, "free_space_violation": None, "rejected": []}  # fmt: skip
    active = np.arange(len(ia))
    rejected = record["rejected"]
    reason = None
    for _ in range(VERIFY_ROUNDS):
        result = triangle_ransac(A[active], B[active], params, rng)
        n_in = int(result.inliers.sum())
        record["triangles"] += result.triangles
        record.update(inliers=n_in, rms_m=None if result.rms_m is None else round(result.rms_m, 6))
        if result.T is None:
            reason = result.reason
            break
        if n_in < params["min_inliers"]:
            reason = f"only {n_in} inliers (< {params['min_inliers']}) of {len(active)} matches"
            break
        if free_space is not None:
            violation = round(free_space_violation(*free_space, result.T, params["free_space_tolerance_m"]), 6)
            record["free_space_violation"] = violation
            if violation > params["max_free_space_violation"]:
                rejected.append({"inliers": n_in, "free_space_violation": violation})
                active = active[~result.inliers]
                continue
        record.update(status="registered", T_a_b=se3.to_rows(result.T))
        break
    if record["status"] == "failed":
        record["free_space_violation"] = None
        if rejected:
            first = rejected[0]
            what = (
                f"{len(rejected)} pose(s) rejected by the free-space test (the first, with {first['inliers']} inliers, "
                f"put {first['free_space_violation'] * 100:.1f} % of the points in the other scan's free space, "
                f"> {params['max_free_space_violation'] * 100:g} %)"
            )
            reason = f"{what}; then {reason}" if reason else what
        record["reason"] = reason
    record["seconds"] = time.perf_counter() - t0
    return record


# -- the campaign --------------------------------------------------------------------------------------


class ScanCache:
    """Per scan, loaded on first use through ``load(scan_id) -> (Panorama, xyz)``: its features (per
    ``max_features``) and its FreeSpace. The points themselves are not kept (a campaign can be large)."""

    def __init__(self, load):
        self._load = load
        self._features: dict = {}
        self._free: dict = {}
        self.seconds: dict = {}

    def features(self, scan_id: str, max_features: int) -> Features:
        key = (scan_id, int(max_features))
        if key not in self._features:
            t0 = time.perf_counter()
            pano, xyz = self._load(scan_id)
            self._features[key] = detect_features(pano, xyz, max_features)
            self.seconds[key] = time.perf_counter() - t0
            if scan_id not in self._free:
                self._free[scan_id] = FreeSpace(xyz)
            log.info("%s: %d features (%.2f s)", scan_id, len(self._features[key]), self.seconds[key])
        return self._features[key]

    def free_space(self, scan_id: str) -> FreeSpace:
        if scan_id not in self._free:
            self._free[scan_id] = FreeSpace(self._load(scan_id)[1])
        return self._free[scan_id]


def register_campaign(scan_ids: list[str], candidates: list[dict], params: dict, cache: ScanCache) -> dict:
    """Register the candidate pairs, then try to reconnect scans the registered pairs leave apart.

    ``candidates``: [{"pair": [a, b], "kind": ...}] with a before b in ``scan_ids`` (campaign order,
    the first the reference). Returns the pairs document (registration/fbr.json)."""
    order = {s: i for i, s in enumerate(scan_ids)}
    matches_cache: dict = {}

    def matches(a: str, b: str, p: dict):
        key = (a, b, p["max_features"], p["ratio"])
        if key not in matches_cache:
            fa, fb = cache.features(a, p["max_features"]), cache.features(b, p["max_features"])
            t0 = time.perf_counter()
            matches_cache[key] = (match_features(fa, fb, p["ratio"]), time.perf_counter() - t0)
        return matches_cache[key]

    def _n_matches(s: str, c: str) -> int:
        a, b = _ordered(s, c, order)
        return len(matches(a, b, pair_params(params, a, b))[0][0])

    def run(a: str, b: str, kind: str) -> dict:
        p = pair_params(params, a, b)
        (ia, ib), t_match = matches(a, b, p)
        fa, fb = cache.features(a, p["max_features"]), cache.features(b, p["max_features"])
        use_free = p["max_free_space_violation"] < 1
        free = (cache.free_space(a), cache.free_space(b)) if use_free else None
        record = register_pair(fa, fb, p, (ia, ib), free)
        seconds = record.pop("seconds") + t_match
        feature_seconds = cache.seconds[(a, p["max_features"])] + cache.seconds[(b, p["max_features"])]
        log.info(
            "%s-%s (%s): %s, %d matches, %d inliers, rms %s, %.2f s matching + RANSAC (+ %.2f s features)%s",
            a, b, kind, record["status"], record["matches"], record["inliers"],
            "-" if record["rms_m"] is None else f"{record['rms_m'] * 100:.2f} cm", seconds, feature_seconds,
            f": {record['reason']}" if record["reason"] else "",
        )  # fmt: skip
        return {"pair": [a, b], "kind": kind, **record, "params": p}

    pairs = []
    seen = set()
    for c in candidates:
        a, b = _ordered(*c["pair"], order)
        if (a, b) in seen:
            continue
        seen.add((a, b))
        pairs.append(run(a, b, c["kind"]))

    attempts = []
    budget = {s: int(params["reconnect_candidates"]) for s in scan_ids}  # reconnect tries left per scan
    grown = True
    while grown:
        grown = False
        connected = _component(scan_ids[0], pairs)
        for s in (s for s in scan_ids if s not in connected):
            others = [c for c in scan_ids if c in connected and _ordered(s, c, order) not in seen]
            others.sort(key=lambda c: (-_n_matches(s, c), order[c]))
            for c in others[: budget[s]]:
                budget[s] -= 1
                seen.add(_ordered(s, c, order))
                record = run(*_ordered(s, c, order), "reconnect")
                if record["status"] == "registered":
                    pairs.append(record)
                    grown = True
                    break
                attempts.append(record)
            if grown:
                break  # the reference's component grew: recompute what is still apart

    counts = {s: len(cache.features(s, params["max_features"])) for s in scan_ids}
    return {"pairs": pairs, "attempts": attempts, "features": counts}


def _ordered(s: str, c: str, order: dict) -> tuple[str, str]:
    return (s, c) if order[s] < order[c] else (c, s)


def _component(root: str, pairs: list[dict]) -> set:
    adjacency: dict = {}
    for p in pairs:
        if p["status"] == "registered":
            a, b = p["pair"]
            adjacency.setdefault(a, set()).add(b)
            adjacency.setdefault(b, set()).add(a)
    seen, stack = {root}, [root]
    while stack:
        for n in sorted(adjacency.get(stack.pop(), ())):
            if n not in seen:
                seen.add(n)
                stack.append(n)
    return seen


def chain_poses(scan_ids: list[str], pairs: list[dict], T_site_reference: np.ndarray) -> dict:
    """T_site_scan for every scan reachable from the reference over registered pairs.

    A spanning tree grown from the reference (Prim's order): at each step the edge from a placed to an
    unplaced scan that is sequential, then has the most inliers, then comes first in campaign order."""
    order = {s: i for i, s in enumerate(scan_ids)}
    edges = [p for p in pairs if p["status"] == "registered"]
    poses = {scan_ids[0]: np.asarray(T_site_reference, dtype=float)}
    while True:
        best = None
        for p in edges:
            a, b = p["pair"]
            if (a in poses) == (b in poses):
                continue
            key = (p["kind"] != "sequential", -p["inliers"], order[a], order[b])
            if best is None or key < best[0]:
                best = (key, p)
        if best is None:
            break
        p = best[1]
        a, b = p["pair"]
        T_a_b = np.asarray(p["T_a_b"], dtype=float)
        if a in poses:
            poses[b] = poses[a] @ T_a_b
        else:
            poses[a] = poses[b] @ se3.inverse(T_a_b)
    return {s: poses[s] for s in scan_ids if s in poses}


def check_params(params: dict | None, scan_ids: list[str], source: str = "params") -> dict:
    """The stage's parameters with defaults filled in, every value and per-pair override checked."""
    params = {} if params is None else params
    if not isinstance(params, dict):
        raise ScanflowError(source, None, f"expected a mapping of FBR parameters, got {type(params).__name__}")
    out = {**DEFAULTS, **STAGE_DEFAULTS, "pairs": []}
    unknown = sorted(set(params) - set(out))
    if unknown:
        raise ScanflowError(source, unknown[0], f"unknown FBR parameter (known: {', '.join(sorted(out))})")
    out.update(copy.deepcopy(params))
    _check_values(out, source, "")
    if not isinstance(out["projection"], str) or not out["projection"]:
        raise ScanflowError(source, "projection", f"expected a projection name or 'grid', got {out['projection']!r}")
    if not isinstance(out["pairs"], list):
        raise ScanflowError(source, "pairs", "expected a list of per-pair overrides [{pair: [a, b], ...}]")
    for i, override in enumerate(out["pairs"]):
        where = f"pairs[{i}]"
        pair = override.get("pair") if isinstance(override, dict) else None
        if not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]:
            raise ScanflowError(source, f"{where}.pair", "expected two different scan ids [a, b]")
        for s in pair:
            if s not in scan_ids:
                raise ScanflowError(source, f"{where}.pair", f"unknown scan {s!r} (scans: {', '.join(scan_ids)})")
        bad = sorted(set(override) - set(PAIR_KEYS) - {"pair"})
        if bad:
            allowed = ", ".join(PAIR_KEYS)
            raise ScanflowError(source, f"{where}.{bad[0]}", f"not a per-pair parameter (allowed: {allowed})")
        _check_values({**{k: out[k] for k in PAIR_KEYS}, **override}, source, f"{where}.")
    return out


def _check_values(p: dict, source: str, prefix: str) -> None:
    def number(key, ok, what):
        v = p[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or not ok(v):
            raise ScanflowError(source, prefix + key, f"must be {what}, got {v!r}")

    number("ratio", lambda v: 0 < v <= 1, "a number in (0, 1]")
    for key in ("inlier_m", "min_triangle_side_m", "side_tolerance_m", "free_space_tolerance_m"):
        number(key, lambda v: v > 0, "a positive number of metres")
    number("max_free_space_violation", lambda v: 0 <= v <= 1, "a fraction from 0 to 1 (1: no test)")
    for key, low in (("ransac_iterations", 1), ("min_inliers", 3), ("max_features", 0), ("seed", 0)):
        number(key, lambda v, low=low: v == int(v) and v >= low, f"a whole number >= {low}")
    if "reconnect_candidates" in p:
        number("reconnect_candidates", lambda v: v == int(v) and v >= 0, "a whole number >= 0")
