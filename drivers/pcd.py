"""Reader of PCL's PCD files (version 0.7, and 0.6 without VIEWPOINT): ``DATA ascii`` and ``binary``.

Header (one entry a line, ``#`` comments): ``VERSION``, ``FIELDS``, ``SIZE``, ``TYPE`` (F float,
I signed, U unsigned), ``COUNT``, ``WIDTH``, ``HEIGHT``, ``VIEWPOINT``, ``POINTS``, ``DATA``. Fields
``x y z`` are required and kept as they are (PCD documents no scanner convention); ``intensity``
(or ``reflectance``, ``i``) becomes the reflectance, in the file's own scale (``meta['reflectance_range']``:
an integer type's span, for a float field the smallest of 0..1, 0..255, 0..65535 that holds it); ``rgb``/``rgba`` (packed
0x00RRGGBB, stored as a float or an unsigned integer) the colour; ``time``/``timestamp`` stored as
floats the per-point time; other fields are listed in ``meta['ignored_fields']``. An organised cloud
(HEIGHT > 1) gets row = index // WIDTH and column = index % WIDTH; its points without a return
(NaN coordinates) are dropped and counted as ``invalid_returns``. ``VIEWPOINT`` (the acquisition
pose, tx ty tz qw qx qy qz) is recorded in the meta, not applied. ``binary_compressed`` (LZF) is
refused with a message; so is an ascii body whose last line has no line end (a file cut mid-line).
Errors name the file and the header line, data line or byte.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanflow.errors import DriverError
from scanflow.scan import Scan

HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
VERSIONS = ("0.7", ".7", "0.6", ".6")
MAX_HEADER_LINES = 1000
_KINDS = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
          ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}  # fmt: skip
REFLECTANCE_NAMES = ("intensity", "reflectance", "i")
TIME_NAMES = ("time", "timestamp")
IDENTITY_VIEWPOINT = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]


def read(path: str | Path) -> Scan:
    """Read one PCD file as a Scan (points, reflectance, colour, time, grid; meta)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DriverError(path, None, "file not found") from None
    header, data_start, data_line = _header(path, raw)
    fields, sizes, types, counts = header["FIELDS"], header["SIZE"], header["TYPE"], header["COUNT"]
    n = header["POINTS"]
    if header["DATA"] == "ascii":
        columns = _ascii(path, raw[data_start:], n, sum(counts), data_line)
        table, col = {}, 0
        for name, size, kind, count in zip(fields, sizes, types, counts):
            table[name] = columns[:, col : col + count] if count > 1 else columns[:, col]
            if name.lower() in ("rgb", "rgba"):
                table[name] = _packed_colour_from_ascii(columns[:, col], kind, size)
            col += count
    else:
        table = _binary(path, raw, data_start, n, fields, sizes, types, counts)
    return _scan(path, header, table)


# -- header --------------------------------------------------------------------------------------


def _header(path: Path, raw: bytes) -> tuple[dict, int, int]:
    """The header entries, the byte offset of the data and the line number of its first line."""
    entries: dict = {}
    pos = 0
    for line_no in range(1, MAX_HEADER_LINES + 1):
        end = raw.find(b"\n", pos)
        if end < 0:
            raise DriverError(
                path, f"line {line_no}", "the header ends before its DATA line (truncated or not a PCD file)"
            )
        try:
            text = raw[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            raise DriverError(path, f"line {line_no}", "the header is not ASCII text (not a PCD file?)") from None
        pos = end + 1
        if not text or text.startswith("#"):
            continue
        key, _, rest = text.partition(" ")
        key = key.upper()
        values = rest.split()
        where = f"line {line_no}"
        if key not in HEADER_KEYS:
            raise DriverError(path, where, f"unknown header entry {key!r} (expected one of {' '.join(HEADER_KEYS)})")
        if key in entries:
            raise DriverError(path, where, f"{key} given twice")
        if not values:
            raise DriverError(path, where, f"{key} has no value")
        entries[key] = (values, where)
        if key == "DATA":
            return _check_header(path, entries), pos, line_no + 1
    raise DriverError(path, f"line {MAX_HEADER_LINES}", "no DATA line in the first lines (not a PCD file?)")


def _check_header(path: Path, entries: dict) -> dict:
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT"):
        if key not in entries:
            raise DriverError(path, entries["DATA"][1], f"the header has no {key} entry before DATA")
    if "VERSION" in entries and entries["VERSION"][0][0] not in VERSIONS:
        values, where = entries["VERSION"]
        raise DriverError(path, where, f"PCD version {values[0]!r}: this reader knows 0.6 and 0.7")
    fields, where = entries["FIELDS"]
    if len(set(fields)) != len(fields):
        raise DriverError(path, where, f"a field is named twice in FIELDS {' '.join(fields)}")
    names = [f.lower() for f in fields]
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise DriverError(path, where, f"FIELDS {' '.join(fields)} lacks {' '.join(missing)}")
    out = {"FIELDS": fields, "VERSION": entries["VERSION"][0][0] if "VERSION" in entries else None}
    for key, default in (("SIZE", None), ("TYPE", None), ("COUNT", ["1"] * len(fields))):
        values, w = entries.get(key, (default, entries["FIELDS"][1]))
        if len(values) != len(fields):
            raise DriverError(path, w, f"{key} has {len(values)} values for {len(fields)} FIELDS")
        out[key] = values
    out["TYPE"] = [t.upper() for t in out["TYPE"]]
    for key in ("SIZE", "COUNT"):
        out[key] = [_int(path, entries.get(key, (None, entries["FIELDS"][1]))[1], key, v, 1) for v in out[key]]
    for name, kind, size, w in zip(fields, out["TYPE"], out["SIZE"], [entries["TYPE"][1]] * len(fields)):
        if (kind, size) not in _KINDS:
            raise DriverError(
                path, w, f"field {name}: TYPE {kind} with SIZE {size} is not a PCD type (F 4/8, I or U 1/2/4/8)"
            )
    for key in ("WIDTH", "HEIGHT", "POINTS"):
        if key in entries:
            values, w = entries[key]
            out[key] = _int(path, w, key, values[0], 0)
    if "POINTS" not in out:
        out["POINTS"] = out["WIDTH"] * out["HEIGHT"]
    if out["WIDTH"] * out["HEIGHT"] != out["POINTS"]:
        raise DriverError(
            path,
            entries.get("POINTS", entries["WIDTH"])[1],
            f"POINTS {out['POINTS']} is not WIDTH x HEIGHT = {out['WIDTH']} x {out['HEIGHT']}",
        )
    if out["POINTS"] == 0:
        raise DriverError(path, entries.get("POINTS", entries["WIDTH"])[1], "the file declares no points (empty scan)")
    viewpoint = IDENTITY_VIEWPOINT
    if "VIEWPOINT" in entries:
        values, w = entries["VIEWPOINT"]
        try:
            viewpoint = [float(v) for v in values]
        except ValueError:
            viewpoint = []
        if len(viewpoint) != 7 or not np.all(np.isfinite(viewpoint)):
            raise DriverError(path, w, f"VIEWPOINT needs 7 numbers (tx ty tz qw qx qy qz), got {' '.join(values)}")
    out["VIEWPOINT"] = viewpoint
    mode, w = entries["DATA"]
    mode = mode[0].lower()
    if mode == "binary_compressed":
        raise DriverError(
            path,
            w,
            "DATA binary_compressed (LZF) is not supported: convert the file to binary or ascii (pcl_convert_pcd_ascii_binary)",
        )
    if mode not in ("ascii", "binary"):
        raise DriverError(path, w, f"DATA {mode!r}: expected ascii, binary or binary_compressed")
    out["DATA"] = mode
    return out


def _int(path: Path, where: str, key: str, text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise DriverError(path, where, f"{key} {text!r} is not a whole number") from None
    if value < minimum:
        raise DriverError(path, where, f"{key} {value} must be at least {minimum}")
    return value


# -- data ----------------------------------------------------------------------------------------


def _ascii(path: Path, body: bytes, n: int, width: int, first_line: int) -> np.ndarray:
    """(n, width) float64 table of an ascii body; a bad line is named."""
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError as e:
        line = first_line + body[: e.start].count(b"\n")
        raise DriverError(path, f"line {line}", "data is not ASCII text") from None
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError:
        values = None
    if values is not None and values.size == n * width:
        body_end = text.rstrip(" \t\r\0")
        if body_end and not body_end.endswith("\n"):
            # A file cut mid-line may end in a shorter number that still parses: refuse it.
            raise DriverError(
                path, f"line {first_line + body_end.count(chr(10))}", "the last line is cut (no line end)"
            )
        return values.reshape(n, width)
    # Slow path: find the first line that is wrong, or say how many are missing.
    lines = text.split("\n")
    count = 0
    for k, line in enumerate(lines):
        tokens = line.split()
        if not tokens:
            continue
        where = f"line {first_line + k}"
        if count == n:
            raise DriverError(path, where, f"more point lines than POINTS {n}")
        if len(tokens) != width:
            raise DriverError(path, where, f"expected {width} values, found {len(tokens)}")
        for j, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                raise DriverError(path, where, f"value {j + 1} {tok!r} is not a number") from None
        count += 1
    if not text.endswith("\n") and count == n:
        raise DriverError(path, f"line {first_line + len(lines) - 1}", "the last line is cut (no line end)")
    raise DriverError(
        path, f"line {first_line + len(lines) - 1}", f"truncated: {count} point lines, POINTS declares {n}"
    )


def _packed_colour_from_ascii(values: np.ndarray, kind: str, size: int) -> np.ndarray:
    if kind == "F" and size == 4:
        return values.astype(np.float32).view(np.uint32)
    return values.astype(np.uint64).astype(np.uint32)


def _binary(path, raw: bytes, start: int, n: int, fields, sizes, types, counts) -> dict:
    dtype = np.dtype(
        [(f"f{j}", _KINDS[(t, s)], (c,) if c > 1 else ()) for j, (t, s, c) in enumerate(zip(types, sizes, counts))]
    )
    need = n * dtype.itemsize
    have = len(raw) - start
    if have < need:
        full = have // dtype.itemsize
        raise DriverError(
            path,
            f"byte {start + full * dtype.itemsize}",
            f"truncated: {n} points of {dtype.itemsize} bytes need {need} bytes of data from byte {start}, "
            f"the file has {have} ({full} whole points)",
        )
    extra = raw[start + need :]
    if extra.strip(b" \r\n\t\x00"):
        raise DriverError(
            path, f"byte {start + need}", f"{len(extra)} bytes after the last of the {n} points the header declares"
        )
    records = np.frombuffer(raw, dtype=dtype, count=n, offset=start)
    table = {}
    for j, name in enumerate(fields):
        col = records[f"f{j}"]
        if name.lower() in ("rgb", "rgba"):
            col = col.view(np.uint32) if col.dtype.itemsize == 4 and col.ndim == 1 else col.astype(np.uint32)
        table[name] = col
    return table


# The usual scales of a float intensity (PCL's PointXYZI carries whatever the sensor driver wrote: 0..1
# normalised, 0..255 like Velodyne's, or 16-bit counts).
FLOAT_INTENSITY_SCALES = ((0.0, 1.0), (0.0, 255.0), (0.0, 65535.0))


def _declared_range(kind: str, size: int, values: np.ndarray) -> list | None:
    """The range a PCD field's type declares: an integer type's own span (U 1: 0..255); for a float
    field, which the format leaves unscaled, the smallest usual scale that holds the data, else None."""
    bits = 8 * size
    if kind == "U":
        return [0, 2**bits - 1]
    if kind == "I":
        return [-(2 ** (bits - 1)), 2 ** (bits - 1) - 1]
    if len(values) == 0 or not np.isfinite(values).all():
        return None  # NaN is refused right after, naming the point
    lo, hi = float(values.min()), float(values.max())
    return next(([a, b] for a, b in FLOAT_INTENSITY_SCALES if a <= lo and hi <= b), None)


def _scan(path: Path, header: dict, table: dict) -> Scan:
    lower = {name.lower(): name for name in table}
    x, y, z = (np.asarray(table[lower[c]], dtype=np.float64) for c in "xyz")
    xyz = np.column_stack([x, y, z])
    n = len(xyz)
    width, height = header["WIDTH"], header["HEIGHT"]
    organised = height > 1
    keep = np.isfinite(xyz).all(axis=1)
    if not organised and not keep.all():
        i = int(np.flatnonzero(~keep)[0])
        raise DriverError(
            path, f"point {i}", f"{int((~keep).sum())} points of an unorganised cloud have NaN or infinite coordinates"
        )
    used = {lower[c] for c in "xyz"}
    meta = {
        "source_format": "pcd",
        "pcd_version": header["VERSION"],
        "fields": list(header["FIELDS"]),
        "data": header["DATA"],
        "width": width,
        "height": height,
        "viewpoint": header["VIEWPOINT"],
        "invalid_returns": int(n - keep.sum()),
    }
    scan = Scan(xyz=xyz[keep], meta=meta)
    for name in REFLECTANCE_NAMES:
        if name in lower and np.ndim(table[lower[name]]) == 1:
            scan.reflectance = np.asarray(table[lower[name]], dtype=np.float32)[keep]
            meta["reflectance_field"] = lower[name]
            i = header["FIELDS"].index(lower[name])
            meta["reflectance_range"] = _declared_range(header["TYPE"][i], int(header["SIZE"][i]), scan.reflectance)
            used.add(lower[name])
            break
    for name in ("rgb", "rgba"):
        if name in lower:
            packed = np.asarray(table[lower[name]], dtype=np.uint32)[keep]
            scan.rgb = np.column_stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255]).astype(np.uint8)
            used.add(lower[name])
            break
    for name in TIME_NAMES:
        if (
            name in lower
            and header["TYPE"][header["FIELDS"].index(lower[name])] == "F"
            and np.ndim(table[lower[name]]) == 1
        ):
            scan.time = np.asarray(table[lower[name]], dtype=np.float64)[keep]
            used.add(lower[name])
            break
    if organised:
        index = np.flatnonzero(keep)
        scan.row = (index // width).astype(np.int32)
        scan.column = (index % width).astype(np.int32)
        meta["grid"] = [height, width]
    meta["ignored_fields"] = [f for f in header["FIELDS"] if f not in used]
    if scan.reflectance is not None and not np.isfinite(scan.reflectance).all():
        i = int(np.flatnonzero(~np.isfinite(scan.reflectance))[0])
        raise DriverError(path, f"point {i}", f"field {meta['reflectance_field']} is NaN or infinite")
    if len(scan) == 0:
        raise DriverError(path, "points", "every point of the organised cloud is NaN (no returns)")
    return scan
