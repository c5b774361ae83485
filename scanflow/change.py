"""Change detection between two registered campaigns of a site (monitoring, issue #20).

M3C2 (Lague, Brodu and Leroux 2013) by py4dgeo: at core points on a regular spacing of the earlier
model, the normal from the earlier points within the normal scale, then the mean position of each
campaign's points in a cylinder along it; the distance is the later minus the earlier, along the normal
oriented towards the scanner that saw the core point (positive: the later surface stands in front,
towards the room). Its level of detection at confidence c is Lague's

    LoD = z_c (sqrt(s1^2 / n1 + s2^2 / n2) + sigma_reg)

with the spreads s and counts n of both cylinders and sigma_reg, the registration uncertainty along the
normal at that point: the epoch registration's covariance and both campaigns' pose covariances
propagated to the point (for each campaign, its largest over the scans: the point's scans are not known
after the merge), added in quadrature.

Where M3C2 finds no counterpart, the other campaign's scans decide: a core point of the earlier model
whose place a later scan saw through (it measured a surface beyond it) is **gone**; a core point of the
later model with no earlier point near it, whose place an earlier scan saw through, is **new**; the rest
are not comparable (not seen by the other campaign). Gone and new are significant changes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from scanflow import se3
from scanflow.errors import ScanflowError

log = logging.getLogger("scanflow.change")

COMPARED, GONE, NEW, NOT_COMPARABLE = 0, 1, 2, 3
KIND_NAMES = {COMPARED: "compared", GONE: "gone", NEW: "new", NOT_COMPARABLE: "not comparable"}


@dataclass
class Epoch:
    """One campaign in the earlier site frame: per scan its points (scanner frame) and the pose that puts
    them in the earlier site frame, and the 6x6 covariance of that pose's own registration (right
    perturbation in the scan frame) where it has one."""

    clouds: dict
    poses: dict
    covariances: dict

    def origins(self) -> np.ndarray:
        return np.array([T[:3, 3] for T in self.poses.values()])


@dataclass
class Result:
    xyz: np.ndarray
    normal: np.ndarray
    distance_m: np.ndarray
    lod_m: np.ndarray
    significant: np.ndarray
    kind: np.ndarray
    spread_m: np.ndarray  # (N, 2): earlier, later
    samples: np.ndarray  # (N, 2)
    registration_sigma_m: np.ndarray
    notes: dict

    def __len__(self) -> int:
        return len(self.xyz)

    def summary(self) -> dict:
        n = len(self)
        compared = self.kind == COMPARED
        counts = {KIND_NAMES[k]: int(np.count_nonzero(self.kind == k)) for k in KIND_NAMES}
        lod = self.lod_m[compared & np.isfinite(self.lod_m)]
        d = self.distance_m[compared & (self.significant == 1)]
        return {
            "core_points": n,
            "significant_fraction": float(np.count_nonzero(self.significant) / n) if n else 0.0,
            "significant_of_compared": float(np.count_nonzero(self.significant[compared]) / max(np.count_nonzero(compared), 1)),
            "kinds": counts,
            "lod_m": {"median": _q(lod, 50), "p5": _q(lod, 5), "p95": _q(lod, 95)},
            "registration_sigma_m": {"median": _q(self.registration_sigma_m[compared], 50),
                                     "max": float(np.max(self.registration_sigma_m)) if n else None},  # fmt: skip
            "significant_distance_m": {"min": _q(d, 0), "max": _q(d, 100),
                                       "loss": int(np.count_nonzero(d < 0)), "gain": int(np.count_nonzero(d > 0))},  # fmt: skip
            **self.notes,
        }


def _q(values: np.ndarray, q: float):
    return float(np.percentile(values, q)) if len(values) else None


# -- the clouds ----------------------------------------------------------------------------------------------


def thin(xyz: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of one real point (the first, in order) per cube of edge ``spacing`` (cubes from the cloud's
    lowest corner); all for 0."""
    from scanflow.pairgraph import first_per_voxel

    if spacing <= 0 or len(xyz) == 0:
        return np.arange(len(xyz))
    return first_per_voxel(np.floor((xyz - xyz.min(axis=0)) / spacing).astype(np.int64))


def merged(epoch: Epoch, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The campaign's points in the earlier site frame, thinned, and each point's scan (index in order)."""
    parts, scans = [], []
    for k, (s, xyz) in enumerate(epoch.clouds.items()):
        parts.append(se3.transform_points(epoch.poses[s], xyz))
        scans.append(np.full(len(xyz), k, np.int32))
    xyz = np.concatenate(parts)
    scan = np.concatenate(scans)
    keep = thin(xyz, spacing)
    return xyz[keep], scan[keep]


# -- registration uncertainty ------------------------------------------------------------------------------


def normal_sigma(points: np.ndarray, normals: np.ndarray, T: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The standard deviation along each normal of where a point lands, when the pose T (frame f -> the
    points' frame) is perturbed on the right by a 6-vector of covariance C (rotation, translation in f):
    p = T Exp(xi) q  gives  dn = (q x m) . omega + m . v  with q = inv(T) p and m = R^T n."""
    J = se3.plane_jacobian(se3.transform_points(se3.inverse(T), points), normals, T[:3, :3])
    return np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", J, np.asarray(C, float), J), 0.0))


def registration_sigma(points, normals, earlier: Epoch, later: Epoch, T_epoch, C_epoch, floor_m: float) -> np.ndarray:
    """Per point, the 1-sigma registration uncertainty along its normal (see the module's docstring)."""
    var = np.zeros(len(points))
    if C_epoch is not None:
        var += normal_sigma(points, normals, T_epoch, C_epoch) ** 2
    for epoch in (earlier, later):
        worst = np.zeros(len(points))
        for s, C in epoch.covariances.items():
            if s in epoch.poses and C is not None:
                worst = np.maximum(worst, normal_sigma(points, normals, epoch.poses[s], C))
        var += worst**2
    return np.maximum(np.sqrt(var), floor_m)


# -- free space --------------------------------------------------------------------------------------------


def seen_through(points: np.ndarray, epoch: Epoch, tolerance_m: float) -> np.ndarray:
    """Whether some scan of ``epoch`` measured a surface beyond each point (earlier site frame), by more
    than the tolerance, in the point's direction: its rays passed freely where the point is."""
    from scanflow.fbr import FreeSpace

    out = np.zeros(len(points), bool)
    for s, xyz in epoch.clouds.items():
        free = FreeSpace(xyz)
        out |= free.seen_through(se3.transform_points(se3.inverse(epoch.poses[s]), points), tolerance_m)
    return out


# -- M3C2 ------------------------------------------------------------------------------------------------


def _quiet_py4dgeo():
    """py4dgeo logs to its own file in the working directory and to stdout: into the stage's log instead."""
    import py4dgeo

    logger = logging.getLogger("py4dgeo")
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
        handler.close()
    logger.propagate = True
    logger.setLevel(logging.WARNING)
    return py4dgeo


def m3c2(earlier_xyz, later_xyz, core, origins_of_core, params: dict):
    """py4dgeo's M3C2: distances, their spreads and counts, at ``core``; the normals oriented towards
    ``origins_of_core`` (each core point's scanner)."""
    py4dgeo = _quiet_py4dgeo()
    e1, e2 = py4dgeo.Epoch(np.ascontiguousarray(earlier_xyz)), py4dgeo.Epoch(np.ascontiguousarray(later_xyz))
    algorithm = py4dgeo.M3C2(epochs=(e1, e2), corepoints=np.ascontiguousarray(core),
                             normal_radii=(float(params["normal_radius_m"]),),
                             cyl_radius=float(params["cylinder_radius_m"]),
                             max_distance=float(params["max_distance_m"]), registration_error=0.0,
                             robust_aggr=params["aggregation"] == "median")  # fmt: skip
    normals = np.array(algorithm.directions(), dtype=float)
    flip = np.einsum("ij,ij->i", normals, origins_of_core - core) < 0
    normals[flip] *= -1
    algorithm.corepoint_normals = normals
    distances, uncertainties = algorithm.run()
    spread = np.stack([uncertainties["spread1"], uncertainties["spread2"]], axis=1)
    samples = np.stack([uncertainties["num_samples1"], uncertainties["num_samples2"]], axis=1)
    return normals, np.asarray(distances, float), spread.astype(float), samples.astype(np.int64)


def detect(earlier: Epoch, later: Epoch, T_epoch: np.ndarray, C_epoch, params: dict) -> Result:
    """Core points, distances, levels of detection and kinds (see the module's docstring); ``later``'s
    poses already put its scans in the earlier site frame; ``T_epoch`` (later site -> earlier site) and
    ``C_epoch`` are the epoch registration's, for its share of the uncertainty."""
    from scipy.spatial import cKDTree
    from scipy.stats import norm

    e_xyz, e_scan = merged(earlier, params["point_spacing_m"])
    l_xyz, l_scan = merged(later, params["point_spacing_m"])
    if len(e_xyz) == 0 or len(l_xyz) == 0:
        raise ScanflowError(None, "change", "a campaign has no points")
    log.info("points: earlier %d, later %d (thinned to %.3g m)", len(e_xyz), len(l_xyz), params["point_spacing_m"])
    core_i = thin(e_xyz, params["core_spacing_m"])
    core = e_xyz[core_i]
    e_origins, l_origins = earlier.origins(), later.origins()
    normals, distance, spread, samples = m3c2(e_xyz, l_xyz, core, e_origins[e_scan[core_i]], params)
    enough = (samples >= params["min_points"]).all(axis=1) & np.isfinite(distance)
    distance[~enough] = np.nan
    kind = np.where(enough, COMPARED, NOT_COMPARABLE).astype(np.uint8)
    # No later counterpart: gone where a later scan saw through the place.
    lonely = np.flatnonzero(~enough & (samples[:, 1] == 0))
    kind[lonely[seen_through(core[lonely], later, params["free_space_tolerance_m"])]] = GONE
    log.info("%d core points of the earlier model: %d compared, %d gone", len(core), np.count_nonzero(enough),
             np.count_nonzero(kind == GONE))  # fmt: skip

    # Later surfaces with no earlier point near: new where an earlier scan saw through the place.
    l_core_i = thin(l_xyz, params["core_spacing_m"])
    d_near, _ = cKDTree(e_xyz).query(l_xyz[l_core_i], distance_upper_bound=params["max_distance_m"], workers=-1)
    far = l_core_i[~np.isfinite(d_near)]
    new_xyz = l_xyz[far]
    new_kind = np.where(seen_through(new_xyz, earlier, params["free_space_tolerance_m"]), NEW, NOT_COMPARABLE)
    new_normals = _normals_towards(l_xyz, new_xyz, l_origins[l_scan[far]], params["normal_radius_m"])
    log.info("%d later surface points with no earlier point within %.3g m: %d new", len(far), params["max_distance_m"],
             np.count_nonzero(new_kind == NEW))  # fmt: skip

    xyz = np.concatenate([core, new_xyz])
    normal = np.concatenate([normals, new_normals])
    kind = np.concatenate([kind, new_kind.astype(np.uint8)])
    distance = np.concatenate([distance, np.full(len(far), np.nan)])
    spread = np.concatenate([spread, np.full((len(far), 2), np.nan)])
    samples = np.concatenate([samples, np.zeros((len(far), 2), np.int64)])
    sigma_reg = registration_sigma(xyz, normal, earlier, later, T_epoch, C_epoch, params["registration_sigma_floor_m"])
    sigma_cov = sigma_reg[kind == COMPARED]
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma_mean = np.sqrt(spread[:, 0] ** 2 / samples[:, 0] + spread[:, 1] ** 2 / samples[:, 1])
    stable_sigma = stable_registration_sigma(distance[kind == COMPARED], sigma_mean[kind == COMPARED])
    log.info("registration sigma along the normals: median %.3g mm from the covariances, %.3g mm from the "
             "distances on the stable majority", 1000 * np.median(sigma_reg), 1000 * stable_sigma)  # fmt: skip
    if params["registration_from_stable"]:
        sigma_reg = np.maximum(sigma_reg, stable_sigma)
    z = float(norm.ppf(0.5 + params["confidence"] / 2))
    lod = z * (sigma_mean + sigma_reg)
    lod[kind != COMPARED] = np.nan
    significant = ((kind == COMPARED) & (np.abs(distance) > lod)) | (kind == GONE) | (kind == NEW)
    notes = {"registration_sigma_from_covariances_m": float(np.median(sigma_cov)) if len(sigma_cov) else None,
             "registration_sigma_from_stable_m": stable_sigma, "z": z,
             "points": {"earlier": int(len(e_xyz)), "later": int(len(l_xyz))}}  # fmt: skip
    return Result(xyz, normal, distance, lod, significant.astype(np.uint8), kind, spread, samples, sigma_reg, notes)


def stable_registration_sigma(distance: np.ndarray, sigma_mean: np.ndarray) -> float:
    """The registration error as the distances on stable surfaces show it (Lague et al. 2013, 4.3): the
    robust spread (1.4826 MAD; the changed minority does not move it) of the compared distances, less
    what the cylinders' own spreads explain."""
    ok = np.isfinite(distance) & np.isfinite(sigma_mean)
    if np.count_nonzero(ok) < 10:
        return 0.0
    d = distance[ok]
    robust = 1.4826 * np.median(np.abs(d - np.median(d)))
    return float(np.sqrt(max(robust**2 - np.median(sigma_mean[ok] ** 2), 0.0)))


def _normals_towards(cloud: np.ndarray, at: np.ndarray, origins: np.ndarray, radius: float) -> np.ndarray:
    """Normals at ``at`` from the points of ``cloud`` within ``radius`` (smallest principal axis), turned
    towards ``origins``; (0, 0, 0) where fewer than three points are near."""
    from scipy.spatial import cKDTree

    out = np.zeros((len(at), 3))
    if len(at) == 0:
        return out
    tree = cKDTree(cloud)
    for i, neighbours in enumerate(tree.query_ball_point(at, radius, workers=-1)):
        if len(neighbours) >= 3:
            P = cloud[neighbours] - cloud[neighbours].mean(axis=0)
            out[i] = np.linalg.eigh(P.T @ P)[1][:, 0]
    flip = np.einsum("ij,ij->i", out, origins - at) < 0
    out[flip] *= -1
    return out


EXTRA_DIMS = [  # name, type, description (LAS extra bytes: 32 characters at most)
    ("distance_m", "f4", "M3C2 distance later - earlier"),
    ("lod_m", "f4", "level of detection (confidence)"),
    ("significant", "u1", "1: |distance| > lod, gone, new"),
    ("kind", "u1", "0 cmp 1 gone 2 new 3 not comp."),
    ("normal_x", "f4", "M3C2 normal x"),
    ("normal_y", "f4", "M3C2 normal y"),
    ("normal_z", "f4", "M3C2 normal z"),
    ("registration_sigma_m", "f4", "registration 1-sigma on normal"),
]


def write_laz(path: str, result: Result) -> None:
    """The core points as LAZ (LAS 1.4, point format 6, 0.1 mm) with the change as extra dimensions."""
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dims([laspy.ExtraBytesParams(n, t, description=d) for n, t, d in EXTRA_DIMS])
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    header.offsets = np.floor(result.xyz.min(axis=0)) if len(result) else np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = result.xyz[:, 0], result.xyz[:, 1], result.xyz[:, 2]
    las.distance_m = result.distance_m.astype(np.float32)
    las.lod_m = result.lod_m.astype(np.float32)
    las.significant = result.significant
    las.kind = result.kind
    for k, axis in enumerate("xyz"):
        las[f"normal_{axis}"] = result.normal[:, k].astype(np.float32)
    las.registration_sigma_m = result.registration_sigma_m.astype(np.float32)
    from scanflow.files import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a path ending .part would be written uncompressed
        las.write(f, do_compress=True, laz_backend=laspy.LazBackend.Lazrs)



def read_change_laz(path: str) -> dict:
    """change.laz back as arrays: xyz, distance_m, lod_m, significant, kind."""
    import laspy

    try:
        las = laspy.read(path)
        return {"xyz": np.column_stack([las.x, las.y, las.z]).astype(float),
                "distance_m": np.asarray(las.distance_m, float), "lod_m": np.asarray(las.lod_m, float),
                "significant": np.asarray(las.significant, np.uint8), "kind": np.asarray(las.kind, np.uint8)}  # fmt: skip
    except FileNotFoundError:
        raise ScanflowError(path, None, "file not found") from None
    except (AttributeError, ValueError, laspy.errors.LaspyException) as e:
        raise ScanflowError(path, None, f"not a change LAZ of the change stage: {e}") from None
