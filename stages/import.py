"""import: one raw scan file -> canonical scan (binary PLY) + summary JSON with the pose prior.

Import keeps every point the source holds (range limits and reductions belong to the stages that use
them); no-return cells that a format writes as placeholders (PTX "0 0 0", E57 invalid state) are not
points and are counted in the summary instead.
"""

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from drivers import read_scan_file, threedtk
from scanflow import se3
from scanflow.files import sha256, write_json
from scanflow.scanfile import write_scan
from scanflow.stage import main

_OWN_META = ("scan_id", "day", "time", "sensor", "source_file", "source_driver")
POSE_READERS = {
    "3dtk-pose": threedtk.read_pose,
    "3dtk-frames": lambda path: threedtk.read_frames(path)[-1][0],  # the last line is slam6d's final pose
}


def import_scan(
    raw: str,
    driver: str,
    scan_id: str,
    day: str,
    out_scan: str,
    out_summary: str,
    options: dict | None = None,
    raw_name: str | None = None,
    pose_file: str | None = None,
    pose_driver: str | None = None,
    prior: list | None = None,
    time_iso: str | None = None,
    sensor: dict | None = None,
    histogram_bins: int = 32,
) -> None:
    """Read ``raw`` with ``driver`` and write the canonical scan and its summary.

    The pose prior, in order of precedence: ``prior`` (given in the config), ``pose_file`` (e.g. a 3DTK
    ``.pose``), the pose the scan file carries (E57, PTX). ``raw_name`` is the file's name relative
    to the site's raw folder, recorded instead of a machine-specific absolute path.
    """
    log = logging.getLogger("scanflow.import")
    started = time.monotonic()
    log.info("%s: reading %s (%.1f MB) with driver %s", scan_id, raw_name or raw, Path(raw).stat().st_size / 1e6, driver)
    scan = read_scan_file(raw, driver, **(options or {}))
    log.info("%s: read %d points with fields %s from %s", scan_id, len(scan), ",".join(scan.fields), raw_name or raw)

    pose, pose_source = _pose_prior(scan.pose, driver, pose_file, pose_driver, prior)
    scan.pose = pose
    scan.meta.update(scan_id=scan_id, day=day, time=time_iso, sensor=sensor or {}, source_file=raw_name or Path(raw).name, source_driver=driver)
    write_scan(out_scan, scan)

    summary = summarise(scan, histogram_bins)
    summary.update(
        scan_id=scan_id,
        day=day,
        time=time_iso,
        sensor=sensor or {},
        source={"file": raw_name or Path(raw).name, "driver": driver, "options": options or {}, "sha256": sha256(raw)},
        pose_prior=None if pose is None else {"T_site_scan": se3.to_rows(pose), "source": pose_source},
        driver_meta=_jsonable({k: v for k, v in scan.meta.items() if k not in summary and k not in _OWN_META}),
    )
    write_json(out_summary, summary)
    log.info("%s: wrote %s and %s in %.2f s", scan_id, out_scan, out_summary, time.monotonic() - started)


def _pose_prior(embedded, driver, pose_file, pose_driver, prior):
    if prior is not None:
        return se3.from_rows(prior, where="prior"), "config"
    if pose_file:
        return POSE_READERS[pose_driver](Path(pose_file)), pose_driver
    if embedded is not None:
        return embedded, driver
    return None, None


def summarise(scan, bins: int) -> dict:
    """Point count, fields, bounding box, range statistics and histogram, grid and reflectance span."""
    xyz = scan.xyz
    ranges = np.linalg.norm(xyz, axis=1)
    top = float(ranges.max())
    counts, edges = np.histogram(ranges, bins=bins, range=(0.0, top if top > 0 else 1.0))
    out = {
        "points": len(scan),
        "fields": scan.fields,
        "bbox": {"min": xyz.min(axis=0).tolist(), "max": xyz.max(axis=0).tolist()},
        "range_m": {"min": float(ranges.min()), "median": float(np.median(ranges)), "max": top},
        "range_histogram": {"edges_m": edges.tolist(), "counts": counts.tolist()},
        "grid": list(scan.grid_shape()) if scan.grid_shape() else None,
    }
    if scan.reflectance is not None:
        out["reflectance"] = {
            "min": float(scan.reflectance.min()),
            "max": float(scan.reflectance.max()),
            "declared_range": scan.meta.get("reflectance_range"),
        }
    if scan.rgb is not None:
        out["rgb_mean"] = scan.rgb.mean(axis=0).round(3).tolist()
    return out


def _jsonable(value):
    """Driver metadata as plain JSON (numpy scalars and arrays to Python)."""
    return json.loads(json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/import.py", description=__doc__.splitlines()[0])
    p.add_argument("raw", help="raw scan file")
    p.add_argument("--driver", required=True, help="scan driver (docs/formats.md), e.g. 3dtk-uos, e57, ptx")
    p.add_argument("--option", dest="options", action="append", default=[], metavar="KEY=JSON", help="driver option, e.g. index=0")
    p.add_argument("--scan-id", required=True)
    p.add_argument("--day", required=True)
    p.add_argument("--out-scan", required=True, help="canonical scan (.ply)")
    p.add_argument("--out-summary", required=True, help="summary (.json)")
    p.add_argument("--pose-file", help="raw pose file with the prior")
    p.add_argument("--pose-driver", choices=sorted(POSE_READERS))
    p.add_argument("--prior", type=json.loads, help="prior T_site_scan as a JSON row-major 4x4")
    p.add_argument("--time", dest="time_iso")
    p.add_argument("--histogram-bins", type=int, default=32)
    return p


def _from_cli(kwargs: dict) -> dict:
    kwargs["options"] = {k: json.loads(v) for k, v in (o.split("=", 1) for o in kwargs["options"])}
    return kwargs


def _from_snakemake(smk) -> dict:
    p = smk.params
    return dict(
        raw=smk.input.scan,
        pose_file=smk.input.get("pose"),
        out_scan=smk.output.scan,
        out_summary=smk.output.summary,
        histogram_bins=p.stage["range_histogram_bins"],
        **p.source,
    )


if __name__ == "__main__":
    main("import", import_scan, build_parser, _from_cli, _from_snakemake, ("out_scan", "out_summary"), globals().get("snakemake"))
