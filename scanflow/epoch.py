"""Registering a later campaign of a site onto an earlier one (monitoring, issue #20).

Both campaigns are registered already (their global poses); what is left is one rigid transform
T_earlier_site (later site frame -> earlier site frame). It is found in two steps:

1. coarse, by feature-based registration (scanflow.fbr) of scans of the later campaign against scans
   of the earlier: the pair with the most inliers gives T_earlier_site = T_E_a T_a_b inv(T_L_b);
2. fine, by point-to-plane ICP of the whole later model onto the whole earlier one (Open3D), with
   Tukey's biweight: residuals beyond the kernel's scale get no weight, so that what changed between
   the campaigns (a lost plaster patch, a bulge, a scaffold) does not pull the alignment. The same ICP
   without the kernel is run beside it for comparison.

The transform's covariance comes from a jackknife over the later scans (each left out in turn); the formal
one, the point-to-plane normal equations' inverse scaled by the weighted residual variance, is reported
beside it (it takes every point as independent and is far too small). Both are a perturbation on the right
of T_earlier_site (in the later site frame), order rotation (rad) then translation (m), as the pose
covariances of CONTRACT.md.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from scanflow import se3
from scanflow.errors import ScanflowError

log = logging.getLogger("scanflow.epoch")


@dataclass(frozen=True)
class IcpStage:
    max_correspondence_m: float
    tukey_m: float
    iterations: int


def merged_model(clouds: dict[str, np.ndarray], poses: dict[str, np.ndarray], voxel_m: float):
    """The scans (scanner frame) moved by their poses and reduced to one mean point per ``voxel_m`` cube,
    as an Open3D cloud; also the number of points before the reduction."""
    import open3d as o3d

    parts = [se3.transform_points(poses[s], xyz) for s, xyz in clouds.items()]
    xyz = np.concatenate(parts) if parts else np.zeros((0, 3))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    if voxel_m > 0:
        cloud = cloud.voxel_down_sample(voxel_m)
    return cloud, len(xyz)


def with_normals(cloud, radius_m: float, max_nn: int = 30):
    import open3d as o3d

    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    return cloud


def icp(source, target, T_init: np.ndarray, stages: list[IcpStage], robust: bool) -> tuple[np.ndarray, list[dict]]:
    """Point-to-plane ICP of ``source`` onto ``target`` (which has normals) over coarse-to-fine stages;
    ``robust``: Tukey's biweight at each stage's scale, else plain least squares."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    T = np.array(T_init, dtype=float)
    history = []
    for stage in stages:
        kernel = reg.TukeyLoss(k=stage.tukey_m) if robust else None
        estimation = (
            reg.TransformationEstimationPointToPlane(kernel) if kernel else reg.TransformationEstimationPointToPlane()
        )
        result = reg.registration_icp(
            source, target, stage.max_correspondence_m, T, estimation,
            reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=stage.iterations),
        )  # fmt: skip
        # Open3D's ICP differs run to run in the last bits: snapped (and its figures rounded) so that two
        # runs write the same bytes.
        T = se3.snap(result.transformation)
        history.append({"max_correspondence_m": stage.max_correspondence_m, "tukey_m": stage.tukey_m if robust else None,
                        "fitness": round(float(result.fitness), 12), "inlier_rmse_m": round(float(result.inlier_rmse), 12)})  # fmt: skip
    return T, history


def point_to_plane(source, target, T: np.ndarray, max_distance_m: float):
    """Per source point (moved by T): the signed distance to its nearest target point's tangent plane,
    NaN where that point is farther than ``max_distance_m``; also the target normals used."""
    from scipy.spatial import cKDTree

    src = se3.transform_points(T, np.asarray(source.points))
    tgt = np.asarray(target.points)
    normals = np.asarray(target.normals)
    d, j = cKDTree(tgt).query(src, distance_upper_bound=max_distance_m, workers=-1)
    found = np.isfinite(d)
    r = np.full(len(src), np.nan)
    n = np.zeros_like(src)
    n[found] = normals[j[found]]
    r[found] = np.einsum("ij,ij->i", src[found] - tgt[j[found]], n[found])
    return r, n


def tukey_weights(r: np.ndarray, k: float) -> np.ndarray:
    w = np.zeros_like(r)
    ok = np.isfinite(r) & (np.abs(r) < k)
    w[ok] = (1 - (r[ok] / k) ** 2) ** 2
    return w


def covariance(source, T: np.ndarray, r: np.ndarray, n: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """6x6 covariance of T (right perturbation in the source frame; rotation then translation) from the
    weighted point-to-plane normal equations, and the weighted residual sigma it is scaled by.

    The points are taken as independent, which they are not (neighbouring points share the scanner's
    systematic errors): the figure is a lower bound, and is reported as such."""
    q = np.asarray(source.points)
    use = w > 0
    if np.count_nonzero(use) < 6:
        raise ScanflowError(None, "epoch", "fewer than 6 point pairs carry weight: the covariance is undefined")
    J = se3.plane_jacobian(q[use], n[use], T[:3, :3])
    ww = w[use]
    H = (J * ww[:, None]).T @ J
    sigma2 = float(np.sum(ww * r[use] ** 2) / max(np.sum(ww) - 6, 1.0))
    return np.linalg.inv(H) * sigma2, float(np.sqrt(sigma2))


def transform_difference(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) between two transforms of the same frames."""
    t, r = se3.pose_error(T_a, T_b)
    return float(t), float(np.degrees(r))


# -- the campaigns ---------------------------------------------------------------------------------------


@dataclass
class Campaign:
    """One registered campaign: its site id, the scans' points (scanner frame, by id, campaign order),
    their global poses and a loader of each scan's (Panorama, xyz) for FBR (None: no panoramas)."""

    site: str
    clouds: dict
    poses: dict
    panorama: object = None


def earlier_scan_ids(results: str, earlier: str, config_dir: str = "config/sites") -> list[str]:
    """The earlier campaign's registered scans (the keys of its global poses, campaign order); a campaign
    that does not exist, or has no global poses, is named in one line."""
    from pathlib import Path

    from scanflow.files import read_json

    poses = Path(results, earlier, "poses", "global.json")
    if not poses.exists():
        if not Path(results, earlier).exists() and not Path(config_dir, f"{earlier}.yaml").exists():
            raise ScanflowError(None, "earlier", f"the earlier campaign {earlier!r} does not exist "
                                f"(no {config_dir}/{earlier}.yaml, no {results}/{earlier}/)")  # fmt: skip
        raise ScanflowError(None, "earlier", f"the earlier campaign {earlier!r} has no global poses ({poses} is "
                            f"missing): run it first (make run SITE={earlier})")  # fmt: skip
    data = read_json(poses)
    if not isinstance(data, dict) or not data:
        raise ScanflowError(poses, None, f"the earlier campaign {earlier!r} has no global poses (empty or not "
                            "{scan id: 4x4})")  # fmt: skip
    return list(data)


def read_campaign(site: str, poses_file: str, scans: list[str], scan_ids: list[str]) -> tuple[dict, dict]:
    """One campaign's registered scans, in campaign order: scan id -> points (scanner frame) and scan id ->
    global pose, for the scans with a global pose. A pose naming a scan with no file is an error."""
    from scanflow.files import read_poses
    from scanflow.scanfile import read_scan

    if len(scans) != len(scan_ids):
        raise ScanflowError(None, f"{site} scans", f"{len(scan_ids)} scan ids for {len(scans)} scan files")
    poses = read_poses(poses_file)
    if not poses:
        raise ScanflowError(poses_file, None, f"campaign {site!r} has no global poses")
    path = dict(zip(scan_ids, scans))
    missing = [s for s in poses if s not in path]
    if missing:
        raise ScanflowError(poses_file, missing[0], f"a pose of campaign {site!r} names a scan with no imported file")
    clouds = {s: read_scan(path[s]).validated(path[s]).xyz for s in scan_ids if s in poses}
    return clouds, {s: poses[s] for s in clouds}


def coarse_by_fbr(earlier: Campaign, later: Campaign, params: dict, later_scans: int) -> tuple[np.ndarray, dict]:
    """T_earlier_site from the best FBR pair between the first ``later_scans`` later scans and every earlier
    scan (the most inliers; each pose checked by the free-space test)."""
    from scanflow import fbr

    campaigns = {"earlier": earlier, "later": later}
    cache = fbr.ScanCache(lambda key: campaigns[key[0]].panorama(key[1]))
    p = fbr.pair_params(params, "", "")
    tried, best = [], None
    for b in list(later.poses)[:later_scans]:
        for a in earlier.poses:
            fa = cache.features(("earlier", a), p["max_features"])
            fb = cache.features(("later", b), p["max_features"])
            record = fbr.register_pair(fa, fb, p, None, (cache.free_space(("earlier", a)), cache.free_space(("later", b))))
            tried.append({"pair": [f"{earlier.site}/{a}", f"{later.site}/{b}"], "status": record["status"],
                          "matches": record["matches"], "inliers": record["inliers"], "rms_m": record["rms_m"],
                          "reason": record["reason"]})  # fmt: skip
            log.info("coarse: %s/%s - %s/%s: %s, %d inliers of %d matches%s", earlier.site, a, later.site, b,
                     record["status"], record["inliers"], record["matches"],
                     f" ({record['reason']})" if record["reason"] else "")  # fmt: skip
            if record["status"] == "registered" and (best is None or record["inliers"] > best[2]["inliers"]):
                best = (a, b, record)
        if best is not None:
            break
    if best is None:
        raise ScanflowError(None, "earlier", f"no scan of {later.site} registers onto a scan of the earlier campaign "
                            f"{earlier.site!r} by FBR ({len(tried)} pairs tried): the campaigns share no overlap "
                            "(or no features; set stages.epoch.coarse: identity where both share a site frame)")  # fmt: skip
    a, b, record = best
    T = earlier.poses[a] @ se3.from_rows(record["T_a_b"]) @ se3.inverse(later.poses[b])
    return T, {"source": "fbr", "pair": [a, b], "inliers": record["inliers"], "rms_m": record["rms_m"], "tried": tried}


def icp_stages(params: dict) -> list[IcpStage]:
    return [IcpStage(float(s["max_correspondence_m"]), float(s["tukey_m"]), int(s["iterations"])) for s in params["icp"]]


def register(earlier: Campaign, later: Campaign, params: dict, fbr_params: dict | None) -> tuple[dict, dict]:
    """The epoch registration: the report (epoch.json) and arrays for its picture (the later model's points
    in the earlier frame, their residuals and weights)."""
    import time

    t0 = time.perf_counter()
    target, n_target = merged_model(earlier.clouds, earlier.poses, params["voxel_m"])
    with_normals(target, params["normal_radius_m"])
    source, n_source = merged_model(later.clouds, later.poses, params["voxel_m"])
    log.info("models: earlier %s %d points (%d before the %.3g m voxels), later %s %d (%d)", earlier.site,
             len(target.points), n_target, params["voxel_m"], later.site, len(source.points), n_source)  # fmt: skip
    if params["coarse"] == "fbr":
        if earlier.panorama is None or later.panorama is None:
            raise ScanflowError(None, "stages.epoch.coarse", "fbr needs both campaigns' panoramas (the FBR stage's); "
                                "use identity where both share a site frame")  # fmt: skip
        T0, coarse = coarse_by_fbr(earlier, later, fbr_params, params["coarse_later_scans"])
    else:
        T0, coarse = np.eye(4), {"source": "identity"}
    stages = icp_stages(params)
    T, history = icp(source, target, T0, stages, robust=True)
    T_plain, history_plain = icp(source, target, T0, stages, robust=False)
    last = stages[-1]
    r, n = point_to_plane(source, target, T, last.max_correspondence_m)
    w = tukey_weights(r, last.tukey_m)
    overlap = float(np.mean(np.isfinite(r)))
    if overlap < params["min_overlap"]:
        raise ScanflowError(None, "earlier", f"{later.site} shares no overlap with the earlier campaign {earlier.site!r}: "
                            f"{overlap:.1%} of its points lie within {last.max_correspondence_m} m of the earlier model "
                            f"after the registration (stages.epoch.min_overlap {params['min_overlap']:.0%})")  # fmt: skip
    formal, sigma = covariance(source, T, r, n, w)
    jack = jackknife(later, target, T, params, last) if params["jackknife"] and len(later.clouds) > 2 else None
    stable = w > 0
    found = np.isfinite(r)
    d_t, d_r = transform_difference(T_plain, T)
    report = {
        "earlier": earlier.site,
        "T_earlier_site": se3.to_rows(T),
        "coarse": coarse,
        "coarse_to_final": dict(zip(("trans_m", "rot_deg"), transform_difference(T0, T))),
        "icp": history,
        "residual_m": {"rms_stable": float(np.sqrt(np.mean(r[stable] ** 2))) if stable.any() else None,
                       "median_abs": float(np.median(np.abs(r[found]))) if found.any() else None,
                       "weighted_sigma": sigma},  # fmt: skip
        "points": int(len(r)),
        "overlap_fraction": overlap,
        "stable_fraction": float(np.mean(stable[found])) if found.any() else 0.0,
        "downweighted_fraction": float(np.mean(~stable[found])) if found.any() else 0.0,
        "covariance": se3.to_rows(jack if jack is not None else formal),
        "covariance_source": "jackknife over the later scans" if jack is not None else "formal (independent points)",
        "formal_covariance": se3.to_rows(formal),
        "without_robust_weights": {"T_earlier_site": se3.to_rows(T_plain), "icp": history_plain,
                                   "difference": {"trans_m": d_t, "rot_deg": d_r}},  # fmt: skip
        "params": params,
    }
    report["seconds"] = time.perf_counter() - t0
    log.info("epoch registration: %.1f %% of the later model stable (Tukey %.3g m), sigma %.3g mm, coarse-to-final "
             "%.2f mm; without robust weights %.3f mm / %.4f deg away; %.1f s", 100 * report["stable_fraction"],
             last.tukey_m, 1000 * sigma, 1000 * report["coarse_to_final"]["trans_m"], 1000 * d_t, d_r,
             report["seconds"])  # fmt: skip
    arrays = {"xyz": se3.transform_points(T, np.asarray(source.points)), "residual_m": r, "weight": w}
    return report, arrays


def jackknife(later: Campaign, target, T: np.ndarray, params: dict, last: IcpStage) -> np.ndarray:
    """The transform's covariance from leaving each later scan out in turn (the jackknife): unlike the
    formal covariance it sees what one scan's own errors do to the alignment."""
    xi = []
    for leave in later.clouds:
        rest = {s: xyz for s, xyz in later.clouds.items() if s != leave}
        source, _ = merged_model(rest, later.poses, params["voxel_m"])
        Tj, _ = icp(source, target, T, [IcpStage(last.max_correspondence_m, last.tukey_m, params["jackknife_iterations"])],
                    robust=True)  # fmt: skip
        D = se3.inverse(T) @ Tj
        xi.append(np.r_[se3.so3_log(D[:3, :3]), D[:3, 3]])
    xi = np.asarray(xi)
    k = len(xi)
    dev = xi - xi.mean(axis=0)
    return (k - 1) / k * dev.T @ dev
