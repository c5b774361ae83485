"""The iSpace-like tracking system: the sensor frame's pose during each scan stop, and the markers.

Frames: the tracking frame is the transmitters' own (not the site frame): ``T_track_site`` maps site
to tracking coordinates. The sensor frame sits on the scanner at the fixed, unknown ``T_scan_sensor``
that the tracking calibration recovers (CONTRACT.md): X = inv(T_track_sensor,i) @ T_track_scan,i
= inv(T_scan_sensor) when T_track_sensor,i = T_track_site @ T_site_scan,i @ T_scan_sensor, as here.

Noise: the claimed +-0.25 mm grows near windows and chandeliers (reflections, SENSORS.md): the sigma
is scaled by 1 + gain * sum_k exp(-d_k^2 / (2 r^2)) over their centres, and outliers (multipath
jumps) appear there with a probability proportional to the same sum. A sensor that stands still sees
the same reflections all the time, so part of the error does not average out: per stop a constant
multipath bias with sigma ``multipath_m`` (and ``multipath_deg``) times the reflection sum (SENSORS.md:
"much worse in practice" than the claimed +-0.25 mm).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from drivers import csv_log, tracking_log as tracking_driver
from simulator import params_from_dict
from scanflow import se3


@dataclasses.dataclass(frozen=True)
class TrackingParams:
    rate_hz: float = 40.0  # SENSORS.md: the heads rotate near 40 Hz
    log_s: float = 5.0  # logged in the middle of each stop
    noise_m: float = 0.0005  # sigma per axis far from reflections
    noise_deg: float = 0.01  # sigma per axis of the rotation noise, scaled like noise_m
    reflection_gain: float = 20.0
    reflection_radius_m: float = 3.0
    outlier_rate: float = 0.02  # outlier probability per sample = rate * the reflection sum (capped at 1)
    outlier_m: float = 0.02  # sigma per axis of an outlier's jump
    outlier_deg: float = 0.2
    multipath_m: float = 0.0  # sigma per axis, per unit of the reflection sum, of a bias constant over a stop
    multipath_deg: float = 0.0

    @classmethod
    def from_dict(cls, values: dict | None) -> "TrackingParams":
        """Parameters from a config mapping; unknown keys are refused (ValueError naming them)."""
        return params_from_dict(cls, values, "tracking")


def default_T_scan_sensor() -> np.ndarray:
    """Sensor frame 0.25 m above the scanner origin, turned 90 deg about z, plus the mount's few mm and
    tenths of a degree: the "unknown fixed offset" the calibration must find."""
    R = Rotation.from_euler("z", 90, degrees=True) * Rotation.from_rotvec(np.radians([0.4, -0.3, 0.6]))
    return se3.make(R.as_matrix(), [0.004, -0.003, 0.252])


def default_T_track_site() -> np.ndarray:
    """Tracking frame vs site frame: 37 deg about z and metres of offset (the transmitters' own frame)."""
    return se3.make(Rotation.from_euler("z", 37, degrees=True).as_matrix(), [6.4, -3.1, -1.2])


def reflection_sum(points_site: np.ndarray, windows_xyz, chandeliers_xyz, radius_m: float) -> np.ndarray:
    """sum_k exp(-d_k^2 / (2 r^2)) over window and chandelier centres, per point (N,)."""
    centres = np.vstack(
        [np.asarray(windows_xyz, float).reshape(-1, 3), np.asarray(chandeliers_xyz, float).reshape(-1, 3)]
    )
    p = np.atleast_2d(np.asarray(points_site, dtype=float))
    if len(centres) == 0:
        return np.zeros(len(p))
    d2 = np.sum((p[:, None, :] - centres[None]) ** 2, axis=2)
    return np.exp(-d2 / (2 * radius_m**2)).sum(axis=1)


def tracking_log(
    stop_poses_T_site_scan: dict[str, np.ndarray],
    stop_intervals: dict[str, tuple[float, float]],
    T_track_site: np.ndarray,
    T_scan_sensor: np.ndarray,
    windows_xyz,
    chandeliers_xyz,
    params: TrackingParams | None,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """Logged T_track_sensor during each stop: ``{t_s, x_m, y_m, z_m, qw, qx, qy, qz}`` in time order.

    Per stop (scan id in both mappings), ``rate_hz`` samples over ``log_s`` (at most the stop) centred
    on the stop's middle, of T_track_site @ T_site_scan @ T_scan_sensor perturbed by translation noise
    (tracking frame) and rotation noise (sensor frame), both scaled by the reflections, plus outliers.
    """
    p = params or TrackingParams()
    missing = sorted(set(stop_intervals) - set(stop_poses_T_site_scan))
    if missing:
        raise ValueError(f"stops without a pose: {', '.join(missing)}")
    columns: dict[str, list] = {k: [] for k in tracking_driver.FORMATS}
    for scan_id in sorted(stop_intervals, key=lambda i: stop_intervals[i][0]):
        a, b = stop_intervals[scan_id]
        span = min(p.log_s, b - a)
        n = max(1, int(round(span * p.rate_hz)))
        t = 0.5 * (a + b) - 0.5 * span + np.arange(n) / p.rate_hz
        T_site_sensor = np.asarray(stop_poses_T_site_scan[scan_id], float) @ T_scan_sensor
        T = T_track_site @ T_site_sensor
        s = reflection_sum(T_site_sensor[:3, 3], windows_xyz, chandeliers_xyz, p.reflection_radius_m)[0]
        scale = 1.0 + p.reflection_gain * s
        dt = rng.normal(0.0, p.noise_m * scale, (n, 3))
        dr = rng.normal(0.0, np.radians(p.noise_deg) * scale, (n, 3))
        if p.multipath_m or p.multipath_deg:  # (no draw without: sites without multipath keep their data)
            dt += rng.normal(0.0, p.multipath_m * s, 3)  # one draw per stop: the same reflections all along
            dr += rng.normal(0.0, np.radians(p.multipath_deg) * s, 3)
        out = rng.uniform(size=n) < min(1.0, p.outlier_rate * s)
        dt += out[:, None] * rng.normal(0.0, p.outlier_m, (n, 3))
        dr += out[:, None] * rng.normal(0.0, np.radians(p.outlier_deg), (n, 3))
        R = Rotation.from_matrix(np.broadcast_to(T[:3, :3], (n, 3, 3))) * Rotation.from_rotvec(dr)
        xyzw = R.as_quat()
        xyzw *= np.where(xyzw[:, 3:] < 0, -1.0, 1.0)  # w >= 0: one sign per rotation, stable bytes
        pos = T[:3, 3] + dt
        for k, col in zip(
            ("t_s", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"),
            (t, pos[:, 0], pos[:, 1], pos[:, 2], xyzw[:, 3], xyzw[:, 0], xyzw[:, 1], xyzw[:, 2]),
        ):
            columns[k].append(col)
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in columns.items()}


def markers_file(
    markers, T_track_site: np.ndarray, noise_m: float = 0.0002, rng: np.random.Generator | None = None
) -> dict:
    """Marker centres in the TRACKING frame as the hand-vector bar measures them (N(0, noise_m) per
    axis): ``{id, x_m, y_m, z_m}`` rows for :func:`write_markers`. ``markers``: (id, centre_site) pairs
    or a mapping id -> centre_site."""
    items = list(markers.items()) if isinstance(markers, dict) else [(m[0], m[1]) for m in markers]
    ids = [str(i) for i, _ in items]
    if len(set(ids)) != len(ids):
        raise ValueError("duplicate marker ids")
    site = np.array([np.asarray(c, float)[:3] for _, c in items]).reshape(-1, 3)
    if rng is None and noise_m > 0:
        raise ValueError("markers_file needs an rng when noise_m > 0")
    noise = rng.normal(0.0, noise_m, site.shape) if noise_m > 0 else np.zeros_like(site)
    xyz = se3.transform_points(T_track_site, site) + noise
    return {"id": ids, "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2]}


def write_tracking(path: str | Path, log: dict) -> None:
    csv_log.write_log(path, tracking_driver.TAG, tracking_driver.FORMATS, log)


def write_markers(path: str | Path, rows: dict) -> None:
    csv_log.write_log(path, tracking_driver.MARKERS_TAG, tracking_driver.MARKERS_FORMATS, rows)
