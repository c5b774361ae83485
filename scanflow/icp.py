"""Pairwise ICP with Open3D's CPU registration (the legacy pipeline: 5-35x faster than the tensor one on
CPU, CONVENTIONS.md): closest points from a k-d tree, pairs beyond a distance threshold dropped, point-
to-point (closed form, the SVD equivalent of Horn's quaternion solution) or point-to-plane.

``register_pair(a, b, T_a_b_init, params)`` estimates T_a_b (p_a = T_a_b p_b) for two scans given in their
own scanner frames. It fails loudly: too few points, too little overlap or no convergence end in an
``IcpResult`` with ``status='failed'`` and a reason with numbers.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import open3d as o3d

from scanflow import se3

METHODS = ("point_to_plane", "point_to_point")


@dataclasses.dataclass(frozen=True)
class IcpParams:
    method: str = "point_to_plane"
    max_pair_distance_m: float = 0.25
    max_range_m: float | None = None  # points farther from their scanner are dropped first
    min_range_m: float = 0.0
    voxel_m: float | None = None  # voxel reduction (None: full resolution)
    max_iterations: int = 100
    epsilon: float = 1e-6  # relative change of fitness and RMS that ends the iterations
    normal_radius_m: float = 0.15  # point-to-plane: normals from neighbours within this radius
    normal_max_nn: int = 30
    min_points: int = 100
    min_overlap: float = 0.2  # share of b's points with a partner in a within the threshold
    min_constraint_ratio: float = 0.1  # weakest / strongest translation constraint of the final pairs

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")

    @classmethod
    def from_dict(cls, values: dict | None) -> "IcpParams":
        values = dict(values or {})
        unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown ICP parameters {unknown}")
        return cls(**values)


@dataclasses.dataclass
class IcpResult:
    status: str  # "registered" | "failed"
    reason: str | None
    T_a_b: np.ndarray | None
    overlap: float  # Open3D's fitness: share of b's (reduced) points with a partner within the threshold
    rms_m: float  # RMS distance of those pairs
    pairs: int
    points: tuple[int, int]  # points used in a and b after range cut and reduction
    seconds: float
    constraint_ratio: float | None = None  # weakest / strongest translation constraint (1: a corner, 0: a plane)

    def record(self) -> dict:
        return {
            "status": self.status,
            "reason": self.reason,
            "T_a_b": None if self.T_a_b is None else [list(map(float, r)) for r in self.T_a_b],
            "overlap": float(self.overlap),
            "rms_m": float(self.rms_m),
            "point_pairs": int(self.pairs),
            "points": list(map(int, self.points)),
            "seconds": round(float(self.seconds), 3),
            "constraint_ratio": None if self.constraint_ratio is None else round(float(self.constraint_ratio), 4),
        }


def preprocess(xyz: np.ndarray, params: IcpParams) -> o3d.geometry.PointCloud:
    """Range cut in the scanner frame, then voxel reduction (one point per voxel: the centroid)."""
    if params.min_range_m > 0 or params.max_range_m is not None:
        r = np.sqrt(np.einsum("ij,ij->i", xyz, xyz))
        keep = r >= params.min_range_m
        if params.max_range_m is not None:
            keep &= r <= params.max_range_m
        xyz = xyz[keep]
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    if not xyz.flags.writeable:  # Open3D's conversion wants a writeable buffer (it copies it anyway)
        xyz = xyz.copy()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    if params.voxel_m:
        cloud = cloud.voxel_down_sample(params.voxel_m)
    return cloud


def register_pair(a_xyz, b_xyz, T_a_b_init: np.ndarray, params: IcpParams) -> IcpResult:
    """ICP of scan b onto scan a from ``T_a_b_init``; both in their own scanner frames. Each scan is its
    points (N, 3) or a cloud :func:`preprocess` made with the same ``params`` (a campaign reduces each scan
    once for both of its pairs; the cloud given is left as it is)."""
    started = time.perf_counter()
    a, b = (o3d.geometry.PointCloud(x) if isinstance(x, o3d.geometry.PointCloud) else preprocess(x, params)
            for x in (a_xyz, b_xyz))  # fmt: skip
    n = (len(a.points), len(b.points))
    if min(n) < params.min_points:
        return IcpResult("failed", f"too few points after range cut and reduction ({n[0]}, {n[1]} < {params.min_points})",
                         None, 0.0, 0.0, 0, n, time.perf_counter() - started)  # fmt: skip
    reg = o3d.pipelines.registration
    if params.method == "point_to_plane":
        a.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=params.normal_radius_m, max_nn=params.normal_max_nn))
        estimation = reg.TransformationEstimationPointToPlane()
    else:
        estimation = reg.TransformationEstimationPointToPoint()
    criteria = reg.ICPConvergenceCriteria(relative_fitness=params.epsilon, relative_rmse=params.epsilon,
                                          max_iteration=params.max_iterations)  # fmt: skip
    out = reg.registration_icp(b, a, params.max_pair_distance_m, np.asarray(T_a_b_init, float), estimation, criteria)
    T = se3.snap(out.transformation) if np.all(np.isfinite(out.transformation)) else np.asarray(out.transformation).copy()
    pairs = int(len(out.correspondence_set))
    rms = round(float(out.inlier_rmse), 12)  # like T: Open3D's last bits differ run to run
    seconds = time.perf_counter() - started
    if not np.all(np.isfinite(T)):
        return IcpResult("failed", "the minimisation gave a non-finite transform", None, 0.0, 0.0, pairs, n, seconds)
    if out.fitness < params.min_overlap:
        return IcpResult("failed", f"overlap {out.fitness:.1%} below min_overlap {params.min_overlap:.0%} "
                         f"({pairs} point pairs within {params.max_pair_distance_m} m)", T, out.fitness,
                         rms, pairs, n, seconds)  # fmt: skip
    ratio = constraint_ratio(a, b, T, np.asarray(out.correspondence_set), params)
    if ratio < params.min_constraint_ratio:
        # enough overlap but one direction held by little more than noise (a wall seen from outside, a
        # featureless corridor): the pose may have slid along it, so this is no registration
        return IcpResult("failed", f"degenerate geometry: the weakest translation is constrained {ratio:.3f} times the "
                         f"strongest (< min_constraint_ratio {params.min_constraint_ratio})", T, out.fitness,
                         rms, pairs, n, time.perf_counter() - started, ratio)  # fmt: skip
    return IcpResult("registered", None, T, out.fitness, rms, pairs, n, time.perf_counter() - started, ratio)


def constraint_ratio(a: o3d.geometry.PointCloud, b: o3d.geometry.PointCloud, T: np.ndarray, pairs: np.ndarray,
                     params: IcpParams) -> float:  # fmt: skip
    """Smallest over largest eigenvalue of the translation block of the point-to-plane Hessian
    (sum n n^T over the final pairs, normals of a): how well the pairs pin the pose in every direction."""
    if len(pairs) == 0:
        return 0.0
    if not a.has_normals():
        a.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=params.normal_radius_m, max_nn=params.normal_max_nn))
    n = np.asarray(a.normals)[pairs[:, 1]]
    ev = np.linalg.eigvalsh(n.T @ n)
    return float(ev[0] / ev[-1]) if ev[-1] > 0 else 0.0


RESIDUAL_SAMPLE = 250_000  # points of b queried per pair: the figures' standard errors stay below 0.1 % and 0.01 mm


def overlap_residual(a_xyz: np.ndarray, b_xyz: np.ndarray, T_a_b: np.ndarray, max_range_m: float = 5.0,
                     max_distance_m: float = 0.25, sample: int = RESIDUAL_SAMPLE) -> dict:  # fmt: skip
    """3DTK's judgement of a pair (shared/data/3dtk_dat/REFERENCE_slam6d.md), see ``overlap_residuals``."""
    return overlap_residuals(a_xyz, b_xyz, {"T": T_a_b}, max_range_m, max_distance_m, sample)["T"]


def overlap_residuals(a_xyz: np.ndarray, b_xyz: np.ndarray, transforms: dict, max_range_m: float = 5.0,
                      max_distance_m: float = 0.25, sample: int = RESIDUAL_SAMPLE) -> dict:  # fmt: skip
    """3DTK's judgement of a pair under each of ``transforms`` (name -> T_a_b): points of both scans
    within ``max_range_m``, b moved into a's frame, for each point of b its nearest point of a at full
    resolution; distances below ``max_distance_m`` kept: the kept fraction and their mean distance (None
    when nothing is kept: the scans do not overlap).

    At most ``sample`` points of b are asked, every k-th in scan order (all of them up to that many, so
    scans of a few hundred thousand points get 3DTK's exact figures); a stays whole, since its density is
    what the distances measure, but only the part that some asked point could reach gets a k-d tree, one
    per pair for all the transforms. For 10 M-point scans this is the difference between a minute and
    a few seconds."""
    from scipy.spatial import cKDTree

    a_near = np.einsum("ij,ij->i", a_xyz, a_xyz) < max_range_m**2
    b_near = np.flatnonzero(np.einsum("ij,ij->i", b_xyz, b_xyz) < max_range_m**2)
    asked = b_xyz[b_near[:: max(1, -(-len(b_near) // sample))]]  # only the asked rows are gathered
    moved = {name: asked @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3] for name, T in transforms.items()}
    if len(asked) and a_near.any():
        everywhere = np.vstack(list(moved.values()))
        low, high = everywhere.min(axis=0) - max_distance_m, everywhere.max(axis=0) + max_distance_m
        for k in range(3):  # the box and the range in one mask: a's rows are gathered once
            a_near &= (a_xyz[:, k] >= low[k]) & (a_xyz[:, k] <= high[k])
    a = a_xyz[a_near]
    tree = cKDTree(a, leafsize=32, balanced_tree=False, compact_nodes=False) if len(a) else None  # 2-3x faster to build
    out = {}
    for name, b_in_a in moved.items():
        if tree is None or not len(b_in_a):
            d = np.full(len(b_in_a), np.inf)
        else:
            d, _ = tree.query(b_in_a, k=1, distance_upper_bound=max_distance_m, workers=-1)
        kept = d < max_distance_m
        out[name] = {"kept_fraction": float(kept.mean()) if len(kept) else 0.0,
                     "mean_m": float(d[kept].mean()) if kept.any() else None, "points": int(len(b_near)),
                     "asked": int(len(asked))}  # fmt: skip
    return out
