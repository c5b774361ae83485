"""ASTM E57 reader (pye57 / libE57Format): one scan of a possibly multi-scan file.

Points stay in the scan's local frame exactly as stored (E57 keeps its coordinates, CONTRACT.md); the
scan's E57 pose becomes ``Scan.pose`` (T_site_scan).
"""

from __future__ import annotations

import re
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from scanflow import se3
from scanflow.errors import DriverError
from scanflow.scan import Scan

PAGE_BYTES = 1024  # libE57 reports checksum errors by physical page of this size

# Dates (UTC) from which GPS time is ahead of UTC by one more leap second; 18 s since 2017.
_LEAP_DATES = [
    (1981, 7), (1982, 7), (1983, 7), (1985, 7), (1988, 1), (1990, 1), (1991, 1), (1992, 7), (1993, 7),
    (1994, 7), (1996, 1), (1997, 7), (1999, 1), (2006, 1), (2009, 1), (2012, 7), (2015, 7), (2017, 1),
]
_GPS_EPOCH = datetime(1980, 1, 6, tzinfo=timezone.utc)


def gps_to_iso_utc(seconds: float) -> str:
    """E57 dateTimeValue (GPS seconds since 1980-01-06, no leap seconds) as an ISO 8601 UTC string."""
    gps = _GPS_EPOCH + timedelta(seconds=float(seconds))
    # the k-th leap second happened at GPS label (date_k + k s)
    leap = sum(gps >= datetime(y, m, 1, tzinfo=timezone.utc) + timedelta(seconds=k)
               for k, (y, m) in enumerate(_LEAP_DATES, 1))
    return (gps - timedelta(seconds=leap)).isoformat().replace("+00:00", "Z")


def _library_error(path, exc: Exception) -> DriverError:
    """Turn a libE57 exception (a multi-line debug report) into one DriverError line."""
    text = str(exc)
    what = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
    context = re.search(r"context:(.*)", text)
    details = re.sub(r"\bfileName=\S+\s*", "", context.group(1)).strip() if context else ""
    where = None
    page = re.search(r"\bpage=(\d+)", details)
    offset = re.search(r"\b\w*[oO]ffset=(\d+)", details)
    declared = re.search(r"filePhysicalLength=(\d+) file->length=(\d+)", details)
    if declared:  # the usual sign of a truncated copy
        where = f"byte {declared.group(2)}"
        what += f": the header declares {declared.group(1)} bytes but the file has {declared.group(2)} (truncated?)"
        details = ""
    elif page:
        where = f"byte {int(page.group(1)) * PAGE_BYTES}"
    elif offset:
        where = f"byte {offset.group(1)}"
    if details:
        what += f" [{details}]"
    return DriverError(path, where, f"not a readable E57 file (corrupt, truncated or another format): {what}")


def _library_errors():
    """What pye57 / libE57 raise on a bad file (not our own bugs, which should stay tracebacks)."""
    from pye57 import libe57

    return (libe57.E57Exception, ValueError, RuntimeError, OSError)


def _open(path):
    import pye57

    try:
        return pye57.E57(str(path))
    except _library_errors() as exc:  # libE57 raises its own E57Exception on any bad header or page
        raise _library_error(path, exc) from None


def count_scans(path: str | Path) -> int:
    """Number of scans (data3D entries) in an E57 file."""
    with _open(path) as e57:
        try:
            return int(e57.scan_count)
        except _library_errors() as exc:
            raise _library_error(path, exc) from None


def _value(node):
    from pye57 import libe57

    return node.scaledValue() if isinstance(node, libe57.ScaledIntegerNode) else node.value()


def _child(node, name):
    """Value of an optional child element, or None (checking first avoids libE57 exceptions)."""
    return _value(node[name]) if node.isDefined(name) else None


def _limits(scan_node, proto, group, lo, hi, field):
    """[min, max] from the scan's limits group, else the point prototype's declared bounds."""
    if scan_node.isDefined(f"{group}/{lo}") and scan_node.isDefined(f"{group}/{hi}"):
        return [float(_value(scan_node[group][lo])), float(_value(scan_node[group][hi]))]
    node = proto[field]
    if hasattr(node, "scaledMinimum"):
        return [float(node.scaledMinimum()), float(node.scaledMaximum())]
    return [float(node.minimum()), float(node.maximum())]


def read(path: str | Path, index: int = 0) -> Scan:
    """Read scan ``index`` (0-based) of an E57 file."""
    with _open(path) as e57:
        try:
            return _read(path, e57, index)
        except DriverError:
            raise
        except _library_errors() as exc:
            raise _library_error(path, exc) from None


def _read(path, e57, index) -> Scan:
    from pye57 import libe57

    n_scans = int(e57.scan_count)
    if not isinstance(index, (int, np.integer)) or not 0 <= index < n_scans:
        raise DriverError(path, "index", f"scan index {index!r} is out of range: the file holds {n_scans} scan(s) "
                          f"(valid: 0..{n_scans - 1})" if n_scans else f"scan index {index!r}: the file holds no scans")
    node = e57.data3d[int(index)]
    points = node["points"]
    proto = libe57.StructureNode(points.prototype())
    names = {proto.get(i).elementName() for i in range(proto.childCount())}
    n = int(points.childCount())

    if {"cartesianX", "cartesianY", "cartesianZ"} <= names:
        coords, state = ["cartesianX", "cartesianY", "cartesianZ"], "cartesianInvalidState"
    elif {"sphericalRange", "sphericalAzimuth", "sphericalElevation"} <= names:
        coords, state = ["sphericalRange", "sphericalAzimuth", "sphericalElevation"], "sphericalInvalidState"
    else:
        raise DriverError(path, f"data3D/{index}/points", f"no cartesianX/Y/Z or sphericalRange/Azimuth/Elevation "
                          f"fields (fields: {', '.join(sorted(names))})")
    # numpy dtypes that libE57 accepts as destination buffers (it has no int32: use int64)
    want = {c: "d" for c in coords}
    want.update({"intensity": "d", "colorRed": "H", "colorGreen": "H", "colorBlue": "H",
                 "rowIndex": "q", "columnIndex": "q", state: "b"})
    data, buffers = {}, libe57.VectorSourceDestBuffer()
    for name, dtype in want.items():
        if name in names:
            data[name] = np.empty(n, dtype)
            buffers.append(libe57.SourceDestBuffer(e57.image_file, name, data[name], n, True, True))
    reader = points.reader(buffers)
    try:
        got = reader.read()
    finally:
        reader.close()
    if got != n:
        raise DriverError(path, f"data3D/{index}/points", f"the scan declares {n} points but only {got} could be read")

    keep = data[state] == 0 if state in data else np.ones(n, bool)  # 1 = direction only, 2 = no return
    a, b, c = (data[k][keep] for k in coords)
    if state.startswith("spherical"):
        # E57 spherical: azimuth from +x towards +y, elevation from the xy plane, radians
        a, b, c = a * np.cos(c) * np.cos(b), a * np.cos(c) * np.sin(b), a * np.sin(c)
    xyz = np.column_stack([a, b, c])

    meta = {
        "source_format": "e57",
        "scan_name": _child(node, "name"),
        "scan_guid": _child(node, "guid"),
        "scans_in_file": n_scans,
        "invalid_returns": int(n - keep.sum()),
    }
    start = _child(node, "acquisitionStart/dateTimeValue")
    if start:  # pye57 writes 0.0 for "unknown"; 1980-01-06 would be a false date
        meta["acquired"] = gps_to_iso_utc(start)
    sensor = {k: _child(node, k) for k in ("sensorVendor", "sensorModel", "sensorSerialNumber")}
    if any(sensor.values()):
        meta["sensor"] = {k: v for k, v in sensor.items() if v}

    scan = Scan(xyz=xyz, meta=meta)
    if "intensity" in data:
        scan.reflectance = data["intensity"][keep].astype(np.float32)
        meta["reflectance_range"] = _limits(node, proto, "intensityLimits", "intensityMinimum",
                                            "intensityMaximum", "intensity")
    if {"colorRed", "colorGreen", "colorBlue"} <= data.keys():
        rgb = []
        for ch in ("Red", "Green", "Blue"):
            lo, hi = _limits(node, proto, "colorLimits", f"color{ch}Minimum", f"color{ch}Maximum", f"color{ch}")
            v = data[f"color{ch}"][keep].astype(np.float64)
            if (lo, hi) != (0, 255) and hi > lo:  # e.g. 16-bit colour: rescale to 0..255
                v = np.round((v - lo) * 255.0 / (hi - lo))
            rgb.append(np.clip(v, 0, 255))
        scan.rgb = np.column_stack(rgb).astype(np.uint8)
    if "rowIndex" in data and "columnIndex" in data:
        scan.row = data["rowIndex"][keep].astype(np.int32)
        scan.column = data["columnIndex"][keep].astype(np.int32)

    if node.isDefined("pose"):
        q = [_child(node, f"pose/rotation/{k}") for k in "wxyz"]
        t = [_child(node, f"pose/translation/{k}") for k in "xyz"]
        q = [1.0, 0.0, 0.0, 0.0] if None in q else q  # E57: a missing part of the pose is the identity
        t = [0.0, 0.0, 0.0] if None in t else t
        if not np.linalg.norm(q) > 0:
            raise DriverError(path, f"data3D/{index}/pose/rotation", f"the pose quaternion {q} is zero")
        scan.pose = se3.from_quaternion_wxyz(np.asarray(q) / np.linalg.norm(q), t)
    else:
        scan.pose = np.eye(4)
    return scan
