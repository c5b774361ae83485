"""Head-angle log: at which scanner-head angle each photo of a scan position was taken.

After the 360-degree scan the head turns back and stops at the image positions (SENSORS.md); the log
has one row per photo: ``scan_id,photo,head_angle_deg,t_s`` under the tag ``scanflow-head-angles v1``
(a :mod:`drivers.csv_log` file). Angles are about the scanner's z axis, counter-clockwise, in degrees
in the file and radians once read.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from drivers.csv_log import read_log
from scanflow.errors import DriverError

TAG = "scanflow-head-angles v1"
COLUMNS = {"scan_id": str, "photo": str, "head_angle_deg": float, "t_s": float}
FORMATS = {"scan_id": "%s", "photo": "%s", "head_angle_deg": "%.6f", "t_s": "%.6f"}
# A head that went round once and a bit is plausible (it unwinds its cable); beyond that the log is damaged.
ANGLE_RANGE_DEG = (-360.0, 720.0)
FIRST_ROW_LINE = 3  # line 1 the tag, line 2 the header


def read(path: str | Path) -> dict[str, list[tuple[str, float, float]]]:
    """``{scan_id: [(photo, head_angle_rad, t_s), ...]}`` in file order.

    Raises DriverError naming the file and line for anything :func:`drivers.csv_log.read_log` refuses,
    an angle outside [-360, 720] degrees, an empty photo name or a photo named twice.
    """
    cols = read_log(path, TAG, COLUMNS)
    lines = _row_lines(path)
    lo, hi = ANGLE_RANGE_DEG
    out: dict[str, list[tuple[str, float, float]]] = {}
    first_line: dict[str, int] = {}
    rows = zip(cols["scan_id"].tolist(), cols["photo"].tolist(), cols["head_angle_deg"].tolist(), cols["t_s"].tolist())
    for i, (scan_id, photo, angle_deg, t_s) in enumerate(rows):
        line = f"line {lines[i]}"
        if not scan_id.strip() or not photo.strip():
            raise DriverError(path, line, "empty scan_id or photo name")
        if not lo <= angle_deg <= hi:
            raise DriverError(path, line, f"field 'head_angle_deg': {angle_deg} outside [{lo:g}, {hi:g}] degrees")
        if photo in first_line:
            raise DriverError(path, line, f"field 'photo': {photo!r} already listed on line {first_line[photo]}")
        first_line[photo] = lines[i]
        out.setdefault(scan_id, []).append((photo, math.radians(angle_deg), t_s))
    return out


def _row_lines(path: str | Path) -> np.ndarray:
    """File line number of each data row: read_log skips blank lines, so count them the same way."""
    text = Path(path).read_bytes().decode("utf-8")
    numbers = [n for n, ln in enumerate(text.splitlines()[2:], start=FIRST_ROW_LINE) if ln]
    return np.asarray(numbers, dtype=np.int64)
