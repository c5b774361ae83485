"""The pair graph: which scan pairs to register, and poses chained over the pairs that were registered.

Pairs are ``(a, b)`` with a before b in campaign order; a pair's transform is T_a_b (p_a = T_a_b p_b),
so T_site_b = T_site_a @ T_a_b.
"""

from __future__ import annotations

from collections import deque
from itertools import combinations

import numpy as np
from scipy.spatial import cKDTree

from scanflow import se3


def sequential_pairs(scan_ids: list[str]) -> list[tuple[str, str]]:
    """Scan n against scan n-1, in campaign order (across days too: the robot's path goes on)."""
    return list(zip(scan_ids, scan_ids[1:]))


def ordered(pair, order: dict[str, int]) -> tuple[str, str]:
    a, b = pair
    return (a, b) if order[a] < order[b] else (b, a)


def close_pairs(poses: dict[str, np.ndarray], scan_ids: list[str], max_distance_m: float) -> list[tuple[str, str]]:
    """Pairs of placed scans whose scanner positions are at most ``max_distance_m`` apart."""
    placed = [s for s in scan_ids if s in poses]
    return [(a, b) for a, b in combinations(placed, 2)
            if np.linalg.norm(poses[a][:3, 3] - poses[b][:3, 3]) <= max_distance_m]  # fmt: skip


def reduced(xyz: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel (its first point in a deterministic order): cheap overlap tests."""
    if len(xyz) == 0:
        return xyz[:0]
    return xyz[first_per_voxel(np.floor(xyz / voxel_m).astype(np.int64))]


def first_per_voxel(keys: np.ndarray) -> np.ndarray:
    """Sorted indices of the first row of each distinct integer voxel key (N, 3)."""
    keys = keys - keys.min(axis=0)
    span = keys.max(axis=0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2.0**62:
        # One int64 per voxel and a 1-D unique: the same first points as the row-wise unique (the set of
        # each voxel's first point does not depend on how voxels are ordered), 11x faster at 10 M points.
        _, first = np.unique((keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2], return_index=True)
    else:  # a grid too large for one int64 key
        _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def overlap_fraction(a_xyz: np.ndarray, b_xyz: np.ndarray, T_a_b: np.ndarray, tolerance_m: float) -> float:
    """Share of b's points (reduced) within ``tolerance_m`` of a's points once b is moved by T_a_b."""
    b_in_a = se3.transform_points(T_a_b, b_xyz)
    d, _ = cKDTree(a_xyz).query(b_in_a, k=1, distance_upper_bound=tolerance_m, workers=-1)
    return float(np.mean(d < tolerance_m)) if len(d) else 0.0


def overlapping_pairs(points: dict, poses: dict, scan_ids: list[str], tolerance_m: float, min_share: float) -> list[tuple[str, str]]:
    """Consecutive scans, and every other pair of which more than ``min_share`` of the later scan's points
    lie within ``tolerance_m`` of the earlier one's at ``poses`` (site-frame poses of the scans)."""
    pairs = []
    for i, a in enumerate(scan_ids):
        for j, b in enumerate(scan_ids[i + 1 :], i + 1):
            T_a_b = se3.inverse(poses[a]) @ poses[b]
            if j == i + 1 or overlap_fraction(points[a], points[b], T_a_b, tolerance_m) > min_share:
                pairs.append((a, b))
    return pairs


def chain_poses(scan_ids: list[str], registered: list[dict], reference_pose: np.ndarray) -> dict[str, np.ndarray]:
    """Poses over a spanning tree of the registered pairs, grown from the reference (the first scan).

    Records: ``{pair: [a, b], T_a_b, kind, inliers?}``. Sequential pairs are preferred (the path the
    robot drove), then the others in the order given; scans that no registered pair reaches are absent.
    """
    edges: dict[str, list[tuple[str, np.ndarray]]] = {s: [] for s in scan_ids}
    root = {s: s for s in scan_ids}

    def find(s: str) -> str:
        while root[s] != s:
            root[s] = root[root[s]]
            s = root[s]
        return s

    # Kruskal in preference order: the tree takes sequential pairs before any other
    rank = sorted(range(len(registered)), key=lambda k: (registered[k].get("kind") != "sequential", k))
    for k in rank:
        a, b = registered[k]["pair"]
        if find(a) == find(b):
            continue
        root[find(a)] = find(b)
        T = np.asarray(registered[k]["T_a_b"], dtype=float)
        edges[a].append((b, T))
        edges[b].append((a, se3.inverse(T)))
    poses = {scan_ids[0]: np.asarray(reference_pose, float)}
    queue = deque([scan_ids[0]])
    while queue:
        s = queue.popleft()
        for other, T in edges[s]:
            if other not in poses:
                poses[other] = poses[s] @ T
                queue.append(other)
    return {s: poses[s] for s in scan_ids if s in poses}
