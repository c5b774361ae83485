"""Tracking-system logs (iSpace-like): ``tracking.csv`` poses of the sensor frame on the scanner and
``markers.csv`` reflective markers measured with the hand-vector bar, both in the TRACKING frame.

``tracking.csv`` (``# scanflow-tracking v1``): t_s (the robot's clock, strictly increasing), x_m, y_m,
z_m, qw, qx, qy, qz: the pose T_track_sensor (sensor frame to tracking frame, p_track = R p_sensor + t;
unit quaternion, w first). ``markers.csv`` (``# scanflow-markers v1``): id, x_m, y_m, z_m.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers import csv_log
from scanflow.errors import DriverError


def _rotation():
    """SciPy's Rotation, imported on first use: scipy.spatial costs 0.4-0.9 s per job that never needs it."""
    from scipy.spatial.transform import Rotation

    return Rotation

TAG = "scanflow-tracking v1"
FORMATS = {
    "t_s": "%.6f",
    "x_m": "%.6f",
    "y_m": "%.6f",
    "z_m": "%.6f",
    "qw": "%.9f",
    "qx": "%.9f",
    "qy": "%.9f",
    "qz": "%.9f",
}
TYPES = {name: float for name in FORMATS}
MARKERS_TAG = "scanflow-markers v1"
MARKERS_FORMATS = {"id": "%s", "x_m": "%.6f", "y_m": "%.6f", "z_m": "%.6f"}
MARKERS_TYPES = {"id": str, "x_m": float, "y_m": float, "z_m": float}
UNIT_TOL = 1e-6


def read(path: str | Path) -> dict:
    """The columns as float64 arrays plus ``T_track_sensor`` (N, 4, 4)."""
    values = csv_log.read_log(path, TAG, TYPES)
    csv_log.require_increasing(path, values["t_s"])
    q = np.stack([values[k] for k in ("qw", "qx", "qy", "qz")], axis=1)
    bad = np.flatnonzero(np.abs(np.linalg.norm(q, axis=1) - 1.0) > UNIT_TOL)
    if bad.size:
        k = int(bad[0])
        raise DriverError(
            path, f"line {k + 3}", f"fields qw,qx,qy,qz: not a unit quaternion (norm {np.linalg.norm(q[k]):.9f})"
        )
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = _rotation().from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy wants x, y, z, w
    T[:, :3, 3] = np.stack([values["x_m"], values["y_m"], values["z_m"]], axis=1)
    values["T_track_sensor"] = T
    return values


def read_markers(path: str | Path) -> dict[str, np.ndarray]:
    """marker id -> (3,) position in the tracking frame, in file order; ids unique."""
    values = csv_log.read_log(path, MARKERS_TAG, MARKERS_TYPES)
    csv_log.require_unique_ids(path, values["id"], "id", what="marker id")
    return {str(m): np.array([values["x_m"][k], values["y_m"][k], values["z_m"][k]]) for k, m in enumerate(values["id"])}
