"""IMU log ``imu.csv``: the gyro's yaw rate about the robot's z axis (``# scanflow-imu v1``).

Columns: t_s (seconds from the day's start, strictly increasing), yaw_rate_rad_s (counter-clockwise
seen from above positive, bias and noise included: the raw gyro).
"""

from __future__ import annotations

from pathlib import Path

from drivers import csv_log

TAG = "scanflow-imu v1"
FORMATS = {"t_s": "%.6f", "yaw_rate_rad_s": "%.9f"}
TYPES = {"t_s": float, "yaw_rate_rad_s": float}


def read(path: str | Path) -> dict:
    """``{t_s: (N,), yaw_rate_rad_s: (N,)}`` as float64."""
    values = csv_log.read_log(path, TAG, TYPES)
    csv_log.require_increasing(path, values["t_s"])
    return values
