"""Scan-stop log ``scans.csv``: when the robot stood still for each scan (``# scanflow-scan-stops v1``).

Columns: scan_id, t_start_s, t_end_s (seconds from the day's start, on the wheel/IMU clock), one row
per scan in acquisition order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers import csv_log
from scanflow.errors import DriverError

TAG = "scanflow-scan-stops v1"
FORMATS = {"scan_id": "%s", "t_start_s": "%.6f", "t_end_s": "%.6f"}
TYPES = {"scan_id": str, "t_start_s": float, "t_end_s": float}


def read(path: str | Path) -> dict[str, tuple[float, float]]:
    """scan id -> (t_start, t_end), in file order; ids unique, t_end > t_start, stops in time order."""
    values = csv_log.read_log(path, TAG, TYPES)
    ids, t0, t1 = values["scan_id"], values["t_start_s"], values["t_end_s"]
    csv_log.require_unique_ids(path, ids, "scan_id")
    for k in range(len(ids)):
        if not t1[k] > t0[k]:
            raise DriverError(path, f"line {k + 3}", f"field 't_end_s': the stop ends ({t1[k]}) before it starts ({t0[k]})")
    overlap = np.flatnonzero(t0[1:] < t1[:-1])
    if overlap.size:
        k = int(overlap[0]) + 1
        raise DriverError(
            path,
            f"line {k + 3}",
            f"field 't_start_s': the stop starts ({t0[k]}) before the previous one ends ({t1[k - 1]})",
        )
    return {str(i): (float(a), float(b)) for i, a, b in zip(ids, t0, t1)}
