"""3DTK formats: ``uos``/``uosr`` scans (cm, left-handed), ``xyz``/``xyzr`` (m, right-handed), ``.pose``, ``.frames``.

Conventions checked in the 3DTK source (shared/data/3dtk_dat/REFERENCE_slam6d.md):
- uos: "x y z [r]" in cm, left-handed, x right, y up, z forward.
- xyz: "x y z [r]" in m, right-handed, x forward, y left, z up (3DTK's ScanDataTransform_xyz maps it to
  uos as (-100 y, 100 z, 100 x)), i.e. already the scanflow scanner frame.
- ``.pose``: "x y z" (cm) then "rx ry rz" (degrees), R = Rx Ry Rz, p_world = R p + t (left-handed).
- ``.frames``: per line a column-major 4x4 (translation in cm at [12..14]) and a type code; last line final.
To scanflow (right-handed metres): A = [[0,0,1],[-1,0,0],[0,1,0]], p = A p_uos / 100, R = A R_uos A^T.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from drivers.text_table import _read_text, load_table
from scanflow import se3
from scanflow.errors import DriverError
from scanflow.scan import Scan


def _rotation():
    """SciPy's Rotation, imported on first use: scipy.spatial costs 0.4-0.9 s per job that never needs it."""
    from scipy.spatial.transform import Rotation

    return Rotation

A = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
CM = 0.01
# Old Osnabrueck uos files open with a grid header such as "361 x 226".
_GRID_HEADER = re.compile(r"^\s*\d+\s*x\s*\d+\s*$")

FRAME_TYPES = {1: "icp", 2: "icp_inactive", 3: "lum", 4: "elch"}


def uos_to_scanner(points_cm: np.ndarray) -> np.ndarray:
    """uos points (cm, left-handed) to scanner-frame metres, right-handed."""
    return (points_cm @ A.T) * CM


def scanner_to_uos(points_m: np.ndarray) -> np.ndarray:
    """Scanner-frame metres to uos centimetres (left-handed)."""
    return (points_m / CM) @ A


def pose_from_3dtk(T_lh_cm: np.ndarray) -> np.ndarray:
    """A 3DTK pose (left-handed, cm) to ``T_site_scan`` (right-handed, m)."""
    return se3.make(A @ T_lh_cm[:3, :3] @ A.T, A @ T_lh_cm[:3, 3] * CM)


def pose_to_3dtk(T: np.ndarray) -> np.ndarray:
    """``T_site_scan`` (right-handed, m) to a 3DTK pose (left-handed, cm)."""
    return se3.make(A.T @ T[:3, :3] @ A, A.T @ T[:3, 3] / CM)


def _read_points(path: Path, ncols: int) -> np.ndarray:
    text = _read_text(path)
    first_line = 1
    head, sep, rest = text.partition("\n")
    if _GRID_HEADER.match(head):
        text, first_line = rest, 2
    table = load_table(path, ncols, text=text, first_line=first_line)
    if table.shape[0] == 0:
        raise DriverError(path, "points", "the scan holds no points (empty scan)")
    return table


def _scan(path: Path, table: np.ndarray, fmt: str, left_handed_cm: bool) -> Scan:
    xyz = uos_to_scanner(table[:, :3]) if left_handed_cm else table[:, :3].copy()
    meta = {"source_format": f"3dtk-{fmt}"}
    reflectance = None
    if table.shape[1] == 4:
        reflectance = table[:, 3]
        meta["reflectance_range"] = None  # 3DTK stores the scanner's own value without limits
    return Scan(xyz=xyz, reflectance=reflectance, meta=meta)


def read_uos(path: Path) -> Scan:
    return _scan(path, _read_points(path, 3), "uos", True)


def read_uosr(path: Path) -> Scan:
    return _scan(path, _read_points(path, 4), "uosr", True)


def read_xyz(path: Path) -> Scan:
    return _scan(path, _read_points(path, 3), "xyz", False)


def read_xyzr(path: Path) -> Scan:
    return _scan(path, _read_points(path, 4), "xyzr", False)


def write_uos(path: Path, scan: Scan) -> None:
    """Write a scan as 3DTK uos (or uosr when it has reflectance), for running 3DTK on our data."""
    cols = [scanner_to_uos(scan.xyz)]
    if scan.reflectance is not None:
        cols.append(scan.reflectance.reshape(-1, 1).astype(np.float64))
    np.savetxt(path, np.hstack(cols), fmt="%.6g")


def read_pose(path: Path) -> np.ndarray:
    """A 3DTK ``.pose`` file to ``T_site_scan`` (right-handed, m)."""
    path = Path(path)
    lines = [ln for ln in _read_text(path).splitlines() if ln.strip()]
    if len(lines) != 2:
        raise DriverError(path, None, f"a .pose file has 2 lines (position cm, Euler angles deg), found {len(lines)}")
    values = []
    for i, (line, what) in enumerate(zip(lines, ("position x y z (cm)", "angles rx ry rz (deg)")), start=1):
        tokens = line.split()
        try:
            numbers = [float(t) for t in tokens]
        except ValueError:
            raise DriverError(path, f"line {i}", f"expected 3 numbers ({what}), found {line.strip()[:60]!r}") from None
        if len(numbers) != 3 or not np.all(np.isfinite(numbers)):
            raise DriverError(path, f"line {i}", f"expected 3 finite numbers ({what}), found {len(numbers)}")
        values.append(numbers)
    R = _rotation().from_euler("XYZ", values[1], degrees=True).as_matrix()  # intrinsic X-Y-Z = Rx Ry Rz
    return pose_from_3dtk(se3.make(R, values[0]))


def write_pose(path: Path, T: np.ndarray) -> None:
    """``T_site_scan`` to a 3DTK ``.pose`` file."""
    T_lh = pose_to_3dtk(T)
    angles = _rotation().from_matrix(T_lh[:3, :3]).as_euler("XYZ", degrees=True)
    t = T_lh[:3, 3]
    Path(path).write_text(f"{t[0]:.6f} {t[1]:.6f} {t[2]:.6f}\n{angles[0]:.6f} {angles[1]:.6f} {angles[2]:.6f}\n")


def read_frames(path: Path) -> list[tuple[np.ndarray, int]]:
    """All lines of a 3DTK ``.frames`` file as (``T_site_scan`` right-handed m, type code); last is final."""
    path = Path(path)
    table = load_table(path, 17)
    if table.shape[0] == 0:
        raise DriverError(path, None, "the .frames file holds no frame")
    out = []
    for i, row in enumerate(table, start=1):
        T_lh = row[:16].reshape(4, 4).T  # stored column-major
        if not se3.is_rigid(T_lh, tol=1e-4):
            raise DriverError(path, f"line {i}", "the 4x4 matrix is not a rigid transform")
        out.append((pose_from_3dtk(T_lh), int(row[16])))
    return out


def write_frames(path: Path, frames: list[tuple[np.ndarray, int]]) -> None:
    """Write (``T_site_scan``, type code) pairs as a 3DTK ``.frames`` file."""
    lines = []
    for T, code in frames:
        values = pose_to_3dtk(T).T.reshape(-1)  # column-major
        lines.append(" ".join(f"{v:.9g}" for v in values) + f" {int(code)}")
    Path(path).write_text("\n".join(lines) + "\n")
