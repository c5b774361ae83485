"""Readers of camera calibrations in the formats survey teams bring (docs/formats.md, "Camera calibrations").

Intrinsics become a camera dict in :meth:`scanflow.camera.Camera.to_dict` form (OpenCV pixel convention:
the top-left pixel's centre is (0, 0); OpenCV distortion k1 k2 p1 p2 k3) with a ``source`` entry:
- ``opencv-yaml``: OpenCV FileStorage, YAML or XML (what ``calibrateCamera``'s sample writes):
  ``camera_matrix`` (or ``cameraMatrix``, ``K``) 3x3, ``distortion_coefficients`` (``distCoeffs``,
  ``D``) with 4, 5 or 8 values, ``image_width``/``image_height``.
- ``ros-camera-info``: ROS ``camera_info`` YAML (camera_calibration_parsers): ``image_width``,
  ``image_height``, ``camera_matrix`` {rows, cols, data}, ``distortion_model`` plumb_bob or
  rational_polynomial, ``distortion_coefficients``. The unrectified camera (K, D), not ``projection_matrix``.
- ``colmap-cameras``: COLMAP ``cameras.txt`` holding one camera (a file of several is refused: keep the
  line of the camera that took the site's photos), models SIMPLE_PINHOLE, PINHOLE, OPENCV, FULL_OPENCV.
  COLMAP puts the top-left pixel's centre at (0.5, 0.5): cx, cy are shifted by -0.5 into OpenCV's.
- ``kitti-calib``: KITTI's ``calib/*.txt`` (``P2: 12 numbers`` ...): camera 2's rectified projection
  P2 = K [I | t]; the rectified image has no distortion.
An intrinsic distortion term the camera model cannot carry (k4..k6 of a rational model) must be 0: it is
refused by name, never dropped.

Extrinsics become ``T_scan_camera`` (X_scan = T X_camera, the colour stage's input) with the file's own
transform beside it:
- ``kitti-calib``: ``Tr_velo_to_cam`` (X_cam0 = Tr X_velo), ``R0_rect`` and P2's offset t: the velodyne
  is the scanner, camera 2 rectified the camera: T_cam2_velo = [I | t] R0_rect Tr_velo_to_cam.
- ``matrix-T_camera_scan`` / ``matrix-T_scan_camera``: a plain text 4x4 matrix (16 numbers, rows, any
  white space or commas, ``#`` comments); the driver's name says which way it maps, as no file does.
Rotations are re-orthonormalised (nearest rotation) when printed digits leave them off by less than
ORTHO_TOL; farther off is an error naming the file and the field.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from drivers.pjlab_calib import image_size, rigid_transform
from scanflow import se3
from scanflow.camera import Camera
from scanflow.errors import DriverError

COLMAP_MODELS = {  # model -> parameter names, in COLMAP's order
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}


# -- shared checks -----------------------------------------------------------------------------------------
def _text(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise DriverError(path, None, "file not found") from None
    except UnicodeDecodeError as e:
        raise DriverError(path, f"byte {e.start}", "not a text file (invalid UTF-8)") from None


def _finite(path: Path, where: str, values, count: int | tuple[int, ...]) -> np.ndarray:
    """``values`` as a float array of ``count`` (or one of the counts) finite numbers, else an error."""
    try:
        a = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        a = None
    counts = count if isinstance(count, tuple) else (count,)
    if a is None or a.size not in counts or not np.all(np.isfinite(a)):
        want = " or ".join(str(c) for c in counts)
        raise DriverError(path, where, f"expected {want} finite numbers, got {values!r}")
    return a


def _size(path: Path, where: str, value) -> int:
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0
                                       and value == int(value)):  # fmt: skip
        raise DriverError(path, where, f"expected a positive whole number of pixels, got {value!r}")
    return int(value)


def _camera(path: Path, where: str, K: np.ndarray, dist: np.ndarray, size: tuple, photo, source: dict) -> dict:
    """The checked camera dict: K upper-triangular pinhole, distortion k1 k2 p1 p2 [k3 [k4 k5 k6 0 ...]]."""
    K = K.reshape(3, 3)
    if K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise DriverError(path, where, f"expected K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DriverError(path, where, f"focal lengths must be positive, got fx {K[0, 0]} fy {K[1, 1]}")
    if dist.size > 5 and np.any(dist[5:] != 0):
        raise DriverError(path, f"{where} distortion", f"terms beyond k1 k2 p1 p2 k3 must be 0 (the camera model "
                          f"has no k4..k6), got {dist[5:].tolist()}")  # fmt: skip
    d = np.concatenate([dist[:5], np.zeros(max(0, 5 - dist.size))])
    if photo is not None:
        width, height = image_size(photo)
        source = dict(source, size_from=Path(photo).name, file_size=list(size) if size else None)
    elif size:
        width, height = size
        source = dict(source, size_from="file")
    else:
        raise DriverError(path, where, "the file gives no image size: give a photo of the camera to take it from")
    try:
        cam = Camera(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d)
    except ValueError as e:  # CameraParameterError names the parameter
        raise DriverError(path, f"{where} ({getattr(e, 'field', '')})", f"not a usable camera: {e}") from None
    out = cam.to_dict()
    out["source"] = dict(source, file=path.name)
    return out


# -- OpenCV FileStorage ------------------------------------------------------------------------------------
def _file_storage(path: Path):
    import cv2

    text = _text(path)  # checked as text first: FileStorage's parser gets no binary garbage
    if not text.lstrip().startswith(("%YAML", "<?xml", "<opencv_storage")):
        raise DriverError(path, "line 1", "not an OpenCV FileStorage file (no %YAML:1.0 or <?xml header)")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise DriverError(path, None, f"OpenCV cannot parse it: {str(e).strip().splitlines()[-1]}") from None
    if not fs.isOpened():
        raise DriverError(path, None, "OpenCV cannot open it as FileStorage")
    return fs


def _fs_matrix(path: Path, fs, names: tuple[str, ...], counts) -> tuple[str, np.ndarray]:
    for name in names:
        node = fs.getNode(name)
        if node.empty() or node.isNone():
            continue
        if not node.isMap():
            raise DriverError(path, name, "expected an !!opencv-matrix (rows, cols, dt, data)")
        m = node.mat()
        if m is None:
            raise DriverError(path, name, "not a readable matrix")
        return name, _finite(path, name, m, counts)
    raise DriverError(path, names[0], f"missing (looked for {', '.join(names)})")


def read_opencv_intrinsics(path: str | Path, photo: str | Path | None = None) -> dict:
    """OpenCV FileStorage YAML or XML with a camera matrix and distortion coefficients."""
    path = Path(path)
    fs = _file_storage(path)
    try:
        k_name, K = _fs_matrix(path, fs, ("camera_matrix", "cameraMatrix", "K"), 9)
        d_name, dist = _fs_matrix(path, fs, ("distortion_coefficients", "distCoeffs", "D", "dist_coeffs"), (4, 5, 8))
        size = []
        for name in ("image_width", "image_height"):
            node = fs.getNode(name)
            size.append(None if node.empty() or node.isNone() else _size(path, name, node.real()))
    finally:
        fs.release()
    return _camera(path, k_name, K, dist, tuple(size) if None not in size else None, photo,
                   {"format": "opencv FileStorage", "matrices": [k_name, d_name]})  # fmt: skip


# -- ROS camera_info ---------------------------------------------------------------------------------------
def _yaml(path: Path) -> dict:
    import yaml

    try:
        data = yaml.safe_load(_text(path))
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise DriverError(path, f"line {mark.line + 1}" if mark else None, f"invalid YAML: {getattr(e, 'problem', e)}") from None
    if not isinstance(data, dict):
        raise DriverError(path, None, "expected a YAML mapping")
    return data


def read_ros_camera_info(path: str | Path, photo: str | Path | None = None) -> dict:
    """ROS camera_info YAML: K and D of the unrectified camera."""
    path = Path(path)
    data = _yaml(path)
    size = tuple(_size(path, k, data.get(k)) for k in ("image_width", "image_height"))
    node = data.get("camera_matrix")
    if not isinstance(node, dict) or node.get("rows") != 3 or node.get("cols") != 3:
        raise DriverError(path, "camera_matrix", "expected {rows: 3, cols: 3, data: [9 numbers]}")
    K = _finite(path, "camera_matrix.data", node.get("data"), 9)
    model = data.get("distortion_model", "plumb_bob")
    counts = {"plumb_bob": 5, "rational_polynomial": 8}
    if model not in counts:
        raise DriverError(path, "distortion_model", f"expected plumb_bob or rational_polynomial, got {model!r}")
    dnode = data.get("distortion_coefficients")
    dist = _finite(path, "distortion_coefficients.data", dnode.get("data") if isinstance(dnode, dict) else None,
                   counts[model])  # fmt: skip
    return _camera(path, "camera_matrix", K, dist, size, photo,
                   {"format": "ros camera_info", "camera_name": data.get("camera_name"), "distortion_model": model})


# -- COLMAP cameras.txt ------------------------------------------------------------------------------------
def read_colmap_intrinsics(path: str | Path, photo: str | Path | None = None) -> dict:
    """The camera of a COLMAP cameras.txt (CAMERA_ID MODEL WIDTH HEIGHT PARAMS...)."""
    path = Path(path)
    lines = [(n, ln.split()) for n, ln in enumerate(_text(path).splitlines(), 1)
             if ln.strip() and not ln.lstrip().startswith("#")]  # fmt: skip
    if not lines:
        raise DriverError(path, None, "no camera line (CAMERA_ID MODEL WIDTH HEIGHT PARAMS[])")
    if len(lines) > 1:
        raise DriverError(path, f"line {lines[1][0]}", f"{len(lines)} cameras: keep the line of the camera that took "
                          "the site's photos")  # fmt: skip
    n, fields = lines[0]
    where = f"line {n}"
    if len(fields) < 4:
        raise DriverError(path, where, "expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
    model = fields[1]
    if model not in COLMAP_MODELS:
        raise DriverError(path, f"{where} MODEL", f"expected one of {', '.join(COLMAP_MODELS)}, got {model!r}")
    try:
        size = tuple(_size(path, f"{where} {k}", float(v)) for k, v in zip(("WIDTH", "HEIGHT"), fields[2:4]))
    except ValueError:
        raise DriverError(path, f"{where} WIDTH HEIGHT", f"expected whole numbers, got {fields[2:4]}") from None
    names = COLMAP_MODELS[model]
    try:
        values = [float(v) for v in fields[4:]]
    except ValueError:
        raise DriverError(path, f"{where} PARAMS", f"expected numbers, got {fields[4:]}") from None
    p = dict(zip(names, _finite(path, f"{where} PARAMS ({model}: {' '.join(names)})", values, len(names))))
    fx, fy = (p["f"], p["f"]) if model == "SIMPLE_PINHOLE" else (p["fx"], p["fy"])
    K = np.array([[fx, 0, p["cx"] - 0.5], [0, fy, p["cy"] - 0.5], [0, 0, 1]])  # COLMAP pixel centres at +0.5
    dist = np.array([p.get(k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")])
    return _camera(path, f"{where} PARAMS", K, dist, size, photo,
                   {"format": "colmap cameras.txt", "model": model, "camera_id": fields[0]})


# -- KITTI calib -------------------------------------------------------------------------------------------
def _kitti(path: Path) -> dict[str, tuple[int, np.ndarray]]:
    out = {}
    for n, line in enumerate(_text(path).splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise DriverError(path, f"line {n}", f"expected 'NAME: numbers', got {line[:60]!r}")
        try:
            out[key.strip()] = (n, np.array([float(v) for v in rest.split()]))
        except ValueError:
            raise DriverError(path, f"line {n} ({key.strip()})", "expected numbers") from None
    return out


def _kitti_matrix(path: Path, table: dict, key: str, shape: tuple[int, int]) -> np.ndarray:
    if key not in table:
        raise DriverError(path, key, f"missing (the file has {', '.join(table) or 'nothing'})")
    n, values = table[key]
    return _finite(path, f"line {n} ({key})", values, shape[0] * shape[1]).reshape(shape)


def read_kitti_intrinsics(path: str | Path, photo: str | Path | None = None) -> dict:
    """Camera 2 of a KITTI calib file: K from the rectified projection P2, no distortion."""
    path = Path(path)
    P2 = _kitti_matrix(path, _kitti(path), "P2", (3, 4))
    return _camera(path, "P2", P2[:, :3], np.zeros(5), None, photo, {"format": "kitti calib", "camera": "P2 (rectified)"})


def read_kitti_extrinsic(path: str | Path) -> dict:
    """T_scan_camera of KITTI's velodyne and rectified camera 2: inv([I | t] R0_rect Tr_velo_to_cam)."""
    path = Path(path)
    table = _kitti(path)
    P2 = _kitti_matrix(path, table, "P2", (3, 4))
    R0 = np.eye(4)
    R0[:3, :3] = _kitti_matrix(path, table, "R0_rect", (3, 3))
    Tr = np.vstack([_kitti_matrix(path, table, "Tr_velo_to_cam", (3, 4)), [0, 0, 0, 1]])
    R0 = rigid_transform(path, "R0_rect", R0)
    Tr = rigid_transform(path, "Tr_velo_to_cam", Tr)
    offset = se3.make(np.eye(3), np.linalg.solve(P2[:, :3], P2[:, 3]))  # P2 = K [I | t]: camera 2 from camera 0
    T_cam_velo = offset @ R0 @ Tr
    return {"T_camera_scan": se3.to_rows(T_cam_velo), "T_scan_camera": se3.to_rows(se3.inverse(T_cam_velo))}


# -- a plain 4x4 matrix ------------------------------------------------------------------------------------
def read_matrix(path: str | Path, maps: str) -> dict:
    """A 4x4 text matrix; ``maps`` is ``T_camera_scan`` or ``T_scan_camera`` (the driver's name says it)."""
    path = Path(path)
    if maps not in ("T_camera_scan", "T_scan_camera"):
        raise ValueError(maps)
    body = "\n".join(line.split("#", 1)[0] for line in _text(path).splitlines())
    values = []
    for token in (t for t in re.split(r"[\s,;\[\]]+", body) if t):
        try:
            values.append(float(token))
        except ValueError:
            raise DriverError(path, None, f"expected 16 numbers, found {token[:40]!r}") from None
    T = rigid_transform(path, maps, _finite(path, "matrix", values, 16).reshape(4, 4))
    T_scan_camera = T if maps == "T_scan_camera" else se3.inverse(T)
    return {maps: se3.to_rows(T), "T_scan_camera": se3.to_rows(T_scan_camera)}
