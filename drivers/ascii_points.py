"""Reader of ASCII point exports (Riegl, Faro, Leica text exports, PTS-like): one point per line.

The site config names each column; coordinates are multiplied by ``scale`` into metres and keep their axes.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from scanflow.errors import DriverError
from scanflow.scan import Scan

COLUMN_NAMES = ("x", "y", "z", "reflectance", "red", "green", "blue", "row", "column", "time", "ignore")


def read(
    path: str | Path,
    columns: list[str],
    delimiter: str | None = None,
    skip_lines: int = 0,
    scale: float = 1.0,
    comment: str | None = "#",
) -> Scan:
    """Read a text export whose lines hold the values ``columns`` names (``ignore`` for unused ones)."""
    path = Path(path)
    columns = _check_options(path, columns, skip_lines, scale)
    used = [j for j, name in enumerate(columns) if name != "ignore"]
    comment = comment or None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # loadtxt warns on a file without data; handled below
            # Every column, so that loadtxt itself checks that each line has the same count of values.
            table = np.loadtxt(
                path,
                dtype=np.float64,
                delimiter=delimiter,
                skiprows=skip_lines,
                comments=comment,
                ndmin=2,
                encoding="latin-1",
            )
        table = table[:, used] if table.shape[1] == len(columns) else None
    except FileNotFoundError:
        raise DriverError(path, None, "file not found") from None
    except ValueError:
        table = None
    if table is None:
        # Slow, line by line: names the bad line, or reads files whose ignored columns are not numbers.
        table = _read_lines(path, columns, used, delimiter, skip_lines, comment)
    if table.shape[0] == 0:
        raise DriverError(path, None, f"no point lines after skipping {skip_lines} lines and comments")

    field = {columns[j]: table[:, k] for k, j in enumerate(used)}
    rgb = None
    if "red" in field:
        rgb = np.column_stack([_whole(path, field[c], c, 0, 255) for c in ("red", "green", "blue")]).astype(np.uint8)
    row = _whole(path, field["row"], "row", 0, 2**31 - 1) if "row" in field else None
    column = _whole(path, field["column"], "column", 0, 2**31 - 1) if "column" in field else None
    return Scan(
        xyz=np.column_stack([field["x"], field["y"], field["z"]]) * scale,
        reflectance=field["reflectance"].astype(np.float32) if "reflectance" in field else None,
        row=row.astype(np.int32) if row is not None else None,
        column=column.astype(np.int32) if column is not None else None,
        rgb=rgb,
        time=field.get("time"),
        meta={"source_format": "ascii", "columns": list(columns)},
    )


def _check_options(path: Path, columns, skip_lines, scale) -> list[str]:
    if isinstance(columns, str) or not all(isinstance(c, str) for c in columns or []):
        raise DriverError(path, "columns", f"expected a list of column names, got {columns!r}")
    columns = list(columns)
    unknown = [c for c in columns if c not in COLUMN_NAMES]
    if unknown:
        raise DriverError(path, "columns", f"unknown column names {unknown} (known: {', '.join(COLUMN_NAMES)})")
    twice = sorted({c for c in columns if c != "ignore" and columns.count(c) > 1})
    if twice:
        raise DriverError(path, "columns", f"columns named more than once: {twice}")
    missing = [c for c in ("x", "y", "z") if c not in columns]
    if missing:
        raise DriverError(path, "columns", f"columns must name x, y and z; missing {missing}")
    for group in (("red", "green", "blue"), ("row", "column")):
        if 0 < sum(c in columns for c in group) < len(group):
            raise DriverError(path, "columns", f"name all of {list(group)} or none")
    if not isinstance(skip_lines, int) or skip_lines < 0:
        raise DriverError(path, "skip_lines", f"expected a whole number >= 0, got {skip_lines!r}")
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise DriverError(path, "scale", f"expected a positive number, got {scale!r}")
    return columns


def _read_lines(path, columns, used, delimiter, skip_lines, comment) -> np.ndarray:
    rows = []
    with open(path, encoding="latin-1") as f:  # latin-1 never fails: a stray byte becomes a bad token
        for number, raw in enumerate(f, 1):  # 1-based line numbers of the file itself
            if number <= skip_lines:
                continue
            text = raw.rstrip("\r\n")
            values = text.split(comment, 1)[0] if comment else text
            if not values.strip():
                continue
            tokens = values.split(delimiter)
            if len(tokens) != len(columns):
                raise DriverError(
                    path,
                    f"line {number}",
                    f"expected {len(columns)} values ({' '.join(columns)}), found {len(tokens)}: {text!r}",
                )
            try:
                rows.append([float(tokens[j]) for j in used])
            except ValueError:
                j = next(j for j in used if not _is_number(tokens[j]))
                raise DriverError(
                    path,
                    f"line {number}",
                    f"column {j + 1} ({columns[j]}): {tokens[j].strip()!r} is not a number: {text!r}",
                ) from None
    return np.array(rows, dtype=np.float64).reshape(-1, len(used))


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _whole(path: Path, value: np.ndarray, name: str, low: int, high: int) -> np.ndarray:
    bad = np.flatnonzero((value != np.round(value)) | (value < low) | (value > high))
    if bad.size:
        raise DriverError(path, name, f"expected whole numbers {low}..{high}; point {bad[0]} has {value[bad[0]]}")
    return value
