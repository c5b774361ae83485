"""markers: find the reflective markers of one scan (high-reflectance blobs) for the tracking calibration.

The threshold is on the reflectance corrected for the angle of incidence (scanflow.markers: a marker
seen obliquely is darker than a bright wall seen head-on); neighbouring pixels of the scanner grid
form a blob; each blob's centre is found on the marker's plane from the grid's rays (the centroid of
the disc centres consistent with the marker pixels and the pixels around them), with its uncertainty.
Blobs wider than ``max_diameter_m`` are rejected. Writes ``tracking/markers/<scan>.json``:
``{scan_id, blobs: [{centre, sigma_m, points, mean_reflectance, corrected_reflectance, normal,
incidence_deg, range_m, diameter_m, radius_m, rows, columns, point_mean}], step_deg, parameters}``,
centres in the scanner frame. Which blob is which marker is the tracking stage's business.
"""

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from scanflow.errors import ScanflowError
from scanflow.files import write_json
from scanflow.markers import DetectParams, detect_blobs, make_grid
from scanflow.scanfile import read_scan
from scanflow.stage import json_arg, main


def find_markers(scan: str, out_markers: str, scan_id: str | None = None, params: dict | None = None) -> None:
    log = logging.getLogger("scanflow.markers")
    try:
        p = DetectParams.from_dict(params)
    except (TypeError, ValueError) as e:
        raise ScanflowError(None, "stages.markers", str(e)) from None
    started = time.perf_counter()
    s = read_scan(scan)
    scan_id = scan_id or s.meta.get("scan_id") or Path(scan).stem
    if s.row is None or s.column is None or len(s.xyz) == 0:
        raise ScanflowError(scan, "row, column", "the scan has no scanner grid (row/column fields), markers need it")
    try:
        step = make_grid(s.xyz, s.row, s.column).step_rad
        blobs = detect_blobs(s.xyz, s.reflectance, s.row, s.column, p)
    except ValueError as e:
        raise ScanflowError(scan, None, str(e)) from None
    log.info(
        "%s: %d marker blob(s) (%s points) in %.1f s",
        scan_id,
        len(blobs),
        ", ".join(str(b["points"]) for b in blobs) or "-",
        time.perf_counter() - started,
    )
    write_json(
        out_markers,
        {
            "scan_id": scan_id,
            "day": s.meta.get("day"),
            "blobs": blobs,
            "step_deg": float(np.degrees(step)),
            "points": int(len(s.xyz)),
            "parameters": {k: getattr(p, k) for k in sorted(p.__dataclass_fields__)},
        },
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/markers.py", description=__doc__.splitlines()[0])
    p.add_argument("scan", help="canonical scan (import/<scan>.ply)")
    p.add_argument("--scan-id", help="default: the scan's own id, else the file name")
    p.add_argument("--params", type=json_arg, help="the stages.markers config section as JSON (or @file)")
    p.add_argument("--out-markers", required=True, help="tracking/markers/<scan>.json")
    return p


def _from_snakemake(smk) -> dict:
    return dict(
        scan=smk.input.scan,
        out_markers=smk.output.markers,
        scan_id=getattr(smk.params, "scan_id", None),
        params=dict(getattr(smk.params, "stage", None) or {}),
    )


if __name__ == "__main__":
    main("markers", find_markers, build_parser, None, _from_snakemake, ("out_markers",), globals().get("snakemake"))
