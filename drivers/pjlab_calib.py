"""Readers of PJLab OpenCalib (SensorsCalibration) calibration JSON: a camera's intrinsics and a
lidar-to-camera extrinsic, as in ``lidar2camera/manual_calib/data``.

Intrinsics ``{"<name>-intrinsic": {"param": {"img_dist_w", "img_dist_h", "cam_K": {"data": 3x3},
"cam_dist": {"data": [[k1, k2, p1, p2]]}}}}`` (OpenCV pixel convention) become a camera dict in
:meth:`scanflow.camera.Camera.to_dict` form (k3 = 0). The image size is taken from the photo when one
is given: the sample's JSON says 1920 x 1080 while its PNG is 1920 x 1200 (SOURCE.txt), and the photo
is what gets projected into; the dict's ``source`` says which size was used and what the JSON said.

Extrinsic ``{"<lidar>-to-<camera>-extrinsic": {"param": {"sensor_calib": {"data": 4x4}}}}`` is
``T_camera_lidar`` (X_cam = T X_lidar). With the lidar as the "scanner", the colour stage wants
``T_scan_camera = inv(T_camera_lidar)``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from scanflow import se3
from scanflow.camera import Camera
from scanflow.errors import DriverError
from scanflow.files import read_json

ORTHO_TOL = 1e-3  # the sample prints 6 digits: R R^T = I to about 1e-5; re-orthonormalised within this


def _read_json(path: Path):
    """read_json, with a file that is not UTF-8 text refused by name (read_json lets UnicodeDecodeError out)."""
    try:
        Path(path).read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise DriverError(path, None, "file not found") from None
    except UnicodeDecodeError as e:
        raise DriverError(path, f"byte {e.start}", "not a JSON text file (invalid UTF-8)") from None
    try:
        return read_json(path)
    except RecursionError:  # json's decoder recurses once per nesting level
        raise DriverError(path, None, "invalid JSON: nested too deeply") from None


def _block(path: Path, suffix: str) -> tuple[str, dict]:
    data = _read_json(path)
    if not isinstance(data, dict):
        raise DriverError(path, None, "expected a JSON object")
    keys = [k for k in data if k.endswith(suffix) and isinstance(data[k], dict)]
    if len(keys) != 1:
        raise DriverError(path, None, f"expected one '*{suffix}' entry, found {sorted(data)}")
    key = keys[0]
    param = data[key].get("param")
    if not isinstance(param, dict):
        raise DriverError(path, f"{key}.param", "missing or not an object")
    return key, param


def _matrix(path: Path, where: str, node, rows: int, cols: int) -> np.ndarray:
    data = node.get("data") if isinstance(node, dict) else None
    try:
        m = np.asarray(data, dtype=float)
    except (TypeError, ValueError):
        m = None
    if m is None or m.shape != (rows, cols) or not np.all(np.isfinite(m)):
        raise DriverError(path, f"{where}.data", f"expected a {rows} x {cols} matrix of finite numbers, got {data!r}")
    return m


def image_size(photo: str | Path) -> tuple[int, int]:
    """(width, height) of an image, from its header."""
    from PIL import Image

    try:
        with Image.open(photo) as im:
            return int(im.width), int(im.height)
    except FileNotFoundError:
        raise DriverError(photo, None, "photo not found") from None
    except Exception as e:  # Pillow raises several types for files that are not images
        raise DriverError(photo, None, f"cannot read the image: {e}") from None


def read_intrinsics(path: str | Path, photo: str | Path | None = None) -> dict:
    """The camera of an OpenCalib intrinsic JSON, as Camera.to_dict() plus ``source``.

    ``photo``: the image the camera took; its size replaces the JSON's ``img_dist_w/h``.
    """
    path = Path(path)
    key, param = _block(path, "-intrinsic")
    K = _matrix(path, f"{key}.param.cam_K", param.get("cam_K"), 3, 3)
    if K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise DriverError(
            path, f"{key}.param.cam_K.data", f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}"
        )
    for name, value in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if value <= 0:
            raise DriverError(path, f"{key}.param.cam_K.data", f"focal length {name} must be positive, got {value}")
    dist_node = param.get("cam_dist")
    d = np.asarray(dist_node.get("data") if isinstance(dist_node, dict) else None, dtype=object)
    try:
        dist = np.asarray(d.tolist(), dtype=float).ravel()
    except (TypeError, ValueError):
        dist = np.zeros(0)
    if dist.size not in (4, 5) or not np.all(np.isfinite(dist)):
        raise DriverError(path, f"{key}.param.cam_dist.data", f"expected k1 k2 p1 p2 [k3], got {d.tolist()!r}")
    dist = np.concatenate([dist, np.zeros(5 - dist.size)])
    json_size = []
    for name in ("img_dist_w", "img_dist_h"):
        value = param.get(name)
        if value is not None and (isinstance(value, bool) or not (
                isinstance(value, (int, float)) and math.isfinite(value) and value > 0 and value == int(value))):
            raise DriverError(path, f"{key}.param.{name}", f"expected a positive whole number of pixels, got {value!r}")
        json_size.append(int(value) if value is not None else None)
    if photo is not None:
        width, height = image_size(photo)
        source = {"file": path.name, "size_from": Path(photo).name, "json_size": json_size}
    else:
        if None in json_size:
            raise DriverError(path, f"{key}.param", "no img_dist_w / img_dist_h: give the photo to take the size from")
        width, height = json_size
        source = {"file": path.name, "size_from": "json", "json_size": json_size}
    try:
        cam = Camera(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist)
    except ValueError as e:  # CameraParameterError names the parameter
        raise DriverError(path, f"{key} ({e.field})" if hasattr(e, "field") else key, f"not a usable camera: {e}") from None
    out = cam.to_dict()
    out["source"] = source
    return out


def read_extrinsic(path: str | Path) -> dict:
    """``{"T_camera_lidar": 4x4 rows, "T_scan_camera": 4x4 rows}`` of an OpenCalib lidar-to-camera JSON.

    The rotation is re-orthonormalised (nearest rotation, SVD) when the file's rounding leaves it
    off by less than ORTHO_TOL; farther off is an error.
    """
    path = Path(path)
    key, param = _block(path, "-extrinsic")
    where = f"{key}.param.sensor_calib"
    T = rigid_transform(path, f"{where}.data", _matrix(path, where, param.get("sensor_calib"), 4, 4))
    return {"T_camera_lidar": se3.to_rows(T), "T_scan_camera": se3.to_rows(se3.inverse(T))}


def rigid_transform(path: Path, where: str, T: np.ndarray) -> np.ndarray:
    """A calibration file's 4x4 as a rigid transform (every calibration driver's check): the last row
    0 0 0 1, the rotation re-orthonormalised (nearest rotation, SVD) when within ORTHO_TOL of one."""
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise DriverError(path, where, f"the last row must be 0 0 0 1, got {T[3].tolist()}")
    R = T[:3, :3]
    off = float(np.abs(R @ R.T - np.eye(3)).max())
    if off > ORTHO_TOL or np.linalg.det(R) <= 0:
        raise DriverError(path, where, f"not a rotation (|R R^T - I| = {off:.2g}, det {np.linalg.det(R):.3f})")
    U, _, Vt = np.linalg.svd(R)
    return se3.make(U @ Vt, T[:3, 3])
