"""Reader of the Stanford ``.conf`` alignment file (lines ``camera ...`` and ``bmesh <file> tx ty tz qx qy qz qw``).

GROUND TRUTH: only the ``evaluate`` stage may read this file; no registration stage may see these poses.

Convention, verified on the bunny by nearest-neighbour overlap (SOURCE.txt; tests/drivers/test_stanford_conf.py):
``X_world = R(q)^T X_scan + t`` with R(q) the rotation of the quaternion (qx, qy, qz, qw), i.e. the file
stores the inverse rotation, so ``T_world_scan = [R(q)^T | t]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanflow import se3
from scanflow.errors import DriverError


def _rotation():
    """SciPy's Rotation, imported on first use: scipy.spatial costs 0.4-0.9 s per job that never needs it."""
    from scipy.spatial.transform import Rotation

    return Rotation

QUATERNION_TOL = 1e-3  # the bunny's quaternions are unit to 1e-6; a larger error means a mangled line


def read_conf(path: str | Path) -> dict[str, np.ndarray]:
    """Map each mesh file's stem (``"bun045"``) to its 4x4 pose T_world_scan."""
    path = Path(path)
    try:
        text = path.read_text(encoding="latin-1")
    except FileNotFoundError:
        raise DriverError(path, None, "file not found") from None
    poses: dict[str, np.ndarray] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        tokens = raw.split("#", 1)[0].split()
        if not tokens or tokens[0] == "camera":  # the camera line is the viewer's, not a scan pose
            continue
        where = f"line {number}"
        if tokens[0] != "bmesh":
            raise DriverError(path, where, f"expected a 'camera' or 'bmesh' line, found {raw.strip()!r}")
        if len(tokens) != 9:
            raise DriverError(path, where, f"expected 'bmesh <file> tx ty tz qx qy qz qw', found {raw.strip()!r}")
        try:
            values = np.array(tokens[2:], dtype=np.float64)
        except ValueError:
            raise DriverError(path, where, f"the pose holds a value that is not a number: {raw.strip()!r}") from None
        t, q = values[:3], values[3:]
        if not np.isfinite(values).all() or abs(np.linalg.norm(q) - 1.0) > QUATERNION_TOL:
            raise DriverError(path, where, f"quaternion (qx qy qz qw) = {q.tolist()} is not a finite unit quaternion")
        stem = Path(tokens[1]).stem  # "bun045.ply" -> "bun045"; also "bun270" without its extension
        if stem in poses:
            raise DriverError(path, where, f"scan {stem!r} is listed twice")
        R = _rotation().from_quat(q).as_matrix()  # scipy's order is (x, y, z, w), as in the file
        poses[stem] = se3.make(R.T, t)
    if not poses:
        raise DriverError(path, None, "no 'bmesh' lines: the file holds no scan poses")
    return poses
