"""The registered model in open formats: LAS/LAZ 1.4, binary PLY, plain-text matrices (docs/export.md).

Points are written in the site frame (``p_site = T_site_scan p_scan``); a scan is read, transformed and
written before the next is read, so memory holds one scan, never the campaign. Every byte derives from
the inputs: the LAS creation date is the last survey day's, not today's.
"""

from __future__ import annotations

import datetime
import itertools
import json

import numpy as np

from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.scan import Scan

SCALE_M = 1e-4  # LAS integer step: 0.1 mm, well below the scanner's few-mm noise
CHUNK_POINTS = 2_000_000  # points converted and written at a time: a 10 M-point scan is five chunks
SOFTWARE = "scanflow 0.1.0"
LAS_POINT_FORMAT = 7  # LAS 1.4: xyz, intensity, gps_time, RGB (16 bit); 8 would add NIR, which we lack
# Extra bytes, documented in the LAS file's Extra Bytes VLR and in docs/export.md.
EXTRA_DIMS = (
    ("range", "f4", "distance scanner-point (m)"),
    ("reflectance", "f4", "as the source gives it (VLR 2)"),  # its range: VLR scanflow 2
    ("scan_row", "u2", "row in the scanner grid"),
    ("scan_column", "u2", "column in the scanner grid"),
    ("coloured", "u1", "1 if a photo gave RGB"),
)


def site_crs(site: dict, reference_scan: str):
    """The CRS of the site frame: the config's ``site.crs`` (EPSG code or WKT), or, for a local frame,
    an engineering CRS that says what the frame is (origin and axes of the reference scan, metres)."""
    import pyproj

    text = site.get("crs")
    if text:
        try:
            return pyproj.CRS.from_user_input(text)
        except pyproj.exceptions.CRSError as e:
            raise ScanflowError("site config", "site.crs", f"not a CRS PROJ understands: {e}") from None
    name = f"scanflow site frame of {site['id']}: scanner frame of {reference_scan}"
    wkt = (
        f'ENGCRS["{name}",EDATUM["reference scan {reference_scan}"],CS[Cartesian,3],'
        'AXIS["x (forward of the reference scan)",unspecified,ORDER[1],LENGTHUNIT["metre",1]],'
        'AXIS["y (left)",unspecified,ORDER[2],LENGTHUNIT["metre",1]],'
        'AXIS["z (up)",up,ORDER[3],LENGTHUNIT["metre",1]]]'
    )
    return pyproj.CRS.from_wkt(wkt)


OFFSET_STEP_M = 1000.0  # LAS offsets are whole kilometres: readable, and a local site keeps offset 0
LAS_REACH_M = np.iinfo(np.int32).max * SCALE_M  # 214748 m either side of the offset at 0.1 mm steps


def site_bounds(boxes: list[tuple], poses: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The site-frame bounding box of scans from their scan-frame boxes ``(min, max)`` (the import
    summaries' ``bbox``) and poses ``T_site_scan``: each box's eight corners transformed, so no point is read."""
    lows, highs = [], []
    for (lo, hi), T in zip(boxes, poses):
        corners = np.array(list(itertools.product(*zip(np.asarray(lo, float), np.asarray(hi, float)))))
        site = se3.transform_points(np.asarray(T, float), corners)
        lows.append(site.min(axis=0))
        highs.append(site.max(axis=0))
    return np.min(lows, axis=0), np.max(highs, axis=0)


def las_offset(low, high, where: str = "export") -> np.ndarray:
    """LAS offsets for a site whose points lie within ``low .. high`` (site frame, metres): the box's
    centre rounded to whole kilometres, so that any site up to 2 x 213 km across (projected CRS eastings and
    northings of millions of metres included) keeps 0.1 mm steps. A site too large for that is refused."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise ScanflowError(where, "bbox", "the site's bounding box is not finite")
    offset = np.round((low + high) / 2 / OFFSET_STEP_M) * OFFSET_STEP_M
    reach = np.maximum(high - offset, offset - low).max()
    if reach >= LAS_REACH_M:
        raise ScanflowError(where, "bbox", f"the site spans {np.max(high - low) / 1e3:.0f} km, more than LAS "
                            f"holds at 0.1 mm steps ({2 * LAS_REACH_M / 1e3:.0f} km)")  # fmt: skip
    return offset + 0.0  # no -0.0 in the header


def reflectance_range(summary: dict, where: str = "import summary") -> tuple[float, float, str]:
    """``(low, high, how)`` of one scan's reflectance in the exports, from its import summary's
    ``reflectance`` (min, max, declared_range): the range the source declared (``how`` "declared": LAS
    0..65535, E57 intensityLimits, PTX 0..1, ...), widened to the data where values lie outside it
    ("declared, widened to the data"), or, where the source declares none (3DTK), the data's own span
    ("observed"). A scan without reflectance: (0, 1, "none")."""
    ref = summary.get("reflectance")
    if not ref:
        return 0.0, 1.0, "none"
    lo, hi = float(ref["min"]), float(ref["max"])
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ScanflowError(where, "reflectance", f"min {lo} / max {hi} are not finite")
    declared = ref.get("declared_range")
    if declared is None:
        low, high, how = lo, hi, "observed"
    else:
        low, high = float(declared[0]), float(declared[1])
        how = "declared"
        if lo < low or hi > high:
            low, high, how = min(lo, low), max(hi, high), "declared, widened to the data"
    if high <= low:  # one value only: any span that holds it
        high = low + 1.0
    return low, high, how


def las_intensity(reflectance: np.ndarray, low: float, high: float) -> np.ndarray:
    """LAS's 16-bit intensity from the source's values: ``low .. high`` onto 0 .. 65535 (LAS asks for the
    full 16 bits), so that 8-bit, 16-bit and 0..1 sources end up on the same scale."""
    frac = (np.asarray(reflectance, np.float64) - low) / (high - low)
    return np.round(np.clip(frac, 0.0, 1.0) * 65535).astype(np.uint16)


def las_header(crs, scan_ids: list[str], creation_date: datetime.date | None, offset=(0.0, 0.0, 0.0),
               reflectance_ranges: dict | None = None):  # fmt: skip
    """A LAS 1.4 point format 7 header with the extra bytes, the CRS as WKT and the scan id table.

    ``point_source_id`` k (1-based) is scan ``scan_ids[k - 1]``; the table is a VLR (user id "scanflow",
    record 1, JSON) so that a reader without scanflow can map ids back to names. Record 2 (JSON) says
    how each scan's intensity was scaled to 16 bits: ``{scan: {"range": [low, high], "how": ...}}`` (see
    ``reflectance_range``); scans not named there were scaled from 0..1."""
    import laspy

    header = laspy.LasHeader(point_format=LAS_POINT_FORMAT, version="1.4")
    header.add_extra_dims([laspy.ExtraBytesParams(n, t, description=d) for n, t, d in EXTRA_DIMS])
    header.add_crs(crs)
    header.scales = np.array([SCALE_M] * 3)
    header.offsets = np.asarray(offset, dtype=float)
    header.generating_software = SOFTWARE
    header.system_identifier = "scanflow export"
    header.creation_date = creation_date
    header.global_encoding.gps_time_type = laspy.header.GpsTimeType.STANDARD
    table = json.dumps({"point_source_id": {str(k + 1): s for k, s in enumerate(scan_ids)}}, sort_keys=True)
    header.vlrs.append(laspy.VLR("scanflow", 1, "scan ids by point_source_id", table.encode()))
    if reflectance_ranges:
        scaling = {s: {"range": [r[0], r[1]], "how": r[2]} for s, r in reflectance_ranges.items()}
        text = json.dumps({"intensity_from_reflectance": scaling, "intensity_range": [0, 65535]}, sort_keys=True)
        header.vlrs.append(laspy.VLR("scanflow", 2, "16-bit intensity from ranges", text.encode()))
    return header


def gps_standard_seconds(iso: str | None) -> float:
    """Adjusted standard GPS time (GPS seconds - 1e9), LAS 1.4's convention; 0 when unknown."""
    from scanflow.e57_export import iso_utc_to_gps  # the one ISO -> GPS conversion (with the leap seconds)

    return iso_utc_to_gps(iso) - 1e9 if iso else 0.0


def registered_points(header, scan: Scan, T_site_scan: np.ndarray, source_id: int, gps_time: float,
                      coloured: np.ndarray | None, path: str, reflectance_range=(0.0, 1.0), first: int = 0):  # fmt: skip
    """One scan as a LAS point record in the site frame. ``coloured``: which points a photo coloured
    (None: no photo coloured this scan; its RGB is the source's own where it has one, else 0).
    ``reflectance_range``: the source's range of the scan's reflectance, mapped onto the 16-bit
    intensity (the raw values stay in the ``reflectance`` extra bytes). ``first``: the index of the
    scan's first point here, when ``scan`` is a part of it (for the messages)."""
    import laspy

    xyz = np.asarray(scan.xyz, dtype=float)
    if not np.isfinite(xyz).all():
        bad = int(np.flatnonzero(~np.isfinite(xyz).all(axis=1))[0])
        raise ScanflowError(path, f"vertex {first + bad}", "coordinate is NaN or infinite")
    site = se3.transform_points(T_site_scan, xyz)
    if np.abs(site - header.offsets).max(initial=0.0) >= LAS_REACH_M:
        raise ScanflowError(path, "x y z", f"a site coordinate lies more than {LAS_REACH_M:.0f} m from the LAS "
                            f"offset {header.offsets.tolist()} (the range at 0.1 mm steps)")  # fmt: skip
    n = len(xyz)
    points = laspy.ScaleAwarePointRecord.zeros(n, header=header)
    points.x, points.y, points.z = site[:, 0], site[:, 1], site[:, 2]
    reflectance = (
        np.zeros(n, np.float32) if scan.reflectance is None else np.asarray(scan.reflectance, np.float32)
    )
    points.intensity = las_intensity(reflectance, float(reflectance_range[0]), float(reflectance_range[1]))
    points.point_source_id = np.full(n, source_id, dtype=np.uint16)
    points.gps_time = np.full(n, gps_time)
    if scan.rgb is not None:  # from the photos (``coloured`` says which points) or the source's own colour
        rgb = np.asarray(scan.rgb, dtype=np.uint16) * 257  # 8 -> 16 bit, 255 -> 65535
        points.red, points.green, points.blue = rgb[:, 0], rgb[:, 1], rgb[:, 2]
        if coloured is not None:
            points["coloured"] = coloured.astype(np.uint8)
    points["range"] = np.linalg.norm(xyz, axis=1).astype(np.float32)
    points["reflectance"] = reflectance
    if scan.row is not None:
        points["scan_row"] = np.asarray(scan.row).astype(np.uint16)
        points["scan_column"] = np.asarray(scan.column).astype(np.uint16)
    return points


class PlyStream:
    """Binary little-endian PLY written scan by scan: the header needs the total count, which the
    import summaries give before any point is read."""

    DTYPE = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                      ("reflectance", "<f4"), ("scan_index", "<u2"), ("coloured", "u1")])  # fmt: skip
    _PLY_TYPES = {"<f8": "double", "|u1": "uchar", "<f4": "float", "<u2": "ushort"}

    def __init__(self, file, total: int, comments: list[str]):
        self.file, self.total, self.written = file, total, 0
        lines = ["ply", "format binary_little_endian 1.0"] + [f"comment {c}" for c in comments]
        lines.append(f"element vertex {total}")
        for name in self.DTYPE.names:
            lines.append(f"property {self._PLY_TYPES[self.DTYPE[name].str]} {name}")
        file.write(("\n".join(lines + ["end_header"]) + "\n").encode("ascii"))

    def write(self, site_xyz, rgb, reflectance, scan_index: int, coloured) -> None:
        block = np.zeros(len(site_xyz), dtype=self.DTYPE)
        block["x"], block["y"], block["z"] = np.asarray(site_xyz, dtype=float).T
        if rgb is not None:
            block["red"], block["green"], block["blue"] = np.asarray(rgb).T
            block["coloured"] = coloured
        if reflectance is not None:
            block["reflectance"] = reflectance
        block["scan_index"] = scan_index
        self.file.write(block.tobytes())
        self.written += len(block)

    def close(self) -> None:
        if self.written != self.total:
            raise ScanflowError(self.file.name, "element vertex", f"header says {self.total} points, wrote {self.written}")


def matrix_text(scan_id: str, T: np.ndarray) -> str:
    """The 4x4 ``T_site_scan`` as four rows of text, with a comment saying the direction and units."""
    rows = "\n".join(" ".join(f"{v:.12g}" for v in row) for row in np.asarray(T, dtype=float))
    return (f"# {scan_id}: T_site_scan, row-major 4x4; p_site = T p_scan; metres; "
            "source: global registration\n" + rows + "\n")  # fmt: skip


def creation_date(days: list[dict], acquired: list[str | None]) -> datetime.date | None:
    """The last survey day's date from the config, else the newest scan's acquisition date."""
    dates = [datetime.date.fromisoformat(d["date"]) for d in days if d.get("date")]
    if dates:
        return max(dates)
    times = [datetime.date.fromisoformat(a[:10]) for a in acquired if a]
    return max(times) if times else None


def coloured_mask(scan: Scan, colour_meta: dict | None, path: str) -> np.ndarray | None:
    """Which points a photo coloured, from the colour stage's packed mask of uncoloured points."""
    if scan.rgb is None or not colour_meta:
        return None
    import base64
    import zlib

    mask = colour_meta.get("uncoloured_mask")
    try:
        bits = np.frombuffer(zlib.decompress(base64.b64decode(mask["data"])), dtype=np.uint8)
        uncoloured = np.unpackbits(bits, count=len(scan.xyz)).astype(bool)
    except Exception as e:  # a damaged header: base64, zlib and numpy each raise their own
        raise ScanflowError(path, "scanflow-meta colour.uncoloured_mask", f"cannot decode: {e}") from None
    return ~uncoloured

