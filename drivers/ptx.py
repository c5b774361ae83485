"""Leica PTX reader (text; one or more scans per file), pure numpy.

One scan: columns, rows, scanner position (1 line), scanner axes (3 lines), a 4x4 transform written
row-vector style (translation in the last row, i.e. the transpose of our T_site_scan), then
columns*rows lines ``x y z intensity [r g b]`` in column-major order. Points keep their coordinates;
``0 0 0`` marks a missing return. Errors name 1-based line numbers.
"""

from __future__ import annotations

import io
import mmap
from pathlib import Path

import numpy as np

from scanflow import se3
from scanflow.errors import DriverError
from scanflow.scan import Scan

HEADER_LINES = 10
CHUNK = 1 << 24  # bytes per step when counting lines to skip a scan


def _numbers(path, text: bytes, line: int, count: int, what: str) -> list[float]:
    tokens = text.split()
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise DriverError(path, f"line {line}", f"{what}: {bad.decode(errors='replace')!r} is not a number") from None
    if len(values) != count:
        raise DriverError(path, f"line {line}", f"{what}: expected {count} number{'s' * (count != 1)}, found {len(values)}")
    return values


def _is_float(token: bytes) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def _header(path, buf, pos: int, line: int):
    """Parse the 10 header lines at byte ``pos`` (file line ``line``); returns (header dict, new pos)."""
    rows_of = []
    for k in range(HEADER_LINES):
        if pos >= len(buf):
            raise DriverError(path, f"line {line + k}", f"truncated scan header: expected {HEADER_LINES} header "
                              f"lines from line {line}, found {k}")
        end = buf.find(b"\n", pos)
        end = len(buf) if end < 0 else end
        rows_of.append(buf[pos:end])
        pos = end + 1
    what = ["number of columns", "number of rows", "scanner position"] + ["scanner axis"] * 3 + ["transform row"] * 4
    counts = [1, 1, 3, 3, 3, 3, 4, 4, 4, 4]
    vals = [_numbers(path, t, line + k, c, w) for k, (t, c, w) in enumerate(zip(rows_of, counts, what))]
    for k, v in enumerate(vals):  # nan / inf / 1e309 parse as floats: refuse them before int() or the pose
        if not np.all(np.isfinite(v)):
            raise DriverError(path, f"line {line + k}", f"{what[k]}: {' '.join(map(str, v))} is not finite")
    for k in (0, 1):
        v = vals[k][0]
        if v != int(v) or v < 0:
            raise DriverError(path, f"line {line + k}", f"{what[k]} must be a whole number >= 0, found {v:g}")
    pose = np.array(vals[6:10]).T  # the file writes p_row @ M with t in the last row
    if not se3.is_rigid(pose, tol=1e-5):
        raise DriverError(path, f"lines {line + 6}-{line + 9}", "the scan transform is not a rigid transform "
                          "(proper rotation, translation in the last row, last column 0 0 0 1)")
    header = {"columns": int(vals[0][0]), "rows": int(vals[1][0]), "position": vals[2], "axes": vals[3:6],
              "pose": pose, "line": line}
    return header, pos


def _skip_lines(buf, pos: int, k: int) -> tuple[int, int]:
    """Byte position after ``k`` lines from ``pos`` and how many lines there were (< k at end of file)."""
    found = 0
    while found < k and pos < len(buf):
        chunk = buf[pos:pos + CHUNK]
        n = chunk.count(b"\n")
        if found + n >= k:
            nl = np.flatnonzero(np.frombuffer(chunk, np.uint8) == 10)[k - found - 1]
            return pos + int(nl) + 1, k
        found += n
        pos += len(chunk)
        if pos >= len(buf) and not chunk.endswith(b"\n"):
            found += 1  # a last line without a newline
    return pos, found


def _skip_blank(buf, pos: int, line: int) -> tuple[int, int]:
    """Skip whitespace-only lines (tolerated between scans and at the end of the file)."""
    while pos < len(buf):
        end = buf.find(b"\n", pos)
        end = len(buf) if end < 0 else end
        if buf[pos:end].strip():
            break
        pos, line = end + 1, line + 1
    return pos, line


def count_scans(path: str | Path) -> int:
    """How many scans a PTX file holds (headers walked, points skipped by counting lines)."""
    path = Path(path)
    try:
        buf = path.read_bytes()
    except FileNotFoundError:
        raise DriverError(path, None, "raw file not found") from None
    return len(_scans(path, buf))


def _scans(path, buf) -> list[dict]:
    """Walk every scan header, skipping point blocks by counting lines only."""
    scans, pos, line = [], 0, 1
    while True:
        pos, line = _skip_blank(buf, pos, line)
        if pos >= len(buf):
            return scans
        header, pos = _header(path, buf, pos, line)
        n = header["columns"] * header["rows"]
        first = line + HEADER_LINES
        end, found = _skip_lines(buf, pos, n)
        if found < n:
            raise DriverError(path, f"line {first + found}", f"truncated: scan {len(scans)} ({header['columns']} "
                              f"columns x {header['rows']} rows) needs {n} point lines from line {first}, "
                              f"found {found}")
        header.update(start=pos, end=end, first_point_line=first)
        scans.append(header)
        pos, line = end, first + n


def _diagnose(path, block: bytes, first: int, n: int):
    """Slow path, only after the fast parse failed: find the first bad point line."""
    what = "point line (x y z intensity [r g b])"
    lines = block.split(b"\n")[:n]
    count = len(lines[0].split())
    if count not in (4, 7):
        _numbers(path, lines[0], first, 4, what)  # names a non-number first
        raise DriverError(path, f"line {first}", f"{what}: expected 4 or 7 numbers, found {count}")
    for j, text in enumerate(lines):
        _numbers(path, text, first + j, count, what)
    raise DriverError(path, f"line {first}", f"could not parse the {n} point lines from here")


def read(path: str | Path, index: int = 0) -> Scan:
    """Read scan ``index`` (0-based) of a PTX file."""
    path = Path(path)
    with open(path, "rb") as f:
        if path.stat().st_size == 0:
            raise DriverError(path, "line 1", "the file is empty")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            scans = _scans(path, buf)
            if not scans:
                raise DriverError(path, "line 1", "no scan header: the file holds only blank lines")
            if not isinstance(index, (int, np.integer)) or not 0 <= index < len(scans):
                raise DriverError(path, "index", f"scan index {index!r} is out of range: the file holds "
                                  f"{len(scans)} scan(s) (valid: 0..{len(scans) - 1})")
            h = scans[int(index)]
            block = buf[h["start"]:h["end"]]
    n, first = h["columns"] * h["rows"], h["first_point_line"]
    if n == 0:
        raise DriverError(path, f"line {h['line']}", f"scan {index} has {h['columns']} columns x {h['rows']} rows: "
                          "no points")
    try:  # numpy's C parser (about 1-2 M lines/s here) checks that every line has the same count
        pts = np.loadtxt(io.BytesIO(block), dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        pts = None
    if pts is None or pts.shape[0] != n or pts.shape[1] not in (4, 7):
        _diagnose(path, block, first, n)  # also catches a blank line inside the block (loadtxt skips it)

    keep = (pts[:, :3] != 0).any(axis=1)  # "0 0 0 <intensity>" = no return
    k = np.flatnonzero(keep)  # index of each kept point in the column-major grid
    if len(k) < n:
        pts = pts[keep]  # one compress of all columns: cheaper than masking each field
    meta = {
        "source_format": "ptx",
        "scans_in_file": len(scans),
        "scanner_position": h["position"],
        "scanner_axes": h["axes"],
        "grid": [h["rows"], h["columns"]],
        "invalid_returns": int(n - len(k)),
        "reflectance_range": [0, 1],  # Leica writes intensity as a float in 0..1
    }
    scan = Scan(xyz=np.ascontiguousarray(pts[:, :3]), reflectance=pts[:, 3].astype(np.float32), pose=h["pose"],
                meta=meta)
    scan.row = (k % h["rows"]).astype(np.int32)  # column-major: all rows of column 0 first
    scan.column = (k // h["rows"]).astype(np.int32)
    if pts.shape[1] == 7:
        rgb = pts[:, 4:7]
        bad = np.flatnonzero(((rgb < 0) | (rgb > 255)).any(axis=1))
        if bad.size:
            raise DriverError(path, f"line {first + int(k[bad[0]])}", f"colour {rgb[bad[0]].tolist()} is outside 0..255")
        scan.rgb = np.rint(rgb).astype(np.uint8)
    return scan
