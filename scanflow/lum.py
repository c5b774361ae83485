"""Global registration of all scans at once (Borrmann, Elseberg, Lingemann, Nuechter, Hertzberg 2008,
"Globally consistent 3D mapping with scan matching", RAS 56(2)), as a pose graph re-linearised each round.

The energy over the graph's edges a -> b and their closest-point pairs (m_i in scan a, d_i in scan b, each
in its own scanner frame) is

    E = sum_(a,b) sum_i |R_a m_i + t_a - (R_b d_i + t_b)|^2 = sum_(a,b) sum_i |m_i - X_ab d_i|^2,

with X_ab = inv(T_a) T_b (a rotation of both points leaves the distance unchanged), so each edge's share
depends on its relative pose only. Around the edge's own best relative pose X* (Horn's closed form, SVD,
on its pairs) put X_ab = X* [Exp(phi) | rho] (the right perturbation of scanflow.posegraph) with
delta = [rho; phi] (translation first). Then X_ab d_i = X* d_i + R*(rho - [d_i]x phi) and

    |m_i - X_ab d_i|^2 = |R*^T (m_i - X* d_i) - J_i delta|^2,     J_i = [I_3, -[d_i]x]  (3 x 6),

with d_i in scan b's scanner frame. The linear term vanishes at X* (it is the minimum), so to second order

    E_ab = E_ab(X*) + delta^T H_ab delta,      H_ab = sum_i J_i^T J_i
         = [[n I, -[s]x], [[s]x, sum_i (|d_i|^2 I - d_i d_i^T)]],   s = sum_i d_i,

which is the pose-graph edge a -> b with measurement Z_ab = X* and information H_ab (in m^2: the graph's
objective F is then E's quadratic model, not a chi-square). scanflow.posegraph minimises the sum over all
edges with the reference scan fixed. Each outer iteration re-finds the pairs at the new poses (a k-d tree
per scan in its own frame, the other scan's points moved into that frame, pairs farther than
max_pair_distance_m dropped; with ``pairing: mutual`` only the pairs whose points are each other's closest,
which drops the many points of a scan's non-overlapping part that all pile onto the other scan's border
and pull the two borders together: on the Stanford bunny this halves the difference to bun.conf, and it
makes an edge's pairs the same whichever way it is listed); the loop stops when no pose moved more
than ``epsilon`` (in metres and in radians) or after ``outer_iterations``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from scanflow import posegraph, se3
from scanflow.errors import ScanflowError
from scanflow.horn import horn as horn_closed_form

log = logging.getLogger("scanflow.global_registration")


@dataclass(frozen=True)
class GlobalParams:
    """The ``stages.global`` section (config/schema/global.schema.yaml holds the same defaults)."""

    voxel_m: float = 0.1
    max_range_m: float | None = None
    max_pair_distance_m: float = 0.1
    outer_iterations: int = 100
    epsilon: float = 1e-4
    inner_iterations: int = 20
    min_point_pairs: int = 50
    pairing: str = "mutual"
    method: str = "lm"
    measurement: str = "point_to_plane"


# key -> (kind, lower bound, bound included); the schema states the same bounds
_KINDS = {
    "voxel_m": ("number", 0.0, True),
    "max_range_m": ("number-or-null", 0.0, False),
    "max_pair_distance_m": ("number", 0.0, False),
    "outer_iterations": ("integer", 1, True),
    "epsilon": ("number", 0.0, False),
    "inner_iterations": ("integer", 1, True),
    "min_point_pairs": ("integer", 3, True),
    "pairing": ("choice", ("mutual", "closest"), True),
    "measurement": ("choice", ("point_to_point", "point_to_plane"), True),
    "method": ("choice", posegraph.METHODS, True),
}


def params_from(values: dict | GlobalParams | None, source: str | None = None) -> GlobalParams:
    """GlobalParams from a mapping (missing keys take their defaults); a bad key or value raises a
    ScanflowError naming ``source`` and the key."""
    if isinstance(values, GlobalParams):
        return values
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ScanflowError(source, None, f"the parameters must be a JSON object, got {type(values).__name__}")
    clean = {}
    for key, value in values.items():
        if key not in _KINDS:
            raise ScanflowError(source, key, f"unknown parameter; expected one of {', '.join(_KINDS)}")
        kind, low, inclusive = _KINDS[key]
        if kind == "choice":
            if value not in low:
                raise ScanflowError(source, key, f"{value!r}: expected one of {', '.join(low)}")
            clean[key] = value
            continue
        if value is None and kind == "number-or-null":
            clean[key] = None
            continue
        number = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if not number or (kind == "integer" and value != int(value)):
            wanted = "an integer" if kind == "integer" else "a number"
            raise ScanflowError(source, key, f"expected {wanted}, got {value!r}")
        if value < low or (value == low and not inclusive):
            bound = ">=" if inclusive else ">"
            raise ScanflowError(source, key, f"{value!r} is out of range: must be {bound} {low}")
        clean[key] = int(value) if kind == "integer" else float(value)
    return GlobalParams(**clean)


# -- point handling ----------------------------------------------------------------------------------


def reduce_points(xyz: np.ndarray, voxel_m: float, max_range_m: float | None = None) -> np.ndarray:
    """Points within ``max_range_m`` of the scanner (None: all), then one mean point per voxel cube of
    edge ``voxel_m`` (0: none), in the order of the voxels' first points."""
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if max_range_m is not None:
        xyz = xyz[np.einsum("ij,ij->i", xyz, xyz) <= max_range_m**2]
    if voxel_m <= 0 or len(xyz) == 0:
        return xyz
    cell = np.floor(xyz / voxel_m).astype(np.int64)
    cell -= cell.min(axis=0)
    span = cell.max(axis=0) + 1
    key = (cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # voxels in the order the scan first reaches them
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    slot = rank[inverse]
    count = np.bincount(slot)
    return np.stack([np.bincount(slot, weights=xyz[:, k]) for k in range(3)], axis=1) / count[:, None]


def horn(m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The rigid X minimising sum |m_i - X d_i|^2 (Horn's closed form, scanflow.horn)."""
    return horn_closed_form(d, m)


def pair_information(d: np.ndarray) -> np.ndarray:
    """H = sum_i J_i^T J_i with J_i = [I, -[d_i]x] (module docstring), ordered [translation, rotation]."""
    s = d.sum(axis=0)
    H = np.zeros((6, 6))
    H[:3, :3] = len(d) * np.eye(3)
    H[:3, 3:] = -se3.skew(s)
    H[3:, :3] = se3.skew(s)
    H[3:, 3:] = np.einsum("ij,ij->", d, d) * np.eye(3) - d.T @ d
    return H


def find_pairs(tree_a: cKDTree, points_a: np.ndarray, tree_b: cKDTree, points_b: np.ndarray, X_ab: np.ndarray,
               max_distance: float, mutual: bool = True, workers: int = 1):
    """Closest points of scan a (its tree, in a's frame) to scan b's points moved by X_ab = inv(T_a) T_b.

    Returns (m, d, dist): the paired points in a's and in b's own frames and their distances, only the
    pairs closer than ``max_distance``; with ``mutual`` only the pairs whose a point has that b point as
    its own closest (``tree_b`` is used only then).
    """
    moved = se3.transform_points(X_ab, points_b)
    dist, idx = tree_a.query(moved, distance_upper_bound=max_distance, workers=workers)
    ok = np.flatnonzero(np.isfinite(dist))
    if mutual and len(ok):
        back = se3.transform_points(se3.inverse(X_ab), points_a[idx[ok]])
        # the b point itself lies within max_distance, so a bounded search finds b's closest point
        _, idx_b = tree_b.query(back, distance_upper_bound=max_distance * (1 + 1e-9), workers=workers)
        ok = ok[idx_b == ok]
    return points_a[idx[ok]], points_b[ok], dist[ok]


# -- the outer loop ----------------------------------------------------------------------------------


def connected(edges: list[tuple], start) -> set:
    """The vertices reachable from ``start`` over undirected ``edges``."""
    neighbours: dict = {}
    for a, b in edges:
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    seen, todo = {start}, [start]
    while todo:
        for n in neighbours.get(todo.pop(), ()):
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def optimise_scans(points: dict, poses: dict, edges: list, reference, params=None, workers: int = 1):
    """Globally consistent poses for the scans connected to ``reference`` over ``edges``.

    ``points``: scan id -> (N, 3) points in its scanner frame; ``poses``: scan id -> 4x4 T_site_scan (the
    initial estimate); ``edges``: (a, b) pairs of scans that overlap; ``params``: GlobalParams or a
    mapping (:func:`params_from`). The reference keeps its pose. Returns (poses, report) with poses only
    for the connected scans and report = {edges: [{pair, point_pairs, rms_m, rms_before_m, status[,
    reason]}], global_rms_m, point_pairs, iterations, converged, max_change_m, max_change_rad, seconds,
    left_out}. ``rms_m`` is the RMS pair distance at the final poses (``rms_before_m`` at the initial
    ones), pairs found as in the loop; an edge with fewer than ``min_point_pairs`` pairs at the end is
    ``failed`` (it has no say in the last round).
    """
    p = params_from(params)
    start = time.perf_counter()
    if reference not in poses:
        raise ValueError(f"the reference scan {reference!r} has no initial pose")
    unique, seen = [], set()
    for a, b in edges:
        if a == b:
            raise ValueError(f"edge {a!r} -> {b!r} joins a scan to itself")
        for s in (a, b):
            if s not in poses or s not in points:
                what = "initial pose" if s not in poses else "points"
                raise ValueError(f"edge {a!r} -> {b!r}: scan {s!r} has no {what}")
        if frozenset((a, b)) not in seen:
            seen.add(frozenset((a, b)))
            unique.append((a, b))
    component = connected(unique, reference)
    left_out = sorted(set(points) - component, key=str)
    edges = [(a, b) for a, b in unique if a in component]
    ids = [reference] + sorted(component - {reference}, key=str)
    cloud = {s: reduce_points(points[s], p.voxel_m, p.max_range_m) for s in ids}
    trees = {s: cKDTree(cloud[s]) for s in ids}
    current = {s: np.asarray(poses[s], dtype=float) for s in ids}
    log.info("global registration of %d scans over %d edges (%s)", len(ids), len(edges),
             ", ".join(f"{s}: {len(cloud[s])} points" for s in ids))

    def pair_all(state):
        found = []
        for a, b in edges:
            X = se3.inverse(state[a]) @ state[b]
            found.append(find_pairs(trees[a], cloud[a], trees[b], cloud[b], X, p.max_pair_distance_m,
                                    mutual=p.pairing == "mutual", workers=workers))
        return found

    normals = {}
    if p.measurement == "point_to_plane":
        import open3d as o3d

        for s in ids:
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[s]))
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * max(p.voxel_m, 0.01), max_nn=30))
            normals[s] = np.asarray(pc.normals)

    def edge_measurement(k, edge):
        """The edge's relative pose from its pairs: Horn's closed form (Borrmann's point-to-point
        minimum) or, with ``measurement: point_to_plane``, Gauss-Newton on the distances of b's points
        to the planes at a's (free of the bias of pairing voxel centres on different grids)."""
        m, d = pairs[k][0], pairs[k][1]
        if p.measurement == "point_to_point":
            return horn(m, d)
        a, b = edge
        n = normals[a][trees[a].query(m)[1]]
        X = se3.inverse(current[a]) @ current[b]
        for _ in range(3):
            q = d @ X[:3, :3].T + X[:3, 3]
            A = np.hstack([np.cross(q, n), n])
            r = np.einsum("ij,ij->i", n, q - m)
            xi = np.linalg.lstsq(A, -r, rcond=None)[0]
            X = se3.make(se3.so3_exp(xi[:3]), xi[3:]) @ X
        return X

    before = pair_all(current)
    pairs = before
    iterations, converged, change_t, change_r = 0, False, math.inf, math.inf
    for iterations in range(1, p.outer_iterations + 1):
        active = [(k, e) for k, e in enumerate(edges) if len(pairs[k][0]) >= p.min_point_pairs]
        reached = connected([e for _, e in active], reference)
        graph = posegraph.PoseGraph(
            ids,
            np.array([current[s] for s in ids]),
            np.array([[ids.index(a), ids.index(b)] for _, (a, b) in active], dtype=np.int64),
            np.array([edge_measurement(k, e) for k, e in active]),
            np.array([pair_information(pairs[k][1]) for k, _ in active]),
            fixed=[s for s in ids if s not in reached or s == reference],
        )
        solved, result = posegraph.optimise(graph, method=p.method, max_iterations=p.inner_iterations)
        change_t = change_r = 0.0
        for k, s in enumerate(ids):
            dt, dr = se3.pose_error(solved[k], current[s])
            change_t, change_r = max(change_t, dt), max(change_r, dr)
            current[s] = solved[k]
        pairs = pair_all(current)
        n = sum(len(x[2]) for x in pairs)
        rms = math.sqrt(sum(float(x[2] @ x[2]) for x in pairs) / n) if n else math.nan
        log.info("outer iteration %d: %d active edges, F %.6g -> %.6g, %d pairs, RMS %.4g m, largest move %.3g m "
                 "%.3g deg", iterations, len(active), result.initial_objective, result.objective, n, rms, change_t,
                 math.degrees(change_r))
        if len(reached) < len(ids):
            log.warning("outer iteration %d: %s not reached over edges with %d or more point pairs, kept in place",
                        iterations, ", ".join(map(str, sorted(set(ids) - reached, key=str))), p.min_point_pairs)
        if max(change_t, change_r) < p.epsilon:
            converged = True
            break
    if not converged:
        log.warning("global registration stopped after %d outer iterations with poses still moving (%.3g m, %.3g deg)",
                    iterations, change_t, math.degrees(change_r))
    report_edges, total_sq, total_n = [], 0.0, 0
    for k, (a, b) in enumerate(edges):
        dist, dist0 = pairs[k][2], before[k][2]
        entry = {"pair": [a, b], "point_pairs": int(len(dist)), "rms_m": _rms(dist), "rms_before_m": _rms(dist0)}
        if len(dist) < p.min_point_pairs:
            entry.update(status="failed", reason=f"only {len(dist)} point pairs within {p.max_pair_distance_m} m "
                         f"(at least {p.min_point_pairs} needed)")
        else:
            entry["status"] = "ok"
            total_sq, total_n = total_sq + float(dist @ dist), total_n + len(dist)
        report_edges.append(entry)
    covariance, sigma = pose_covariances(ids, current, edges, pairs, p, reference, edge_measurement, total_sq, total_n)
    report = {
        "edges": report_edges,
        "global_rms_m": math.sqrt(total_sq / total_n) if total_n else None,
        "covariance": covariance,
        "covariance_sigma_m": sigma,
        "point_pairs": total_n,
        "iterations": iterations,
        "converged": converged,
        "max_change_m": change_t,
        "max_change_rad": change_r,
        "left_out": left_out,
        "seconds": time.perf_counter() - start,
        "params": dataclasses.asdict(p),
    }
    return current, report


def pose_covariances(ids, poses, edges, pairs, p, reference, edge_measurement, total_sq, total_n):
    """Each scan's 6x6 pose covariance at the final poses, as CONTRACT.md writes it (a perturbation on
    the right of T_site_scan, rotation in rad first, then translation in m: GTSAM's Pose3 order), and the
    residual sigma it was scaled with.

    The graph's information is E's quadratic model in m^2 (module docstring); with independent point
    pairs whose distance has the same variance sigma^2 along each axis, E / sigma^2 is a chi-square and
    sigma^2 (J^T H J)^-1 the covariance (the Laplace approximation GTSAM's Marginals gives on the same
    graph); sigma^2 = sum of squared pair distances / (3 x pairs). Pairs of voxel-reduced clouds are not
    independent, so this is the optimiser's own uncertainty, not a survey's error bar. The reference scan
    is the datum: a zero matrix. Scans the final edges do not reach get none."""
    if not total_n:
        return {}, None
    sigma2 = total_sq / (3 * total_n)
    active = [(k, e) for k, e in enumerate(edges) if len(pairs[k][0]) >= p.min_point_pairs]
    reached = connected([e for _, e in active], reference)
    graph = posegraph.PoseGraph(
        ids, np.array([poses[s] for s in ids]),
        np.array([[ids.index(a), ids.index(b)] for _, (a, b) in active], dtype=np.int64),
        np.array([edge_measurement(k, e) for k, e in active]),
        np.array([pair_information(pairs[k][1]) for k, _ in active]),
        fixed=[s for s in ids if s not in reached or s == reference],
    )  # fmt: skip
    out = {s: posegraph.rotation_first(c).tolist() for s, c in posegraph.marginal_covariances(graph, scale=sigma2).items()}
    out[reference] = np.zeros((6, 6)).tolist()
    return {s: out[s] for s in ids if s in out}, math.sqrt(sigma2)


def _rms(dist: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(dist**2))) if len(dist) else None



# -- synthetic scans and the benchmark ----------------------------------------------------------------


def _room(rng, n=320_000, size=16.0, height=3.0):
    """Points on a floor, four walls, half a ceiling and twelve boxes: surfaces facing every way."""
    h, k = size / 2, n // 8
    u = rng.uniform(-h, h, (k, 2))
    parts = [np.c_[u, np.zeros(k)], np.c_[u[: k // 2], np.full(k // 2, height)]]
    for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
        p = np.zeros((k, 3))
        p[:, axis], p[:, 1 - axis], p[:, 2] = sign * h, rng.uniform(-h, h, k), rng.uniform(0, height, k)
        parts.append(p)
    m = k // 12
    for _ in range(12):
        c, e = np.r_[rng.uniform(-h + 2, h - 2, 2), 0], rng.uniform(0.3, 1.2, 3)
        face = rng.integers(0, 5, m)
        q = rng.uniform(-1, 1, (m, 3))
        axis = np.where(face < 4, face // 2, 2)
        q[np.arange(m), axis] = np.where(face < 4, np.where(face % 2, 1.0, -1.0), 1.0)
        parts.append(c + np.c_[q[:, :2] * e[:2], (q[:, 2] + 1) * e[2]])
    return np.concatenate(parts)


def synthetic_campaign(rng, n_scans, radius=4.0, reach=9.0, per_scan=30_000, noise=0.003,
                       step_t=0.02, step_r=0.004):
    """Scans on a circle in the room (random headings), each a fresh random sample of what is within
    ``reach``, in its own frame; initial poses drift like odometry. Returns ids, truth, initial, points."""
    scene = _room(rng)
    ids, truth, points = [], {}, {}
    for k in range(n_scans):
        a = 2 * np.pi * k / n_scans
        T = se3.from_axis_angle([0, 0, 1], rng.uniform(-np.pi, np.pi), [radius * np.cos(a), radius * np.sin(a), 1.0])
        near = scene[np.linalg.norm(scene[:, :2] - T[:2, 3], axis=1) < reach]
        pick = near[rng.choice(len(near), min(per_scan, len(near)), replace=False)]
        sid = f"scan{k:03d}"
        ids.append(sid)
        truth[sid] = T
        points[sid] = se3.transform_points(se3.inverse(T), pick) + rng.normal(0, noise, pick.shape)
    initial = {ids[0]: truth[ids[0]]}
    for a, b in zip(ids, ids[1:]):
        step = se3.make(se3.so3_exp(rng.normal(0, step_r, 3)), rng.normal(0, step_t, 3))
        initial[b] = initial[a] @ se3.inverse(truth[a]) @ truth[b] @ step
    return ids, truth, initial, points


def benchmark_59(site_dir=None, seed: int = 59) -> dict:
    """Time the global registration of 59 scans: a site's imported scans, ICP poses and graph
    (``<site_dir>/import/<scan>.ply``, ``poses/icp.json``, ``registration/graph.json``) when all exist,
    else :func:`synthetic_campaign` with 59 scans (sequential edges, the loop closure, every third chord)."""
    from pathlib import Path

    from scanflow.files import read_json
    from scanflow.scanfile import read_scan

    site = Path(site_dir) if site_dir is not None else None
    files = [site / "poses" / "icp.json", site / "registration" / "graph.json"] if site else []
    if site and all(f.exists() for f in files):
        poses = {s: np.asarray(T, dtype=float) for s, T in read_json(files[0]).items()}
        edges = [tuple(e["pair"]) for e in read_json(files[1])["edges"]]
        ids = sorted(poses)
        points = {s: read_scan(site / "import" / f"{s}.ply").xyz for s in ids}
        reference, params, source = ids[0], GlobalParams(), str(site)
    else:
        ids, _, poses, points = synthetic_campaign(np.random.default_rng(seed), 59, radius=5.0)
        edges = list(zip(ids, ids[1:])) + [(ids[-1], ids[0])] + [(ids[k], ids[k + 2]) for k in range(0, 57, 3)]
        reference, source = ids[0], "synthetic room, 59 scans x 30k points"
        params = GlobalParams(voxel_m=0.1, max_pair_distance_m=0.3, min_point_pairs=100)
    start = time.perf_counter()
    _, report = optimise_scans(points, poses, edges, reference, params)
    return {"case": "global-59", "source": source, "scans": len(ids), "edges": len(edges),
            "seconds": time.perf_counter() - start, "iterations": report["iterations"],
            "global_rms_m": report["global_rms_m"]}
