"""ASTM E57 export: every scan in its own frame with its pose, plus the photos as pinhole images.

Written with libE57Format through ``pye57.libe57`` (pye57's ``write_scan_raw`` stores coordinates in single
precision and has no ``isColorInvalid``, sensor or image support). One scan is in memory at a time: the scan
and image iterables are consumed lazily, and each scan's points go to libE57 in chunks of ``chunk_points``
(``CompressedVectorWriter.write(count)`` on reused buffers), so the writer adds a bounded buffer, never a
copy of the scan or of the campaign.

Per scan (``data3D``): guid, name, description, sensorVendor/Model/SerialNumber, acquisitionStart/End (GPS
seconds), ``pose`` = T_site_scan (rotation quaternion w, x, y, z with w >= 0, translation), cartesianBounds
(in the scan's own frame, as the standard asks), indexBounds (the grid), intensityLimits (the range the source
declared for the scan's intensities, [0, 1] by default; the values are written as they are), colorLimits
[0, 255], and the point fields cartesianX/Y/Z (float64, or scaled integers at ``xyz_resolution_m``),
intensity (float32), colorRed/Green/Blue + isColorInvalid (1 = no colour), rowIndex/columnIndex.

Per photo (``images2D``): guid, name, associatedData3DGuid (its scan), sensor strings, ``pose`` =
T_site_camera, and ``pinholeRepresentation`` with the JPEG bytes as they are (a blob) and imageWidth,
imageHeight, pixelWidth, pixelHeight, focalLength, principalPointX, principalPointY.

Camera conventions, OpenCV -> E57 (sources: libE57Format include/E57SimpleData.h, the field texts of ASTM
E2807: Image2D ``pose`` "describes the coordinate frame of the camera in the file-level coordinate system";
focalLength, pixelWidth, pixelHeight in metres; principalPointX/Y "in pixels", "the intersection of the z
axis of the camera coordinate frame with the image plane"):
- Pose direction: the same as a scan's, camera -> site, so T_site_camera is written as it is.
- Camera axes: the image plane is where the z axis meets it at focalLength, so z is the optical axis towards
  the scene; image x (columns) to the right and y (rows) down are the camera's x and y, which for a
  right-handed frame is OpenCV's frame exactly: ``R_E57_OPENCV`` is the identity. The standard's text as
  found gives no figure of the axes; readers differ (CloudCompare's E57Filter hands the pose unchanged to
  its own camera sensor model), so this is the one assumption, kept in one constant.
- Pixel origin: E57 image coordinates start at the image's upper-left corner (a centred principal point of
  a 4096-pixel-wide face is written as 2048, as in the cube-face images of scanner exports); OpenCV puts
  (0, 0) at the centre of the top-left pixel. So principalPointX = cx + 0.5, principalPointY = cy + 0.5.
- Focal length: E57 has one focalLength (m) and the pixel pitch (m): pixelWidth = the sensor's pitch
  (``pixel_width_m``, else ``DEFAULT_PIXEL_PITCH_M``), focalLength = fx * pixelWidth, pixelHeight =
  focalLength / fy; so fx = focalLength / pixelWidth, fy = focalLength / pixelHeight (non-square pixels
  carry fx != fy). Only these ratios matter for projection; photos are undistorted (no distortion terms).

GUIDs are uuid5 of ``guid_seed`` and a SHA-256 of the object's content (pose, points, fields, sensor, time;
for an image its pose, intrinsics and JPEG bytes); the file's guid is derived from all of them and written
last. libE57 embeds no clock, and no creationDateTime is written (optional in E57; pye57's default 0.0 would
read as 1980-01-06), so the same input gives the same bytes.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from typing import Iterable

import numpy as np

from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.files import atomic_path

log = logging.getLogger("scanflow.export")

CHUNK_POINTS = 1 << 18  # points per libE57 write: ~12 MB of buffers
DEFAULT_PIXEL_PITCH_M = 5e-6  # a nominal sensor pitch when the camera's is not known (only ratios matter)
PIXEL_ORIGIN_SHIFT = 0.5  # E57 principal point (from the image corner) minus OpenCV's (from the first pixel centre)
R_E57_OPENCV = np.eye(3)  # p_e57 = R_E57_OPENCV @ p_opencv for camera-frame coordinates (see the docstring)
_GPS_EPOCH = datetime(1980, 1, 6, tzinfo=timezone.utc)


@dataclass
class E57Scan:
    """One scan position: points in the scanner frame and its pose T_site_scan."""

    name: str
    pose: np.ndarray  # (4, 4) T_site_scan
    xyz: np.ndarray  # (N, 3) float64, scanner frame
    intensity: np.ndarray  # (N,) float32 within intensity_limits
    row: np.ndarray | None  # (N,) int grid row, or None for an unstructured scan
    column: np.ndarray | None
    rgb: np.ndarray | None = None  # (N, 3) uint8
    rgb_valid: np.ndarray | None = None  # (N,) bool; None = every colour valid
    sensor: dict = field(default_factory=dict)  # make, model, serial
    acquired_iso: str | None = None  # ISO 8601 UTC
    description: str = ""
    intensity_limits: tuple[float, float] = (0.0, 1.0)  # the source's declared range (E57 intensityLimits)


@dataclass
class E57Image:
    """One photo: JPEG bytes, T_site_camera (OpenCV camera frame) and OpenCV pinhole intrinsics (pixels)."""

    name: str
    scan_name: str
    pose: np.ndarray  # (4, 4) T_site_camera, camera x right, y down, z forward
    jpeg: bytes
    width: int
    height: int
    fx: float
    fy: float
    cx: float  # OpenCV: centre of the top-left pixel at (0, 0)
    cy: float
    sensor: dict = field(default_factory=dict)  # make, model, serial; optional pixel_width_m
    pixel_width_m: float | None = None


# -- GUIDs ----------------------------------------------------------------------------------------------


@contextlib.contextmanager
def content_guids(name: str):
    """pye57 draws GUIDs with uuid4; derive them from ``name`` instead so the same scan gives the same bytes."""
    import pye57.e57 as e57_module

    counter = iter(range(1 << 30))
    original = e57_module.uuid.uuid4

    class _Deterministic:
        @staticmethod
        def uuid4():
            return uuid.uuid5(uuid.NAMESPACE_URL, f"scanflow:{name}:{next(counter)}")

        def __getattr__(self, item):
            return getattr(uuid, item)

    e57_module.uuid = _Deterministic()
    try:
        yield
    finally:
        e57_module.uuid = uuid
        assert uuid.uuid4 is original


def _guid(seed: str, kind: str, name: str, digest: str) -> str:
    return "{%s}" % uuid.uuid5(uuid.NAMESPACE_URL, f"{seed}:{kind}:{name}:{digest}")


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if p is None:
            h.update(b"\0none")
        elif isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(memoryview(a).cast("B"))
        elif isinstance(p, bytes):
            h.update(p)
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\x1f")
    return h.hexdigest()


# -- time -----------------------------------------------------------------------------------------------


def iso_utc_to_gps(iso: str) -> float:
    """ISO 8601 UTC time as E57 dateTimeValue: GPS seconds since 1980-01-06 (GPS counts leap seconds)."""
    from drivers.e57 import _LEAP_DATES  # the one leap-second table (its inverse, gps_to_iso_utc, reads E57)

    t = datetime.fromisoformat(iso.replace("Z", "+00:00"))
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    leap = sum(t >= datetime(y, m, 1, tzinfo=timezone.utc) for y, m in _LEAP_DATES)
    return (t - _GPS_EPOCH) / timedelta(seconds=1) + leap


# -- writing --------------------------------------------------------------------------------------------


def write_e57(path, scans: Iterable[E57Scan], images: Iterable[E57Image], *, guid_seed: str,
              coordinate_metadata: str = "", chunk_points: int = CHUNK_POINTS,
              xyz_resolution_m: float | None = None) -> dict:  # fmt: skip
    """Write ``scans`` (each in its own frame, with its pose) and ``images`` to one E57 file, atomically.

    Both iterables are consumed once, one item at a time, scans first. ``xyz_resolution_m`` None keeps the
    coordinates as float64 (lossless); a value (e.g. 1e-4) stores scaled integers at that step (about half
    the bytes). ``coordinate_metadata`` is the root's CRS text (e.g. WKT), the points are never shifted.
    Returns {"scans": n, "points": total, "images": m}.
    """
    from pye57 import libe57

    if not (isinstance(chunk_points, int) and chunk_points > 0):
        raise ValueError(f"chunk_points must be a positive integer, not {chunk_points!r}")
    if xyz_resolution_m is not None and not (np.isfinite(xyz_resolution_m) and xyz_resolution_m > 0):
        raise ValueError(f"xyz_resolution_m must be positive, not {xyz_resolution_m!r}")
    n_scans = n_points = n_images = 0
    scan_guids: dict[str, str] = {}
    child_guids: list[str] = []
    with atomic_path(path) as tmp:
        imf = libe57.ImageFile(str(tmp), "w")
        try:
            imf.extensionsAdd("", libe57.E57_V1_0_URI)
            root = imf.root()
            root.set("formatName", libe57.StringNode(imf, "ASTM E57 3D Imaging Data File"))
            root.set("versionMajor", libe57.IntegerNode(imf, libe57.E57_FORMAT_MAJOR))
            root.set("versionMinor", libe57.IntegerNode(imf, libe57.E57_FORMAT_MINOR))
            root.set("e57LibraryVersion", libe57.StringNode(imf, libe57.E57_LIBRARY_ID))
            root.set("coordinateMetadata", libe57.StringNode(imf, coordinate_metadata))
            root.set("data3D", libe57.VectorNode(imf, True))
            root.set("images2D", libe57.VectorNode(imf, True))
            for scan in scans:
                if scan.name in scan_guids:
                    raise ScanflowError(path, f"scan {scan.name}", "the scan name appears twice")
                guid = _write_scan(imf, root["data3D"], scan, guid_seed, path, chunk_points, xyz_resolution_m)
                scan_guids[scan.name] = guid
                child_guids.append(guid)
                n_scans += 1
                n_points += len(scan.xyz)
                log.info("E57 scan %d %s: %d points", n_scans, scan.name, len(scan.xyz))
                del scan  # let it go before the iterable builds the next one
            for image in images:
                if image.scan_name not in scan_guids:
                    raise ScanflowError(path, f"image {image.name}",
                                        f"its scan {image.scan_name!r} is not among the exported scans")  # fmt: skip
                child_guids.append(_write_image(imf, root["images2D"], image, scan_guids[image.scan_name],
                                                guid_seed, path))  # fmt: skip
                n_images += 1
                del image
            # written last: the file's guid names this version of the whole content
            root.set("guid", libe57.StringNode(imf, _guid(guid_seed, "file", "", _digest(coordinate_metadata,
                                                                                       child_guids))))  # fmt: skip
            imf.close()
        except BaseException:
            imf.cancel()
            raise
    log.info("E57 %s: %d scans, %d points, %d images", path, n_scans, n_points, n_images)
    return {"scans": n_scans, "points": n_points, "images": n_images}


def _check_scan(scan: E57Scan, path) -> tuple[np.ndarray, ...]:
    where = f"scan {scan.name}"
    xyz = np.asarray(scan.xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ScanflowError(path, where, f"xyz must be (N, 3), not {xyz.shape}")
    n = len(xyz)
    if n == 0:
        raise ScanflowError(path, where, "the scan has no points")
    if not np.isfinite(xyz).all():
        raise ScanflowError(path, where, "xyz holds NaN or infinite coordinates")
    T = np.asarray(scan.pose, dtype=float)
    if T.shape != (4, 4) or not se3.is_rigid(T):
        raise ScanflowError(path, where, "the pose is not a rigid 4x4 transform")
    intensity = np.asarray(scan.intensity)
    if intensity.shape != (n,):
        raise ScanflowError(path, where, f"intensity has shape {intensity.shape}, expected ({n},)")
    lo, hi = (float(v) for v in scan.intensity_limits)
    if not (np.isfinite([lo, hi]).all() and lo < hi):
        raise ScanflowError(path, f"{where} intensity_limits", f"need finite minimum < maximum, got {lo} .. {hi}")
    if not np.isfinite(intensity).all():
        raise ScanflowError(path, where, "intensity holds NaN or infinite values")
    if n and (intensity.min() < lo or intensity.max() > hi):
        raise ScanflowError(path, where, f"intensity spans {intensity.min():g} .. {intensity.max():g}, outside its "
                            f"declared limits {lo:g} .. {hi:g}")  # fmt: skip
    if (scan.row is None) != (scan.column is None):
        raise ScanflowError(path, where, "row and column must both be given or both be None")
    for key in ("row", "column"):
        a = getattr(scan, key)
        if a is not None and (np.shape(a) != (n,) or (n and np.min(a) < 0)):
            raise ScanflowError(path, where, f"{key} must be ({n},) non-negative integers")
    if scan.rgb is not None and np.shape(scan.rgb) != (n, 3):
        raise ScanflowError(path, where, f"rgb has shape {np.shape(scan.rgb)}, expected ({n}, 3)")
    if scan.rgb_valid is not None and (scan.rgb is None or np.shape(scan.rgb_valid) != (n,)):
        raise ScanflowError(path, where, f"rgb_valid must be ({n},) and comes with rgb")
    return xyz, T, intensity


def _write_scan(imf, data3d, scan: E57Scan, seed: str, path, chunk: int, resolution: float | None) -> str:
    from pye57 import libe57

    xyz, T, intensity = _check_scan(scan, path)
    n = len(xyz)
    grid = scan.row is not None
    colour = scan.rgb is not None
    limits = tuple(float(v) for v in scan.intensity_limits)
    # the default limits stay out of the digest, so that files written before they existed keep their GUIDs
    extra = () if limits == (0.0, 1.0) else (limits,)
    digest = _digest(T, xyz, intensity, scan.row, scan.column, scan.rgb, scan.rgb_valid, scan.sensor,
                     scan.acquired_iso, scan.description, resolution, *extra)  # fmt: skip
    guid = _guid(seed, "data3D", scan.name, digest)

    node = libe57.StructureNode(imf)
    node.set("guid", libe57.StringNode(imf, guid))
    node.set("name", libe57.StringNode(imf, scan.name))
    node.set("description", libe57.StringNode(imf, scan.description))
    _set_sensor(imf, node, scan.sensor)
    if scan.acquired_iso:
        t = iso_utc_to_gps(scan.acquired_iso)
        for key in ("acquisitionStart", "acquisitionEnd"):  # one time per scan is what we know
            node.set(key, _date_time(imf, t))
    node.set("pose", _pose(imf, T))
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    bounds = libe57.StructureNode(imf)
    for k, axis in enumerate("xyz"):
        bounds.set(f"{axis}Minimum", libe57.FloatNode(imf, float(lo[k])))
        bounds.set(f"{axis}Maximum", libe57.FloatNode(imf, float(hi[k])))
    node.set("cartesianBounds", bounds)
    if grid:
        rows = (int(np.min(scan.row)), int(np.max(scan.row)))
        cols = (int(np.min(scan.column)), int(np.max(scan.column)))
        ib = libe57.StructureNode(imf)
        for key, value in (("rowMinimum", rows[0]), ("rowMaximum", rows[1]), ("columnMinimum", cols[0]),
                           ("columnMaximum", cols[1]), ("returnMinimum", 0), ("returnMaximum", 0)):  # fmt: skip
            ib.set(key, libe57.IntegerNode(imf, value))
        node.set("indexBounds", ib)
    il = libe57.StructureNode(imf)
    il.set("intensityMinimum", libe57.FloatNode(imf, limits[0]))
    il.set("intensityMaximum", libe57.FloatNode(imf, limits[1]))
    node.set("intensityLimits", il)
    if colour:
        cl = libe57.StructureNode(imf)
        for ch in ("Red", "Green", "Blue"):
            cl.set(f"color{ch}Minimum", libe57.IntegerNode(imf, 0))
            cl.set(f"color{ch}Maximum", libe57.IntegerNode(imf, 255))
        node.set("colorLimits", cl)

    # point record prototype; numpy buffer types libE57 accepts (int64 must be 'q': pye57 reads numpy's 'l'
    # int64 as 32-bit and silently garbles the values)
    proto = libe57.StructureNode(imf)
    fields: list[tuple[str, str]] = []
    for k, axis in enumerate("XYZ"):
        if resolution is None:
            proto.set(f"cartesian{axis}", libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE, float(lo[k]), float(hi[k])))
        else:
            raw_lo, raw_hi = int(np.floor(lo[k] / resolution)), int(np.ceil(hi[k] / resolution))
            proto.set(f"cartesian{axis}", libe57.ScaledIntegerNode(imf, raw_lo, raw_lo, raw_hi, float(resolution), 0.0))
        fields.append((f"cartesian{axis}", "d"))
    proto.set("intensity", libe57.FloatNode(imf, limits[0], libe57.E57_SINGLE, limits[0], limits[1]))
    fields.append(("intensity", "f"))
    if colour:
        for ch in ("Red", "Green", "Blue"):
            proto.set(f"color{ch}", libe57.IntegerNode(imf, 0, 0, 255))
            fields.append((f"color{ch}", "B"))
        proto.set("isColorInvalid", libe57.IntegerNode(imf, 0, 0, 1))
        fields.append(("isColorInvalid", "b"))
    if grid:
        proto.set("rowIndex", libe57.IntegerNode(imf, rows[0], rows[0], rows[1]))
        proto.set("columnIndex", libe57.IntegerNode(imf, cols[0], cols[0], cols[1]))
        fields += [("rowIndex", "q"), ("columnIndex", "q")]
    points = libe57.CompressedVectorNode(imf, proto, libe57.VectorNode(imf, True))
    node.set("points", points)
    data3d.append(node)

    size = min(chunk, n)
    buffers = {name: np.empty(size, dtype) for name, dtype in fields}
    sdb = libe57.VectorSourceDestBuffer()
    for name, buf in buffers.items():
        sdb.append(libe57.SourceDestBuffer(imf, name, buf, size, True, True))
    source = {"cartesianX": xyz[:, 0], "cartesianY": xyz[:, 1], "cartesianZ": xyz[:, 2], "intensity": intensity}
    if colour:
        rgb = np.asarray(scan.rgb)
        source.update(colorRed=rgb[:, 0], colorGreen=rgb[:, 1], colorBlue=rgb[:, 2])
    if grid:
        source.update(rowIndex=scan.row, columnIndex=scan.column)
    writer = points.writer(sdb)
    try:
        for start in range(0, n, size):
            m = min(size, n - start)
            for name, buf in buffers.items():
                if name == "isColorInvalid":
                    valid = scan.rgb_valid
                    buf[:m] = 0 if valid is None else ~np.asarray(valid[start:start + m], dtype=bool)
                else:
                    buf[:m] = source[name][start:start + m]
            writer.write(m)
    finally:
        writer.close()
    return guid


def _write_image(imf, images2d, image: E57Image, scan_guid: str, seed: str, path) -> str:
    from pye57 import libe57

    where = f"image {image.name}"
    jpeg = bytes(image.jpeg)
    if not jpeg.startswith(b"\xff\xd8"):
        raise ScanflowError(path, where, "the image bytes are not a JPEG (no FFD8 start marker)")
    width, height = int(image.width), int(image.height)
    fx, fy, cx, cy = (float(v) for v in (image.fx, image.fy, image.cx, image.cy))
    if width <= 0 or height <= 0 or not (fx > 0 and fy > 0 and np.isfinite([fx, fy, cx, cy]).all()):
        raise ScanflowError(path, where, f"bad intrinsics: {width}x{height}, fx={fx}, fy={fy}, cx={cx}, cy={cy}")
    T_cv = np.asarray(image.pose, dtype=float)
    if T_cv.shape != (4, 4) or not se3.is_rigid(T_cv):
        raise ScanflowError(path, where, "the camera pose is not a rigid 4x4 transform")
    T_e57 = T_cv @ se3.make(R_E57_OPENCV.T, np.zeros(3))  # p_site = T_cv p_cv, p_cv = R^T p_e57
    pitch = image.pixel_width_m or image.sensor.get("pixel_width_m") or DEFAULT_PIXEL_PITCH_M
    focal = fx * pitch
    pin = {"imageWidth": width, "imageHeight": height, "focalLength": focal, "pixelWidth": float(pitch),
           "pixelHeight": focal / fy, "principalPointX": cx + PIXEL_ORIGIN_SHIFT,
           "principalPointY": cy + PIXEL_ORIGIN_SHIFT}  # fmt: skip
    guid = _guid(seed, "images2D", image.name, _digest(T_e57, pin, image.sensor, scan_guid, jpeg))

    node = libe57.StructureNode(imf)
    images2d.append(node)
    node.set("guid", libe57.StringNode(imf, guid))
    node.set("name", libe57.StringNode(imf, image.name))
    node.set("associatedData3DGuid", libe57.StringNode(imf, scan_guid))
    _set_sensor(imf, node, image.sensor)
    node.set("pose", _pose(imf, T_e57))
    rep = libe57.StructureNode(imf)
    node.set("pinholeRepresentation", rep)
    blob = libe57.BlobNode(imf, len(jpeg))
    rep.set("jpegImage", blob)
    blob.write(np.frombuffer(jpeg, dtype=np.uint8), 0, len(jpeg))
    for key, value in pin.items():
        rep.set(key, libe57.IntegerNode(imf, value) if isinstance(value, int) else libe57.FloatNode(imf, value))
    return guid


def _set_sensor(imf, node, sensor: dict) -> None:
    from pye57 import libe57

    for key, e57_key in (("make", "sensorVendor"), ("model", "sensorModel"), ("serial", "sensorSerialNumber")):
        if sensor.get(key):
            node.set(e57_key, libe57.StringNode(imf, str(sensor[key])))


def _date_time(imf, gps_seconds: float):
    from pye57 import libe57

    dt = libe57.StructureNode(imf)
    dt.set("dateTimeValue", libe57.FloatNode(imf, float(gps_seconds)))
    dt.set("isAtomicClockReferenced", libe57.IntegerNode(imf, 0))
    return dt


def _pose(imf, T: np.ndarray):
    from pye57 import libe57

    q = se3.to_quaternion_wxyz(T)
    pose = libe57.StructureNode(imf)
    rotation = libe57.StructureNode(imf)
    for key, value in zip("wxyz", q):
        rotation.set(key, libe57.FloatNode(imf, float(value)))
    translation = libe57.StructureNode(imf)
    for key, value in zip("xyz", T[:3, 3]):
        translation.set(key, libe57.FloatNode(imf, float(value)))
    pose.set("rotation", rotation)
    pose.set("translation", translation)
    return pose


# -- reading --------------------------------------------------------------------------------------------


def _pose_matrix(node) -> np.ndarray:
    if not node.isDefined("pose"):
        return np.eye(4)
    p = node["pose"]
    q = [p["rotation"][k].value() for k in "wxyz"] if p.isDefined("rotation") else [1.0, 0.0, 0.0, 0.0]
    t = [p["translation"][k].value() for k in "xyz"] if p.isDefined("translation") else [0.0, 0.0, 0.0]
    q = np.asarray(q, dtype=float)
    return se3.from_quaternion_wxyz(q / np.linalg.norm(q), t)


def read_e57_images(path) -> list[dict]:
    """The pinhole images of an E57 file: name, guid, scan_guid, scan_name, pose (4x4 T_site_camera in the
    OpenCV camera frame), width, height, fx, fy, cx, cy (OpenCV pixels), sensor and the JPEG bytes."""
    from pye57 import libe57

    imf = libe57.ImageFile(str(path), "r")
    try:
        root = imf.root()
        names = {}
        if root.isDefined("data3D"):
            data3d = root["data3D"]
            for i in range(data3d.childCount()):
                s = data3d[i]
                names[s["guid"].value()] = s["name"].value() if s.isDefined("name") else None
        out = []
        images = root["images2D"] if root.isDefined("images2D") else None
        for i in range(images.childCount() if images is not None else 0):
            node = images[i]
            if not node.isDefined("pinholeRepresentation"):
                continue
            rep = node["pinholeRepresentation"]
            blob_key = "jpegImage" if rep.isDefined("jpegImage") else "pngImage"
            focal, pw, ph = (rep[k].value() for k in ("focalLength", "pixelWidth", "pixelHeight"))
            scan_guid = node["associatedData3DGuid"].value() if node.isDefined("associatedData3DGuid") else None
            out.append({
                "name": node["name"].value() if node.isDefined("name") else None,
                "guid": node["guid"].value(),
                "scan_guid": scan_guid,
                "scan_name": names.get(scan_guid),
                "pose": _pose_matrix(node) @ se3.make(R_E57_OPENCV, np.zeros(3)),
                "width": int(rep["imageWidth"].value()),
                "height": int(rep["imageHeight"].value()),
                "fx": focal / pw,
                "fy": focal / ph,
                "cx": rep["principalPointX"].value() - PIXEL_ORIGIN_SHIFT,
                "cy": rep["principalPointY"].value() - PIXEL_ORIGIN_SHIFT,
                "sensor": {k: node[e].value() for k, e in (("make", "sensorVendor"), ("model", "sensorModel"),
                                                            ("serial", "sensorSerialNumber")) if node.isDefined(e)},
                "jpeg": bytes(rep[blob_key].read_buffer()),
            })  # fmt: skip
        return out
    finally:
        imf.close()


def read_e57_points(path, index: int) -> dict:
    """Every point field of scan ``index`` as numpy arrays (cartesianX/Y/Z, intensity, colour, isColorInvalid,
    rowIndex/columnIndex where present), in the scan's own frame; for tests and checks."""
    from pye57 import libe57

    dtypes = {"cartesianX": "d", "cartesianY": "d", "cartesianZ": "d", "intensity": "f", "colorRed": "B",
              "colorGreen": "B", "colorBlue": "B", "isColorInvalid": "b", "rowIndex": "q", "columnIndex": "q"}
    imf = libe57.ImageFile(str(path), "r")
    try:
        points = imf.root()["data3D"][int(index)]["points"]
        proto = libe57.StructureNode(points.prototype())
        n = int(points.childCount())
        data, sdb = {}, libe57.VectorSourceDestBuffer()
        for i in range(proto.childCount()):
            name = proto.get(i).elementName()
            if name in dtypes:
                data[name] = np.empty(n, dtypes[name])
                sdb.append(libe57.SourceDestBuffer(imf, name, data[name], n, True, True))
        reader = points.reader(sdb)
        try:
            got = reader.read()
        finally:
            reader.close()
        if got != n:
            raise ScanflowError(path, f"data3D/{index}", f"{got} of {n} points read")
        return data
    finally:
        imf.close()
