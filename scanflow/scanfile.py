"""Canonical scan files: binary little-endian PLY with named properties (docs/formats.md).

CloudCompare and Open3D open them as they are. Metadata (scan id, day, time, sensor, source, pose
prior) is kept in one ``comment scanflow-meta <json>`` header line so that the file is self-describing.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from scanflow.errors import ScanflowError
from scanflow.files import atomic_path
from scanflow.scan import Scan

META_TAG = "scanflow-meta "


def _vertex_dtype(scan: Scan) -> list[tuple[str, str]]:
    dtype = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if scan.reflectance is not None:
        dtype.append(("reflectance", "<f4"))
    if scan.row is not None:
        dtype += [("row", "<i4"), ("column", "<i4")]
    if scan.rgb is not None:
        dtype += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if scan.time is not None:
        dtype.append(("time", "<f8"))
    return dtype


def write_scan(path: str | Path, scan: Scan) -> None:
    """Write ``scan`` as binary PLY, atomically."""
    vertex = np.empty(len(scan), dtype=_vertex_dtype(scan))
    vertex["x"], vertex["y"], vertex["z"] = scan.xyz.T
    if scan.reflectance is not None:
        vertex["reflectance"] = scan.reflectance
    if scan.row is not None:
        vertex["row"], vertex["column"] = scan.row, scan.column
    if scan.rgb is not None:
        vertex["red"], vertex["green"], vertex["blue"] = scan.rgb.T
    if scan.time is not None:
        vertex["time"] = scan.time
    meta = dict(scan.meta)
    if scan.pose is not None:
        meta["pose_prior_T_site_scan"] = np.asarray(scan.pose).tolist()
    comment = META_TAG + json.dumps(meta, sort_keys=True, separators=(",", ":"))
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<", comments=[comment])
    with atomic_path(path) as tmp:
        ply.write(str(tmp))


def read_scan(path: str | Path) -> Scan:
    """Read a canonical scan written by :func:`write_scan`."""
    path = Path(path)
    try:
        ply = PlyData.read(str(path))
        v = ply["vertex"].data
    except FileNotFoundError:
        raise ScanflowError(path, None, "file not found") from None
    except Exception as e:  # plyfile raises several types for damaged files
        raise ScanflowError(path, "PLY", f"cannot read canonical scan: {e}") from None
    names = v.dtype.names
    meta: dict = {}
    for c in ply.comments:
        if c.startswith(META_TAG):
            meta = json.loads(c[len(META_TAG) :])
    pose = meta.pop("pose_prior_T_site_scan", None)
    return Scan(
        xyz=_columns(v, ("x", "y", "z"), np.float64),
        reflectance=np.asarray(v["reflectance"]) if "reflectance" in names else None,
        row=np.asarray(v["row"]) if "row" in names else None,
        column=np.asarray(v["column"]) if "column" in names else None,
        rgb=_columns(v, ("red", "green", "blue")) if "red" in names else None,
        time=np.asarray(v["time"]) if "time" in names else None,
        pose=np.asarray(pose) if pose is not None else None,
        meta=meta,
    )


def _columns(v: np.ndarray, names: tuple[str, ...], dtype=None) -> np.ndarray:
    """Fields of the (memory-mapped) records as columns, filled one by one: 3x faster than column_stack
    and a copy to float64 at 10 M points."""
    out = np.empty((len(v), len(names)), dtype=dtype or np.result_type(*(v.dtype[n] for n in names)))
    for k, name in enumerate(names):
        out[:, k] = v[name]
    return out
