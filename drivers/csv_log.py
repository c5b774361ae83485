"""Sensor logs as small CSV files: ``# <format tag>`` on line 1, a header on line 2, then rows.

The simulated campaign writes them and the log drivers (wheels, imu, tracking, head angles, scan
stops, markers) read them through :func:`read_log`, which checks the tag and the header and names the
file and line of anything wrong (docs/formats.md).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from scanflow.errors import DriverError
from scanflow.files import atomic_path

INT64 = (-(2**63), 2**63 - 1)


def write_log(path: str | Path, tag: str, columns: dict[str, str], rows: dict[str, np.ndarray | list]) -> None:
    """Write columns (name -> printf format, e.g. ``"%.6f"`` or ``"%s"``) from equal-length ``rows``."""
    n = {len(rows[name]) for name in columns}
    if len(n) != 1:
        raise ValueError(f"columns of {path} differ in length: {n}")
    # Python lists and one format string a row: indexing numpy arrays element by element was 4x slower
    data = [rows[name].tolist() if isinstance(rows[name], np.ndarray) else list(rows[name]) for name in columns]
    row = ",".join(columns.values())
    lines = [f"# {tag}", ",".join(columns), *(row % values for values in zip(*data))]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def read_log(path: str | Path, tag: str, columns: dict[str, type]) -> dict[str, np.ndarray]:
    """Read a log written by :func:`write_log`; ``columns`` maps name -> float, int or str.

    Returns one numpy array per column (float64, int64 or str). Raises DriverError naming the file
    and line for a wrong tag or header, a wrong number of fields, a bad or non-finite number.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise DriverError(path, None, "log file not found") from None
    except UnicodeDecodeError as e:
        raise DriverError(path, f"byte {e.start}", "not a text log (invalid UTF-8)") from None
    lines = text.splitlines()
    if text and not text.endswith("\n"):  # every log ends with a line end: a cut last row could still parse
        raise DriverError(path, f"line {len(lines)}", "truncated: the last line has no line end (file cut mid-line)")
    if not lines or lines[0].strip() != f"# {tag}":
        found = lines[0][:60] if lines else "an empty file"
        raise DriverError(path, "line 1", f"expected the format tag '# {tag}', found {found!r}")
    want = list(columns)
    header = lines[1].strip().split(",") if len(lines) > 1 else []
    if header != want:
        raise DriverError(path, "line 2", f"expected the header {','.join(want)!r}, found {','.join(header)!r}")
    values: dict[str, list] = {name: [] for name in want}
    for number, row in enumerate(csv.reader(io.StringIO("\n".join(lines[2:]))), start=3):
        if not row:
            continue
        if len(row) != len(want):
            raise DriverError(path, f"line {number}", f"expected {len(want)} fields ({','.join(want)}), found {len(row)}")
        for name, cell in zip(want, row):
            kind = columns[name]
            try:
                value = kind(cell) if kind is not float else float(cell)
            except ValueError:
                raise DriverError(path, f"line {number}", f"field {name!r}: expected {kind.__name__}, found {cell[:40]!r}") from None
            if kind is float and not np.isfinite(value):
                raise DriverError(path, f"line {number}", f"field {name!r}: not a finite number ({cell})")
            if kind is int and not INT64[0] <= value <= INT64[1]:
                raise DriverError(path, f"line {number}", f"field {name!r}: {cell[:40]} does not fit a 64-bit integer")
            values[name].append(value)
    if not values[want[0]]:
        raise DriverError(path, "line 3", "the log holds no rows")
    dtypes = {float: np.float64, int: np.int64, str: str}
    return {name: np.asarray(values[name], dtype=dtypes[columns[name]]) for name in want}


def require_increasing(path: str | Path, t: np.ndarray, field: str = "t_s") -> None:
    """Time stamps must increase strictly: a log out of order is a damaged log."""
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise DriverError(path, f"line {int(bad[0]) + 4}", f"field {field!r}: time does not increase ({t[bad[0]]} then {t[bad[0] + 1]})")


def require_unique_ids(path: str | Path, ids, field: str, what: str = "id") -> None:
    """Ids must be non-empty and unique: errors name the line of the repeat and of the first one."""
    seen: dict[str, int] = {}
    for k, value in enumerate(ids):
        line = k + 3  # rows start on line 3, after the tag and the header
        if not str(value).strip():
            raise DriverError(path, f"line {line}", f"field {field!r}: empty")
        if value in seen:
            raise DriverError(path, f"line {line}", f"field {field!r}: duplicate {what} {value!r} (first on line {seen[value]})")
        seen[value] = line
