"""LAS / LAZ reader (laspy + lazrs), versions 1.0-1.4, all point formats.

Coordinates are the scaled float64 values in the file's own CRS and units (no axis swap, no unit change:
``meta['crs_linear_unit']`` says whether they are metres or, for many US surveys, feet).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanflow.errors import DriverError
from scanflow.scan import Scan

MAX_LISTED_SOURCE_IDS = 64


def _crs(header) -> dict:
    """``crs_wkt`` (and its linear unit) from the WKT or GeoTIFF VLRs; pyproj is optional."""
    try:
        crs = header.parse_crs()
    except ImportError:  # no pyproj: a WKT VLR can still be passed on verbatim
        wkt = [v.string for v in list(header.vlrs) + list(header.evlrs or []) if getattr(v, "string", "")]
        return {"crs_wkt": wkt[0]} if wkt else {}
    except Exception:  # unparsable GeoKeys: report no CRS rather than refuse the points
        return {}
    if crs is None:
        return {}
    out = {"crs_wkt": crs.to_wkt()}
    if crs.axis_info:
        out["crs_linear_unit"] = crs.axis_info[0].unit_name
    return out


def read(path: str | Path) -> Scan:
    """Read every point of a LAS or LAZ file."""
    import laspy

    path = Path(path)
    try:
        reader = laspy.open(str(path))
    except Exception as exc:  # bad signature, short header, unknown version
        raise DriverError(path, "header", f"not a readable LAS/LAZ file: {exc}") from None
    with reader:
        header = reader.header
        n = int(header.point_count)
        fmt = header.point_format
        if not header.are_points_compressed:
            # laspy's own message for a short file is only "buffer size must be a multiple of element size"
            need = header.offset_to_point_data + n * fmt.size
            have = path.stat().st_size
            if have < need:
                whole = max(0, (have - header.offset_to_point_data) // fmt.size)
                raise DriverError(path, f"byte {have}", f"truncated: the header declares {n} points of {fmt.size} "
                                  f"bytes ({need} bytes in all) but the file ends after {whole} whole points")
        try:
            las = reader.read()
        except Exception as exc:  # lazrs: "failed to fill whole buffer" on a cut LAZ
            raise DriverError(path, "point data", f"cannot decode the {n} points the header declares "
                              f"(truncated or corrupt?): {exc}") from None

    dims = set(fmt.dimension_names)
    meta = {
        "source_format": "las",
        "las_version": f"{header.version.major}.{header.version.minor}",
        "point_format": int(fmt.id),
        "reflectance_range": [0, 65535],  # LAS intensity is an unsigned 16-bit integer
        **_crs(header),
    }
    ids = np.unique(np.asarray(las.point_source_id))
    if len(ids) <= MAX_LISTED_SOURCE_IDS:
        meta["point_source_ids"] = [int(i) for i in ids]

    scan = Scan(xyz=np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]), meta=meta)
    scan.reflectance = np.asarray(las.intensity, dtype=np.float32)
    if {"red", "green", "blue"} <= dims:
        rgb = np.column_stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)])
        # LAS asks for 16-bit colour, but many writers store 8-bit values as they are
        eight_bit = n == 0 or int(rgb.max()) <= 255
        meta["rgb_source_bits"] = 8 if eight_bit else 16
        scan.rgb = (rgb if eight_bit else rgb >> 8).astype(np.uint8)
    if "gps_time" in dims:
        scan.time = np.asarray(las.gps_time, dtype=np.float64)
        # global encoding bit 0: seconds of the GPS week, or adjusted standard GPS time (GPS s - 1e9)
        meta["gps_time_type"] = "adjusted_standard" if int(header.global_encoding.value) & 1 else "week_seconds"
    return scan
