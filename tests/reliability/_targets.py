"""Hostile-input targets shared by tests/reliability/test_hostile_drivers.py and bench/fuzz.py.

Each target is one reader of a raw format: a function that writes a VALID small sample of the format
(``make``), the call that reads a file (``read``) and a check of what it returned (``check``: a valid
object has finite numbers and consistent lengths). A damaged file must either give a valid object or
raise the project's own error (ScanflowError / DriverError) with the file's path in its message.

Reads run in a worker process (:class:`Worker`): a native crash (libE57, lazrs, libjpeg, OpenCV) kills the
worker, not the test run, and is reported as a failure with the input saved (``crash_dir()``). The worker
caps its address space so that an absurd declared count ends in MemoryError (a finding) rather than
swapping the machine, and a read that hangs is killed after ``TIMEOUT_S``.
"""

from __future__ import annotations

import json
import math
import os
import select
import shutil
import subprocess
import sys
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 30.0
MEMORY_LIMIT_BYTES = 6 << 30  # the worker's address space: an absurd count must fail, not swap


def crash_dir() -> Path:
    """Where inputs that crashed or escaped are saved: ``$SCANFLOW_CRASH_DIR`` or <tmp>/scanflow-crashes."""
    return Path(os.environ.get("SCANFLOW_CRASH_DIR") or Path(tempfile.gettempdir()) / "scanflow-crashes")


def save_input(target: str, data: bytes, suffix: str) -> Path:
    folder = crash_dir()
    folder.mkdir(parents=True, exist_ok=True)
    # One file per target, overwritten: hypothesis replays the shrunk (minimal) example last.
    path = folder / f"{target}-failure{suffix}"
    path.write_bytes(data)
    return path


# -- checks of what a reader returned ----------------------------------------------------------------


def _finite(name, a):
    a = np.asarray(a)
    if a.dtype.kind in "fc" and not np.isfinite(a).all():
        raise AssertionError(f"{name}: non-finite values returned")


def check_scan(scan):
    xyz = np.asarray(scan.xyz)
    assert xyz.ndim == 2 and xyz.shape[1] == 3 and xyz.shape[0] > 0, f"xyz shape {xyz.shape}"
    _finite("xyz", xyz)
    for name in ("reflectance", "row", "column", "rgb", "time"):
        v = getattr(scan, name)
        if v is not None:
            assert len(v) == len(xyz), f"{name}: {len(v)} values for {len(xyz)} points"
            _finite(name, v)
    if scan.pose is not None:
        pose = np.asarray(scan.pose)
        assert pose.shape == (4, 4)
        _finite("pose", pose)


def check_columns(values: dict):
    lengths = {k: len(v) for k, v in values.items() if isinstance(v, np.ndarray)}
    assert len(set(lengths.values())) == 1 and min(lengths.values()) > 0, f"column lengths {lengths}"
    for k, v in values.items():
        _finite(k, v)


def check_mapping_of_arrays(values: dict):
    assert values, "empty result"
    for k, v in values.items():
        if isinstance(v, tuple):
            assert all(math.isfinite(x) for x in v), f"{k}: {v}"
        else:
            _finite(k, v)


def check_head_angles(values: dict):
    assert values
    for scan_id, rows in values.items():
        for photo, angle, t in rows:
            assert photo and math.isfinite(angle) and math.isfinite(t)


def check_pose(T):
    T = np.asarray(T)
    assert T.shape == (4, 4)
    _finite("pose", T)


def check_frames(frames):
    assert frames
    for T, code in frames:
        check_pose(T)


def check_photo(d):
    image = d["image"] if isinstance(d, dict) else d
    if isinstance(d, dict):
        assert 0 < d["width"] <= 20000 and 0 < d["height"] <= 20000
        if d.get("focal_mm") is not None:
            assert math.isfinite(d["focal_mm"]) and d["focal_mm"] > 0
    if image is not None:
        assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3


def check_exif(d):
    assert 0 < d["width"] <= 20000 and 0 < d["height"] <= 20000


def check_graph(g):
    assert len(g.ids) == len(g.poses) > 0
    _finite("poses", g.poses)
    _finite("measurements", g.measurements)
    _finite("information", g.information)
    assert len(g.edges) == len(g.measurements) == len(g.information)


def check_camera_dict(d):
    from scanflow.camera import Camera

    Camera.from_dict(d)  # a usable camera: validated parameters


def check_extrinsic(d):
    check_pose(d["T_camera_lidar"])
    check_pose(d["T_scan_camera"])


def check_table(t):
    # load_table returns the numbers as written, nan and inf included: its callers refuse them with the
    # field named (Scan.validated: "point i", read_frames: "not a rigid transform"), see the 3dtk targets.
    assert t.ndim == 2 and t.shape[1] == 3 and t.dtype == np.float64


# -- valid samples -----------------------------------------------------------------------------------

_RNG = np.random.default_rng(8)
_N = 24
_XYZ = np.round(_RNG.uniform(-5, 5, (_N, 3)), 4)
_REFL = np.round(_RNG.uniform(0, 1, _N), 4)


def _text_points(path: Path, xyz, refl=None, header: str = ""):
    cols = [xyz] if refl is None else [xyz, refl[:, None]]
    body = "\n".join(" ".join(f"{v:.4f}" for v in row) for row in np.hstack(cols))
    path.write_text(header + body + "\n")
    return path


def make_uos(d):
    return _text_points(d / "scan000.3d", _XYZ * 100)


def make_uosr(d):
    return _text_points(d / "scan000.3d", _XYZ * 100, _REFL)


def make_uos_grid(d):
    return _text_points(d / "scan000.3d", _XYZ * 100, header="6 x 4\n")


def make_xyz(d):
    return _text_points(d / "scan000.xyz", _XYZ)


def make_xyzr(d):
    return _text_points(d / "scan000.xyz", _XYZ, _REFL)


def make_pose(d):
    from drivers import threedtk
    from scanflow import se3

    path = d / "scan000.pose"
    threedtk.write_pose(path, se3.from_axis_angle([0.1, 0.3, 1.0], 0.7, t=[1.5, -2.0, 0.25]))
    return path


def make_frames(d):
    from drivers import threedtk
    from scanflow import se3

    path = d / "scan000.frames"
    frames = [(se3.from_axis_angle([0, 0, 1.0], 0.1 * k, t=[0.1 * k, 0.0, 0.0]), 1 + k % 2) for k in range(4)]
    threedtk.write_frames(path, frames)
    return path


def make_e57(d):
    import pye57

    from scanflow import se3

    path = d / "site.e57"
    rows, cols = 4, 5
    n = rows * cols
    k = np.arange(n)
    data = {
        "cartesianX": _XYZ[:n, 0], "cartesianY": _XYZ[:n, 1], "cartesianZ": _XYZ[:n, 2],
        "intensity": _REFL[:n].astype(np.float32),
        "colorRed": (k * 7 % 256).astype(np.uint8), "colorGreen": (k * 11 % 256).astype(np.uint8),
        "colorBlue": (k * 13 % 256).astype(np.uint8),
        "rowIndex": (k % rows).astype(np.uint16), "columnIndex": (k // rows).astype(np.uint16),
        "cartesianInvalidState": np.where(k % 7 == 3, 2, 0).astype(np.int8),
    }  # fmt: skip
    pose = se3.from_axis_angle([0.2, -0.5, 1.0], 0.4, t=[10.0, -3.5, 1.25])
    header = SimpleNamespace(
        name="station 0", rotation=se3.to_quaternion_wxyz(pose), translation=pose[:3, 3],
        xMinimum=-5, xMaximum=5, yMinimum=-5, yMaximum=5, zMinimum=-5, zMaximum=5, acquisitionStart_dateTimeValue=1e9,
    )  # fmt: skip
    with pye57.E57(str(path), mode="w") as f:
        f.write_scan_raw(data, scan_header=header)
    return path


def _las(d, suffix, point_format=3, version="1.2"):
    import laspy

    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = [0.001, 0.001, 0.001]
    header.offsets = [0.0, 0.0, 0.0]
    las = laspy.LasData(header)
    las.x, las.y, las.z = _XYZ.T
    las.intensity = (_REFL * 65535).astype(np.uint16)
    las.red, las.green, las.blue = (np.arange(_N * 3).reshape(3, _N) * 997 % 65536).astype(np.uint16)
    las.gps_time = 1e5 + np.arange(_N) * 0.01
    las.point_source_id = np.arange(_N) % 3
    path = d / f"cloud{suffix}"
    las.write(path)
    return path


def make_las(d):
    return _las(d, ".las")


def make_laz(d):
    return _las(d, ".laz")


def make_ptx(d):
    rows, cols = 4, 3
    n = rows * cols
    lines = [str(cols), str(rows), "0 0 0", "1 0 0", "0 1 0", "0 0 1",
             "1 0 0 0", "0 1 0 0", "0 0 1 0", "1.5 -2 0.25 1"]  # fmt: skip
    for k in range(n):
        x, y, z = _XYZ[k] if k % 5 else (0.0, 0.0, 0.0)  # every 5th: no return
        lines.append(f"{x:.4f} {y:.4f} {z:.4f} {_REFL[k]:.4f} {k * 20 % 256} {k * 7 % 256} {k * 3 % 256}")
    path = d / "scan.ptx"
    path.write_text("\n".join(lines) + "\n")
    return path


def make_ply_binary(d):
    from scanflow.scan import Scan
    from scanflow.scanfile import write_scan
    from scanflow import se3

    k = np.arange(_N)
    scan = Scan(xyz=_XYZ.copy(), reflectance=_REFL.astype(np.float32), row=(k % 4).astype(np.int32),
                column=(k // 4).astype(np.int32), rgb=(np.stack([k, 2 * k, 3 * k], 1) % 256).astype(np.uint8),
                pose=se3.from_axis_angle([0, 0, 1.0], 0.3, t=[1.0, 2.0, 0.0]), meta={"scan_id": "scan000"})
    path = d / "scan000.ply"
    write_scan(path, scan)
    return path


def make_ply_ascii(d):
    lines = ["ply", "format ascii 1.0", "comment hostile-input sample", f"element vertex {_N}",
             "property float x", "property float y", "property float z", "property float intensity",
             "property uchar red", "property uchar green", "property uchar blue", "end_header"]  # fmt: skip
    for k in range(_N):
        x, y, z = _XYZ[k]
        lines.append(f"{x:.4f} {y:.4f} {z:.4f} {_REFL[k]:.4f} {k * 9 % 256} {k * 5 % 256} {k % 256}")
    path = d / "cloud.ply"
    path.write_text("\n".join(lines) + "\n")
    return path


def make_ply_grid(d):
    """A Stanford-style organised range image: obj_info num_cols/num_rows and a range_grid element."""
    rows, cols = 3, 4
    cells = rows * cols
    n = 9
    lines = ["ply", "format ascii 1.0", f"obj_info num_cols {cols}", f"obj_info num_rows {rows}",
             f"element vertex {n}", "property float x", "property float y", "property float z",
             f"element range_grid {cells}", "property list uchar int vertex_indices", "end_header"]  # fmt: skip
    lines += [" ".join(f"{v:.4f}" for v in _XYZ[k]) for k in range(n)]
    v = 0
    for c in range(cells):
        if c in (1, 5, 10):
            lines.append("0")
        else:
            lines.append(f"1 {v}")
            v += 1
    path = d / "bun000.ply"
    path.write_text("\n".join(lines) + "\n")
    return path


def _pcd_header(data: str, n: int, fields="x y z intensity", size="4 4 4 4", type_="F F F F", width=None, height=1):
    width = n if width is None else width
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n"
            f"TYPE {type_}\nCOUNT 1 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
            f"POINTS {n}\nDATA {data}\n")  # fmt: skip


def make_pcd_ascii(d):
    body = "\n".join(f"{x:.4f} {y:.4f} {z:.4f} {r:.4f}" for (x, y, z), r in zip(_XYZ, _REFL))
    path = d / "cloud.pcd"
    path.write_text(_pcd_header("ascii", _N) + body + "\n")
    return path


def make_pcd_binary(d):
    rec = np.column_stack([_XYZ, _REFL]).astype("<f4")
    rec[3, :3] = np.nan  # an organised cloud: a point without a return
    path = d / "cloud.pcd"
    path.write_bytes(_pcd_header("binary", _N, width=6, height=4).encode() + rec.tobytes())
    return path


def make_ascii(d):
    lines = ["# x y z reflectance r g b (a Faro-like export)"]
    for k in range(_N):
        x, y, z = _XYZ[k]
        lines.append(f"{x:.4f},{y:.4f},{z:.4f},{_REFL[k]:.4f},{k * 9 % 256},{k * 5 % 256},{k % 256}")
    path = d / "export.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


ASCII_OPTIONS = {"columns": ["x", "y", "z", "reflectance", "red", "green", "blue"], "delimiter": ","}


def _log(d, module, name, rows):
    from drivers import csv_log

    path = d / name
    csv_log.write_log(path, module.TAG, module.FORMATS, rows)
    return path


def make_wheels(d):
    from drivers import wheels

    t = np.arange(12) * 0.1
    ticks = {"left_ticks": np.arange(12) * 37, "right_ticks": np.arange(12) * 41}
    return _log(d, wheels, "wheels.csv", {"t_s": t, **ticks})


def make_imu(d):
    from drivers import imu

    t = np.arange(12) * 0.01
    return _log(d, imu, "imu.csv", {"t_s": t, "yaw_rate_rad_s": np.sin(t)})


def make_scan_stops(d):
    from drivers import scan_stops

    ids = [f"scan{k:03d}" for k in range(4)]
    return _log(d, scan_stops, "scans.csv",
                {"scan_id": ids, "t_start_s": np.arange(4) * 100.0, "t_end_s": np.arange(4) * 100.0 + 60})


def make_head_angles(d):
    from drivers import head_angles

    photos = [f"scan000_{k:02d}.jpg" for k in range(4)] + [f"scan001_{k:02d}.jpg" for k in range(4)]
    return _log(d, head_angles, "head_angles.csv", {
        "scan_id": ["scan000"] * 4 + ["scan001"] * 4, "photo": photos,
        "head_angle_deg": np.tile(np.arange(4) * 90.0, 2), "t_s": np.arange(8) * 5.0})


def make_tracking(d):
    from scipy.spatial.transform import Rotation

    from drivers import tracking_log

    n = 8
    q = Rotation.from_euler("z", (np.arange(n) * 0.2)[:, None]).as_quat()  # x y z w
    return _log(d, tracking_log, "tracking.csv", {
        "t_s": np.arange(n) * 0.05, "x_m": np.arange(n) * 0.1, "y_m": np.zeros(n), "z_m": np.ones(n),
        "qw": q[:, 3], "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2]})


def make_markers(d):
    from drivers import csv_log, tracking_log

    path = d / "markers.csv"
    ids = [f"M{k}" for k in range(5)]
    csv_log.write_log(path, tracking_log.MARKERS_TAG, tracking_log.MARKERS_FORMATS,
                      {"id": ids, "x_m": _XYZ[:5, 0], "y_m": _XYZ[:5, 1], "z_m": _XYZ[:5, 2]})
    return path


def _image(h=24, w=32):
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u * 8 % 256, v * 10 % 256, (u + v) * 4 % 256], axis=2).astype(np.uint8)


def make_jpeg(d):
    from simulator import camera as C

    path = d / "scan000_00.jpg"
    C.write_jpeg(path, _image(), time_iso="2025-06-14T09:41:07.25+02:00", focal_mm=18.0)
    return path


def make_png(d):
    from PIL import Image

    path = d / "photo.png"
    Image.fromarray(_image()).save(path)
    return path


def make_conf(d):
    from scipy.spatial.transform import Rotation

    lines = ["camera 0.0 0.0 0.3 0.0 0.0 0.0 1.0"]
    for k in range(4):
        q = Rotation.from_euler("y", 45 * k, degrees=True).as_quat()
        lines.append(f"bmesh bun{45 * k:03d}.ply {0.01 * k:.6f} 0.0 -0.002 " + " ".join(f"{v:.6f}" for v in q))
    path = d / "bun.conf"
    path.write_text("\n".join(lines) + "\n")
    return path


def make_g2o(d):
    from scipy.spatial.transform import Rotation

    lines = []
    for k in range(4):
        q = Rotation.from_euler("z", 0.3 * k).as_quat()
        lines.append(f"VERTEX_SE3:QUAT {k} {k * 1.0:.4f} 0.5 0 " + " ".join(f"{v:.6f}" for v in q))
    info = " ".join("100" if i == j else "0" for i in range(6) for j in range(i, 6))
    q = Rotation.from_euler("z", 0.3).as_quat()
    for k in range(3):
        lines.append(f"EDGE_SE3:QUAT {k} {k + 1} 1.0 0 0 " + " ".join(f"{v:.6f}" for v in q) + " " + info)
    lines.append("FIX 0")
    path = d / "graph.g2o"
    path.write_text("\n".join(lines) + "\n")
    return path


def make_pjlab_intrinsics(d):
    path = d / "center_camera-intrinsic.json"
    path.write_text(json.dumps({"center_camera-intrinsic": {"sensor_name": "center_camera", "param": {
        "img_dist_w": 1920, "img_dist_h": 1080,
        "cam_K": {"rows": 3, "cols": 3, "type": 6,
                  "data": [[2109.75, 0, 949.828], [0, 2071.72, 576.237], [0, 0, 1]]},
        "cam_dist": {"rows": 1, "cols": 4, "type": 6, "data": [[-0.10814499855041504, 0.1386680006980896,
                                                                 -0.0037975700106471777, -0.004841269925236702]]}}}},
                               indent=2))  # fmt: skip
    return path


def make_pjlab_extrinsic(d):
    path = d / "top_center_lidar-to-center_camera-extrinsic.json"
    T = [[0.0, -1.0, 0.0, 0.05], [0.0, 0.0, -1.0, -0.2], [1.0, 0.0, 0.0, -0.3], [0, 0, 0, 1]]
    path.write_text(json.dumps({"top_center_lidar-to-center_camera-extrinsic": {
        "param": {"sensor_calib": {"rows": 4, "cols": 4, "type": 6, "data": T}}}}, indent=2))
    return path


def make_table(d):
    return _text_points(d / "table.txt", _XYZ)


# -- readers -----------------------------------------------------------------------------------------


def _scan_reader(driver, **options):
    def read(path):
        from drivers import read_scan_file

        return read_scan_file(path, driver, **options)

    return read


def _fn(module, name, **kw):
    def read(path):
        import importlib

        return getattr(importlib.import_module(module), name)(path, **kw)

    return read


def load_stage(name: str):
    """A stage script as a module (stages/ is not a package), loaded once."""
    import importlib.util

    key = f"scanflow_stage_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, REPO / "stages" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]


def _colour_photo(path):
    """stages/colour.py decodes photos with cv2.imread (libjpeg/libpng through OpenCV)."""
    from scanflow.camera import Camera

    return load_stage("colour").read_photo(str(path), Camera(32, 24, 30.0, 30.0, 15.5, 11.5))


def _table(path):
    from drivers.text_table import load_table

    return load_table(path, 3)


def _pjlab_intrinsics(path):
    from drivers.pjlab_calib import read_intrinsics

    return read_intrinsics(path)


@dataclass(frozen=True)
class Target:
    name: str
    make: Callable[[Path], Path]
    read: Callable[[Path], object]
    check: Callable[[object], None]
    native: str = ""  # the native library that decodes the bytes, if any
    text: bool = True  # a text format: token damage applies


TARGETS = {t.name: t for t in [
    Target("3dtk-uos", make_uos, _scan_reader("3dtk-uos"), check_scan),
    Target("3dtk-uos-grid", make_uos_grid, _scan_reader("3dtk-uos"), check_scan),
    Target("3dtk-uosr", make_uosr, _scan_reader("3dtk-uosr"), check_scan),
    Target("3dtk-xyz", make_xyz, _scan_reader("3dtk-xyz"), check_scan),
    Target("3dtk-xyzr", make_xyzr, _scan_reader("3dtk-xyzr"), check_scan),
    Target("3dtk-pose", make_pose, _fn("drivers.threedtk", "read_pose"), check_pose),
    Target("3dtk-frames", make_frames, _fn("drivers.threedtk", "read_frames"), check_frames),
    Target("e57", make_e57, _scan_reader("e57"), check_scan, native="libE57 (pye57)", text=False),
    Target("las", make_las, _scan_reader("las"), check_scan, native="laspy", text=False),
    Target("laz", make_laz, _scan_reader("las"), check_scan, native="lazrs (laspy)", text=False),
    Target("ptx", make_ptx, _scan_reader("ptx"), check_scan),
    Target("ply-binary", make_ply_binary, _scan_reader("ply"), check_scan, text=False),
    Target("ply-ascii", make_ply_ascii, _scan_reader("ply"), check_scan),
    Target("ply-range-grid", make_ply_grid, _scan_reader("ply"), check_scan),
    Target("pcd-ascii", make_pcd_ascii, _scan_reader("pcd"), check_scan),
    Target("pcd-binary", make_pcd_binary, _scan_reader("pcd"), check_scan, text=False),
    Target("ascii", make_ascii, _scan_reader("ascii", **ASCII_OPTIONS), check_scan),
    Target("wheels", make_wheels, _fn("drivers.wheels", "read"), check_columns),
    Target("imu", make_imu, _fn("drivers.imu", "read"), check_columns),
    Target("scan-stops", make_scan_stops, _fn("drivers.scan_stops", "read"), check_mapping_of_arrays),
    Target("head-angles", make_head_angles, _fn("drivers.head_angles", "read"), check_head_angles),
    Target("tracking", make_tracking, _fn("drivers.tracking_log", "read"), check_columns),
    Target("markers", make_markers, _fn("drivers.tracking_log", "read_markers"), check_mapping_of_arrays),
    Target("photo-jpeg", make_jpeg, _fn("drivers.photo", "read"), check_photo, native="libjpeg (Pillow)", text=False),
    Target("photo-png", make_png, _fn("drivers.photo", "read", require_exif=False), check_photo,
           native="libpng/zlib (Pillow)", text=False),
    Target("photo-exif", make_jpeg, _fn("drivers.photo", "read_exif"), check_exif, native="Pillow", text=False),
    Target("colour-photo", make_jpeg, _colour_photo, check_photo, native="libjpeg (cv2.imread)", text=False),
    Target("stanford-conf", make_conf, _fn("drivers.stanford_conf", "read_conf"), check_mapping_of_arrays),
    Target("g2o", make_g2o, _fn("drivers.g2o", "read"), check_graph),
    Target("pjlab-intrinsics", make_pjlab_intrinsics, _pjlab_intrinsics, check_camera_dict),
    Target("pjlab-extrinsic", make_pjlab_extrinsic, _fn("drivers.pjlab_calib", "read_extrinsic"), check_extrinsic),
    Target("text-table", make_table, _table, check_table),
]}  # fmt: skip


# -- one read, classified ----------------------------------------------------------------------------


def run_one(target: str, path: str) -> dict:
    """Read ``path`` with ``target``; ``{"status": ok | project_error | escaped | invalid, ...}``."""
    from scanflow.errors import ScanflowError

    t = TARGETS[target]
    try:
        result = t.read(Path(path))
    except ScanflowError as e:
        return {"status": "project_error", "type": type(e).__name__, "message": str(e),
                "names_file": str(path) in str(e)}
    except BaseException as e:  # noqa: B902 - anything else is what we are looking for
        return {"status": "escaped", "type": type(e).__name__, "message": str(e)[:2000],
                "traceback": traceback.format_exc()[-4000:]}
    try:
        t.check(result)
    except Exception as e:
        return {"status": "invalid", "type": type(e).__name__, "message": str(e)[:2000],
                "traceback": traceback.format_exc()[-4000:]}
    return {"status": "ok"}


def _worker_main() -> None:
    import resource
    import warnings

    warnings.simplefilter("ignore")
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))
    out = sys.stdout
    sys.stdout = sys.stderr  # library chatter must not break the protocol
    for line in sys.stdin:
        request = json.loads(line)
        if request.get("warm"):
            for name in request["warm"]:
                run_one(name, request["path"])
            reply = {"status": "ok"}
        else:
            reply = run_one(request["target"], request["path"])
        out.write(json.dumps(reply) + "\n")
        out.flush()


WORKER = "import sys; sys.path.insert(0, sys.argv[1]); import _targets; _targets._worker_main()"


class Worker:
    """A long-lived child process that reads files on request; restarted after a crash or a hang."""

    def __init__(self):
        self.proc = None

    def _start(self):
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", WORKER, str(Path(__file__).parent)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=str(REPO),
            env=env,
        )  # fmt: skip

    def read(self, target: str, path: str | Path, timeout: float = TIMEOUT_S) -> dict:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.proc.stdin.write(json.dumps({"target": target, "path": str(path)}) + "\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            self.proc.kill()
            self.proc.wait()
            self.proc = None
            return {"status": "hang", "message": f"no answer after {timeout:.0f} s"}
        line = self.proc.stdout.readline()
        if not line:
            code = self.proc.wait()
            self.proc = None
            return {"status": "crash", "message": f"the worker died (exit code {code}: a native crash?)"}
        return json.loads(line)

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


def make_samples(folder: Path) -> dict[str, Path]:
    """Every target's valid sample, each in its own sub-folder of ``folder``."""
    out = {}
    for name, t in TARGETS.items():
        sub = folder / name
        if sub.exists():
            shutil.rmtree(sub)
        sub.mkdir(parents=True)
        out[name] = t.make(sub)
    return out


if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "check-samples":
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in make_samples(Path(tmp)).items():
            print(name, run_one(name, str(path)))
