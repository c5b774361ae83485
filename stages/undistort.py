"""undistort: the photos of one scan position resampled to a pinhole camera (no distortion), with OpenCV.

The intrinsics (the ``intrinsics`` stage's JSON: width, height, fx, fy, cx, cy, dist in OpenCV pixels)
are checked field by field before OpenCV sees them. The new camera comes from
``cv2.getOptimalNewCameraMatrix`` (``alpha`` 0: every output pixel is a valid one; 1: every input pixel
is kept) at the photos' own size; one map serves every photo; each is resampled with Lanczos and
written as JPEG quality 95. The summary gives the pinhole camera and, per photo, its head angle.
"""

import argparse
import logging
import math
from numbers import Real
from pathlib import Path

import cv2
import numpy as np

from drivers import photo
from scanflow.camera import MODELS, Camera
from scanflow.errors import ScanflowError
from scanflow.files import atomic_dir, read_json, write_json
from scanflow.stage import main

JPEG_QUALITY = 95
INTERPOLATION = cv2.INTER_LANCZOS4


def undistort_photos(
    photos: list[str],
    names: list[str],
    head_angles: list[float],
    intrinsics: str,
    position_id: str,
    out_dir: str,
    out_summary: str,
    alpha: float = 0.0,
) -> None:
    """``photos`` are the files, ``names`` their names relative to raw_dir (recorded instead of paths);
    ``head_angles`` the head angle of each photo (radians, from the import_photos summary)."""
    log = logging.getLogger("scanflow.undistort")
    photos, names = [str(p) for p in photos], [str(n) for n in names]
    if not photos:
        raise ScanflowError(None, "photos", f"{position_id}: no photos to undistort")
    if not (len(names) == len(photos) == len(head_angles)):
        raise ScanflowError(
            None,
            "names/head_angles",
            f"{position_id}: {len(photos)} photos, {len(names)} names, {len(head_angles)} head angles",
        )
    angles = []
    for name, a in zip(names, head_angles):
        if not _is_number(a) or not math.isfinite(float(a)):
            raise ScanflowError(None, f"head_angles[{name}]", f"expected a finite angle in radians, found {a!r}")
        angles.append(float(a))
    if not _is_number(alpha) or not 0.0 <= float(alpha) <= 1.0:
        raise ScanflowError(
            None, "alpha", f"expected a number from 0 (only valid pixels) to 1 (all pixels), found {alpha!r}"
        )
    alpha = float(alpha)
    stems = [Path(p).stem for p in photos]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise ScanflowError(
            None, "photos", f"{position_id}: photos share a file stem, their outputs would collide: {dupes}"
        )

    camera = read_camera(intrinsics)
    size = (camera.width, camera.height)
    K, dist = camera.K, np.asarray(camera.dist)
    new_K, roi = cv2.getOptimalNewCameraMatrix(K, dist, size, alpha, size, centerPrincipalPoint=False)
    pinhole = _pinhole(new_K, size, intrinsics)
    # Float maps: the fixed-point CV_16SC2 maps round the source position to 1/32 px.
    map_x, map_y = cv2.initUndistortRectifyMap(K, dist, None, new_K, size, cv2.CV_32FC1)
    # The kernel reads replicated edge pixels (a constant border would darken the valid pixels along
    # the edge); what maps outside the photo (alpha > 0) is set to black afterwards.
    outside = (map_x < -0.5) | (map_x > size[0] - 0.5) | (map_y < -0.5) | (map_y > size[1] - 0.5)

    entries = []
    with atomic_dir(out_dir) as tmp_dir:
        for path, name, stem, angle in zip(photos, names, stems, angles):
            image = photo.read(path, require_exif=False)["image"]
            height, width = image.shape[:2]
            if (width, height) != size:
                raise ScanflowError(
                    intrinsics, "width/height",
                    f"the intrinsics are for {size[0]} x {size[1]} px, but photo {path} is {width} x {height} px",
                )  # fmt: skip
            out = cv2.remap(image, map_x, map_y, INTERPOLATION, borderMode=cv2.BORDER_REPLICATE)
            out[outside] = 0
            ok, jpeg = cv2.imencode(
                ".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
            )
            if not ok:
                raise ScanflowError(path, None, "OpenCV could not encode the undistorted photo as JPEG")
            (tmp_dir / f"{stem}.jpg").write_bytes(jpeg.tobytes())
            entries.append({"file": f"{stem}.jpg", "source": name, "head_angle_rad": angle})
    x, y, w, h = (int(v) for v in roi)
    write_json(
        out_summary,
        {
            "id": position_id,
            "camera": pinhole,
            "valid_roi": {"x": x, "y": y, "width": w, "height": h},
            "photos": entries,
            "count": len(entries),
            "alpha": alpha,
            "black_px": int(outside.sum()),  # output pixels no photo pixel maps to
            "source_camera": camera.to_dict(),
        },
    )
    log.info(
        "%s: %d photos undistorted (alpha %g): pinhole fx %.2f fy %.2f cx %.2f cy %.2f, valid %dx%d px at (%d, %d)",
        position_id, len(entries), alpha, pinhole["fx"], pinhole["fy"], pinhole["cx"], pinhole["cy"], w, h, x, y,
    )  # fmt: skip


def read_camera(path: str) -> Camera:
    """The intrinsics JSON as a Camera, every field checked first (ScanflowError naming the file and field)."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise ScanflowError(
            path, None, f"expected a JSON object with the camera's intrinsics, found {type(data).__name__}"
        )
    if data.get("model", "FULL_OPENCV") not in MODELS:
        raise ScanflowError(path, "model", f"camera model {data['model']!r}: expected one of {', '.join(MODELS)}")
    for key in ("width", "height"):
        value = _field(data, key, path)
        if float(value) != int(value) or not 0 < int(value) <= photo.MAX_SIDE_PX:
            raise ScanflowError(
                path, key, f"expected a whole number of pixels from 1 to {photo.MAX_SIDE_PX}, found {value!r}"
            )
    width, height = int(data["width"]), int(data["height"])
    for key in ("fx", "fy"):
        if not _field(data, key, path) > 0:
            raise ScanflowError(path, key, f"the focal length must be positive, found {data[key]!r}")
    for key, side in (("cx", width), ("cy", height)):
        if not -0.5 <= _field(data, key, path) <= side - 0.5:
            raise ScanflowError(
                path, key, f"the principal point {data[key]!r} px is outside the image (0 to {side - 1} px)"
            )
    dist = data.get("dist")
    if not isinstance(dist, list) or len(dist) != 5:
        raise ScanflowError(path, "dist", f"expected OpenCV's 5 distortion terms [k1, k2, p1, p2, k3], found {dist!r}")
    for name, value in zip(("k1", "k2", "p1", "p2", "k3"), dist):
        if not _is_number(value) or not math.isfinite(float(value)):
            raise ScanflowError(path, f"dist.{name}", f"expected a finite number, found {value!r}")
    try:
        camera = Camera(width, height, data["fx"], data["fy"], data["cx"], data["cy"], *dist)
    except ValueError as e:  # e.g. a distortion that folds the image over itself (CameraParameterError.field)
        raise ScanflowError(path, getattr(e, "field", "dist"), str(e)) from None
    if "params" in data:  # the COLMAP params repeat fx..dist: they must agree (Camera.from_dict checks)
        try:
            Camera.from_dict(data)
        except (KeyError, TypeError, ValueError) as e:
            raise ScanflowError(path, "params", str(e)) from None
    return camera


def _field(data: dict, key: str, path: str) -> float:
    if key not in data:
        raise ScanflowError(path, key, "missing")
    value = data[key]
    if not _is_number(value) or not math.isfinite(float(value)):
        raise ScanflowError(path, key, f"expected a finite number, found {value!r}")
    return float(value)


def _is_number(value) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def _pinhole(new_K: np.ndarray, size: tuple[int, int], intrinsics: str) -> dict:
    fx, fy, cx, cy = (float(v) for v in (new_K[0, 0], new_K[1, 1], new_K[0, 2], new_K[1, 2]))
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise ScanflowError(
            intrinsics, "dist", f"OpenCV found no pinhole camera for these intrinsics (fx={fx}, fy={fy})"
        )
    return {
        "model": "PINHOLE",
        "width": size[0],
        "height": size[1],
        "fx": fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
        "params": [fx, fy, cx + 0.5, cy + 0.5],
        "pixel_convention": "params: COLMAP (top-left pixel centre at 0.5, 0.5); cx, cy: OpenCV (at 0, 0)",
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/undistort.py", description=__doc__.splitlines()[0])
    p.add_argument("photos", nargs="+", help="photos of one position (one camera, one size)")
    p.add_argument("--intrinsics", required=True, help="the intrinsics stage's JSON")
    p.add_argument(
        "--head-angles", nargs="+", type=float, required=True, help="head angle of each photo, radians, in order"
    )
    p.add_argument("--id", dest="position_id", required=True, help="scan or capture id")
    p.add_argument(
        "--alpha", type=float, default=0.0, help="0: only valid pixels (default), 1: keep every source pixel"
    )
    p.add_argument("--out-dir", required=True, help="folder for <photo stem>.jpg")
    p.add_argument("--out-summary", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    return dict(kwargs, names=[Path(p).name for p in kwargs["photos"]])


def _head_angles_from(photo_summary: str, names: list[str]) -> list[float]:
    """The head angle of each photo, from the import_photos summary (the angles are data, not config)."""
    by_file = {p["file"]: p["head_angle_rad"] for p in read_json(photo_summary)["photos"]}
    missing = [n for n in names if n not in by_file]
    if missing:
        raise ScanflowError(photo_summary, "photos", f"no entry for {missing}")
    return [float(by_file[n]) for n in names]


def _from_snakemake(smk) -> dict:
    names = list(smk.params.names)
    return dict(
        photos=list(smk.input.photos),
        names=names,
        head_angles=_head_angles_from(smk.input.photo_summary, names),
        intrinsics=str(smk.input.intrinsics),
        position_id=smk.params.position_id,
        alpha=float(getattr(smk.params, "alpha", 0.0)),
        out_dir=str(smk.output.photos),
        out_summary=str(smk.output.summary),
    )


if __name__ == "__main__":
    main(
        "undistort",
        undistort_photos,
        build_parser,
        _from_cli,
        _from_snakemake,
        ("out_dir", "out_summary"),
        globals().get("snakemake"),
    )
