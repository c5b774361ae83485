"""Tracking-system calibration: the fixed offset X between the tracked sensor frame and the scanner.

With poses in the CONTRACT.md direction (T_a_b maps b to a), each scan i whose markers were matched
gives X_i = inv(T_track_sensor,i) @ T_track_scan,i (the paper's eq. 7-8 are written for the inverse
direction). X is their proper average: the chordal L2 mean of the rotations and the mean of the
translations, over the scans left after dropping those whose X_i is far from the mean (one at a time,
the worst first). Every scan the tracking system saw then gets T_track_scan,i = T_track_sensor,i @ X.

T_track_sensor,i is a robust mean of the tracking samples logged while the robot stood at scan i:
reflections near windows and chandeliers add noise and multipath jumps, so samples far from the
median (translation) or from the mean rotation are dropped before averaging.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scanflow import se3
from scanflow.params import params_from_dict


@dataclasses.dataclass(frozen=True)
class CalibrationParams:
    sample_outlier_factor: float = 3.0  # a sample farther than this times the median deviation is dropped
    sample_floor_m: float = 0.001  # ... but never one closer than this (translation)
    sample_floor_deg: float = 0.02  # ... or than this (rotation)
    max_fit_rms_m: float = 0.02  # a scan whose marker fit is worse is not used for X
    reject_factor: float = 3.0  # a scan whose X_i deviates more than this times the median deviation ...
    reject_min_m: float = 0.01  # ... and more than this (translation) ...
    reject_min_deg: float = 0.1  # ... or this (rotation) is dropped from the average
    min_scans: int = 1  # fewer scans left for the average: the calibration fails
    consensus_m: float | None = None  # X from the largest group of scans whose X_i agree within this ...
    consensus_deg: float = 0.1  # ... and this (None: all scans start the average)

    @classmethod
    def from_dict(cls, values: dict | None) -> "CalibrationParams":
        return params_from_dict(cls, values)


def rotation_deviation(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Angles (rad) between each rotation of R (n, 3, 3) and R_ref (3, 3)."""
    c = (np.einsum("nij,ij->n", np.asarray(R, float), np.asarray(R_ref, float)) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def mean_pose(T: np.ndarray) -> np.ndarray:
    """Chordal L2 mean rotation and mean translation of (n, 4, 4) poses."""
    T = np.asarray(T, float)
    return se3.make(se3.mean_rotation_chordal(T[:, :3, :3]), T[:, :3, 3].mean(axis=0))


def robust_sensor_pose(T: np.ndarray, params: CalibrationParams | None = None) -> tuple[np.ndarray, dict]:
    """Robust mean of the tracking samples (n, 4, 4) of one stop, and what was kept.

    Samples whose position is farther from the median position, or whose rotation is farther from the
    mean rotation, than ``sample_outlier_factor`` times the median of those distances (and the floors)
    are dropped, twice; the rest are averaged with :func:`mean_pose`.
    """
    p = params or CalibrationParams()
    T = np.asarray(T, float)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise ValueError("expected (n >= 1, 4, 4) sensor poses")
    keep = np.ones(len(T), bool)
    for _ in range(2):
        t_med = np.median(T[keep, :3, 3], axis=0)
        R_mean = se3.mean_rotation_chordal(T[keep, :3, :3])
        dt = np.linalg.norm(T[:, :3, 3] - t_med, axis=1)
        dr = rotation_deviation(T[:, :3, :3], R_mean)
        lim_t = max(p.sample_outlier_factor * float(np.median(dt[keep])), p.sample_floor_m)
        lim_r = max(p.sample_outlier_factor * float(np.median(dr[keep])), np.radians(p.sample_floor_deg))
        new = (dt <= lim_t) & (dr <= lim_r)
        if not new.any():
            break
        keep = new
    M = mean_pose(T[keep])
    dt = np.linalg.norm(T[keep, :3, 3] - M[:3, 3], axis=1)
    dr = rotation_deviation(T[keep, :3, :3], M[:3, :3])
    info = {
        "samples": int(len(T)),
        "samples_used": int(keep.sum()),
        "spread_m": float(np.sqrt(np.mean(dt**2))),
        "spread_deg": float(np.degrees(np.sqrt(np.mean(dr**2)))),
    }
    return M, info


def offsets(T_track_sensor: dict[str, np.ndarray], T_track_scan: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """X_i = inv(T_track_sensor,i) @ T_track_scan,i for the scans that have both."""
    return {s: se3.inverse(T_track_sensor[s]) @ T_track_scan[s] for s in T_track_scan if s in T_track_sensor}


def deviations(X_i: dict[str, np.ndarray], X: np.ndarray) -> dict[str, tuple[float, float]]:
    """Per scan: |t_i - t| (m) and the angle between R_i and R (rad)."""
    out = {}
    for s, T in X_i.items():
        out[s] = (float(np.linalg.norm(T[:3, 3] - X[:3, 3])), float(rotation_deviation(T[None, :3, :3], X[:3, :3])[0]))
    return out


def consensus(X_i: dict[str, np.ndarray], used: list[str], p: "CalibrationParams") -> tuple[list[str], dict[str, str]]:
    """The largest group of scans whose X_i lie within (consensus_m, consensus_deg) of one of them (ties:
    the tighter group). A standing sensor's multipath bias differs from stop to stop, so biased scans
    scatter while clean ones agree: the mean of all would carry every bias, the consensus drops them."""
    T = np.stack([X_i[s] for s in used])
    dt = np.linalg.norm(T[:, None, :3, 3] - T[None, :, :3, 3], axis=2)
    rel = np.einsum("iab,jac->ijbc", T[:, :3, :3], T[:, :3, :3])  # R_i^T R_j
    dr = np.arccos(np.clip((np.trace(rel, axis1=2, axis2=3) - 1) / 2, -1.0, 1.0))
    near = (dt <= p.consensus_m) & (dr <= np.radians(p.consensus_deg))
    size = near.sum(axis=1)
    spread = np.where(near, dt, 0.0).sum(axis=1)
    j = min(range(len(used)), key=lambda k: (-size[k], spread[k]))
    if size[j] < max(2, p.min_scans):
        return used, {}  # no two scans agree: no majority to judge by, the outlier test decides
    keep = [s for k, s in enumerate(used) if near[j, k]]
    rejected = {s: f"X_i is {dt[j, k] * 1000:.1f} mm and {np.degrees(dr[j, k]):.3f} deg from {used[j]}'s, outside "
                   f"the consensus of {len(keep)} scans ({p.consensus_m * 1000:.1f} mm, {p.consensus_deg} deg)"
                for k, s in enumerate(used) if not near[j, k]}  # fmt: skip
    return keep, rejected


def average_offsets(X_i: dict[str, np.ndarray], params: CalibrationParams | None = None):
    """X from the per-scan offsets, dropping outlier scans one at a time (worst first).

    Returns (X, used scan ids, {rejected scan id: reason}). Raises ValueError when fewer than
    ``min_scans`` remain (or none were given).
    """
    p = params or CalibrationParams()
    used = list(X_i)
    if len(used) < max(1, p.min_scans):
        raise ValueError(f"{len(used)} scan(s) with matched markers, at least {max(1, p.min_scans)} needed")
    rejected: dict[str, str] = {}
    if p.consensus_m is not None and len(used) > 2:
        used, rejected = consensus(X_i, used, p)
    while True:
        X = mean_pose(np.stack([X_i[s] for s in used]))
        dev = deviations({s: X_i[s] for s in used}, X)
        if len(used) <= max(2, p.min_scans):
            break  # with two scans there is no majority to judge by
        dt = np.array([dev[s][0] for s in used])
        dr = np.array([dev[s][1] for s in used])
        lim_t = max(p.reject_factor * float(np.median(dt)), p.reject_min_m)
        lim_r = max(p.reject_factor * float(np.median(dr)), np.radians(p.reject_min_deg))
        score = np.maximum(dt / lim_t, dr / lim_r)
        k = int(np.argmax(score))
        if score[k] <= 1.0:
            break
        s = used.pop(k)
        rejected[s] = (
            f"X_i is {dt[k] * 1000:.1f} mm and {np.degrees(dr[k]):.3f} deg from the mean of the others' "
            f"(limits {lim_t * 1000:.1f} mm, {np.degrees(lim_r):.3f} deg)"
        )
    return X, used, rejected


def anchored_poses(
    T_track_scan: dict[str, np.ndarray], reference: str, T_site_reference: np.ndarray
) -> dict[str, np.ndarray]:
    """T_site_scan,i = T_site_ref @ inv(T_track_scan,ref) @ T_track_scan,i (the reference keeps its prior)."""
    if reference not in T_track_scan:
        raise KeyError(reference)
    T_site_track = np.asarray(T_site_reference, float) @ se3.inverse(T_track_scan[reference])
    return {s: T_site_track @ T for s, T in T_track_scan.items()}
