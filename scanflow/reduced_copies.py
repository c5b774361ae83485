"""Per-scan reduced copies for the campaign stages that need every scan at once.

The global registration and the pair graph look at all scans together, but only at voxel-reduced
clouds (about 100 000 points of a 10 M-point scan). A per-scan job writes them once
(``results/<site>/reduced/<scan>.npz``): the campaign stages read a few MB a scan instead of every full
scan, hold no full scan at all, and adding or changing one scan redoes that scan's reduction only.

The copies are the very arrays the stages computed from the full scans before: ``global`` is
``lum.reduce_points`` at ``stages.global.voxel_m`` within ``max_range_m``, ``graph`` is
``pairgraph.reduced`` at ``stages.graph.voxel_m``; both reductions leave a reduced cloud as it is, so the
results are byte-identical to reducing inside the campaign stages.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from scanflow.errors import ScanflowError
from scanflow.files import atomic_path

COPIES = ("global", "graph")


def reduce_scan(xyz: np.ndarray, global_voxel_m: float, global_max_range_m: float | None, graph_voxel_m: float) -> dict:
    from scanflow.lum import reduce_points
    from scanflow.pairgraph import reduced

    return {"global": reduce_points(xyz, global_voxel_m, global_max_range_m), "graph": reduced(xyz, graph_voxel_m)}


def write_reduced(path: str | Path, scan_id: str, copies: dict, params: dict, points: int) -> None:
    meta = {"scan_id": scan_id, "points": int(points), "params": params,
            "copies": {k: int(len(v)) for k, v in copies.items()}}  # fmt: skip
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta, sort_keys=True)), **{k: np.asarray(v, np.float64) for k, v in copies.items()})


def read_reduced(path: str | Path, copy: str, expect: dict | None = None) -> np.ndarray:
    """One reduced copy, (N, 3) float64; a missing file, copy or bad array is named. ``expect``: the
    parameters the copy must have been made with (``global_voxel_m``, ...): a copy made for other
    settings would silently change the stage's answer."""
    if copy not in COPIES:
        raise ValueError(f"unknown reduced copy {copy!r}: expected one of {COPIES}")
    try:
        with np.load(path, allow_pickle=False) as f:
            if copy not in f.files:
                raise ScanflowError(path, copy, f"no such reduced copy (the file holds {', '.join(f.files)})")
            xyz = f[copy]
            meta = json.loads(str(f["meta"])) if "meta" in f.files else {}
    except FileNotFoundError:
        raise ScanflowError(path, None, "file not found") from None
    except (OSError, ValueError) as e:
        raise ScanflowError(path, copy, f"cannot read the reduced copy: {e}") from None
    for key, want in (expect or {}).items():
        got = (meta.get("params") or {}).get(key, "missing")
        if got != want:
            raise ScanflowError(path, f"meta.params.{key}", f"the copy was reduced with {got!r}, this run asks for {want!r} "
                                "(rerun stages/reduce.py with the same stages settings)")  # fmt: skip
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xyz.dtype != np.float64 or not np.isfinite(xyz).all():
        raise ScanflowError(path, copy, f"expected finite (N, 3) float64 points, got {xyz.dtype} {xyz.shape}")
    return xyz
