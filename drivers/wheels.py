"""Wheel-encoder log ``wheels.csv``: cumulative integer ticks per wheel (``# scanflow-wheels v1``).

Columns: t_s (seconds from the day's start, strictly increasing), left_ticks, right_ticks (counts
since the control program started; distance per wheel ds = pi d f c, SENSORS.md).
"""

from __future__ import annotations

from pathlib import Path

from drivers import csv_log

TAG = "scanflow-wheels v1"
FORMATS = {"t_s": "%.6f", "left_ticks": "%d", "right_ticks": "%d"}
TYPES = {"t_s": float, "left_ticks": int, "right_ticks": int}


def read(path: str | Path) -> dict:
    """``{t_s: float (N,), left_ticks: int64 (N,), right_ticks: int64 (N,)}``."""
    values = csv_log.read_log(path, TAG, TYPES)
    csv_log.require_increasing(path, values["t_s"])
    return values
