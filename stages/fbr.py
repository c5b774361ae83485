"""fbr: feature-based registration of scan pairs on reflectance panoramas (SIFT, triangle RANSAC, Horn).

For each candidate pair (registration/candidates.json, written by the pair-graph stage) it estimates
T_a_b (p_a = T_a_b p_b) and ends ``registered`` (inliers, RMS) or ``failed`` with the reason; then
every scan the registered pairs leave apart from the reference is tried against the connected scans
with the most ratio-test matches ("reconnect" pairs; failed tries are listed under ``attempts``).
The poses file chains the registered pairs from the reference scan (identity, or its pose in
``--reference-pose``) over a spanning tree (sequential pairs first, then the most inliers); it holds
only the scans that tree reaches. The science is in scanflow.fbr and scanflow.horn.

Panoramas: ``<dir>/<projection>.npz`` of the panorama stage (reflectance, range_m, index, meta), or
the scanner's own row/column grid (``--panorama grid``, or ``projection: grid`` in the parameters).
"""

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from scanflow import fbr, se3
from scanflow.errors import ScanflowError
from scanflow.files import read_json, write_json, write_poses
from scanflow.scanfile import read_scan
from scanflow.stage import main

KINDS = ("sequential", "config", "prior", "reconnect")
log = logging.getLogger("scanflow.fbr")


def register_scans(
    scans: list[str],
    scan_ids: list[str],
    candidates: str,
    out_poses: str,
    out_pairs: str,
    panoramas: list[str] | None = None,
    params: dict | None = None,
    reference_pose: str | None = None,
) -> None:
    """``scans`` (imported PLYs) and ``scan_ids`` in campaign order, the first the reference;
    ``panoramas``: one folder per scan (unused when the projection is "grid"); ``params``: the
    config section stages.fbr; ``reference_pose``: a pose file holding the reference scan's pose."""
    t_start = time.perf_counter()
    if len(scans) != len(scan_ids):
        raise ScanflowError(None, "--scan-ids", f"{len(scan_ids)} scan ids for {len(scans)} scans")
    if len(set(scan_ids)) != len(scan_ids):
        raise ScanflowError(None, "--scan-ids", "scan ids repeat")
    p = fbr.check_params(params, scan_ids, "stages.fbr")
    projection = p["projection"]
    if projection != "grid" and (panoramas is None or len(panoramas) != len(scans)):
        given = 0 if panoramas is None else len(panoramas)
        raise ScanflowError(
            None, "--panoramas", f"{given} panorama folders for {len(scans)} scans (or use the scanner grid: grid)"
        )
    pairs_in = read_candidates(candidates, scan_ids)
    T_site_ref = np.eye(4)
    if reference_pose:
        poses = read_json(reference_pose)
        if not isinstance(poses, dict) or scan_ids[0] not in poses:
            raise ScanflowError(reference_pose, scan_ids[0], "the reference scan's pose is missing")
        try:
            T_site_ref = se3.from_rows(poses[scan_ids[0]], where=scan_ids[0])
        except ValueError as e:
            raise ScanflowError(reference_pose, scan_ids[0], str(e)) from None
    scan_path = dict(zip(scan_ids, scans))
    pano_path = dict(zip(scan_ids, panoramas or [None] * len(scans)))

    def load(scan_id: str):
        scan = read_scan(scan_path[scan_id])
        if projection == "grid":
            return fbr.grid_panorama(scan), scan.xyz
        return fbr.load_panorama(Path(pano_path[scan_id]) / f"{projection}.npz", len(scan)), scan.xyz

    log.info("%d scans, %d candidate pairs, panoramas: %s", len(scan_ids), len(pairs_in), projection)
    doc = fbr.register_campaign(scan_ids, pairs_in, p, fbr.ScanCache(load))
    doc["projection"] = projection
    placed = fbr.chain_poses(scan_ids, doc["pairs"], T_site_ref)
    registered = sum(r["status"] == "registered" for r in doc["pairs"])
    missing = [s for s in scan_ids if s not in placed]
    log.info(
        "%d of %d pairs registered (%d reconnect attempts failed); poses for %d of %d scans%s; %.1f s",
        registered, len(doc["pairs"]), len(doc["attempts"]), len(placed), len(scan_ids),
        f" (not placed: {', '.join(missing)})" if missing else "", time.perf_counter() - t_start,
    )  # fmt: skip
    write_json(out_pairs, doc)
    write_poses(out_poses, placed)


def read_candidates(path: str, scan_ids: list[str]) -> list[dict]:
    """``{"pairs": [{"pair": [a, b], "kind": ...}]}``, each pair put in campaign order."""
    data = read_json(path)
    items = data.get("pairs") if isinstance(data, dict) else None
    if not isinstance(items, list):
        raise ScanflowError(path, "pairs", "expected a list of {pair: [a, b], kind: ...}")
    order = {s: i for i, s in enumerate(scan_ids)}
    out = []
    for i, item in enumerate(items):
        pair = item.get("pair") if isinstance(item, dict) else None
        if not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]:
            raise ScanflowError(path, f"pairs[{i}].pair", f"expected two different scan ids, got {pair!r}")
        for s in pair:
            if s not in order:
                raise ScanflowError(path, f"pairs[{i}].pair", f"unknown scan {s!r} (scans: {', '.join(scan_ids)})")
        kind = item.get("kind", "config")
        if kind not in KINDS:
            raise ScanflowError(path, f"pairs[{i}].kind", f"{kind!r}: expected one of {', '.join(KINDS)}")
        out.append({"pair": sorted(pair, key=order.get), "kind": kind})
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/fbr.py", description=__doc__.splitlines()[0])
    p.add_argument("--scans", nargs="+", required=True, help="imported scans (results/<site>/import/<scan>.ply)")
    p.add_argument("--scan-ids", nargs="+", required=True, help="their ids in campaign order (first: reference)")
    p.add_argument("--panoramas", nargs="+", help="panorama folders (results/<site>/panoramas/<scan>), one per scan")
    p.add_argument("--panorama", choices=("npz", "grid"), default="npz", help="grid: the scanner's row/column grid")
    p.add_argument("--projection", help="which <projection>.npz to read (default: the parameters', equirectangular)")
    p.add_argument("--candidates", required=True, help="results/<site>/registration/candidates.json")
    p.add_argument("--params", help="JSON of the config section stages.fbr (default: the schema's defaults)")
    p.add_argument("--reference-pose", help="pose file with the reference scan's pose (default: identity)")
    p.add_argument("--out-poses", required=True, help="results/<site>/poses/fbr.json")
    p.add_argument("--out-pairs", required=True, help="results/<site>/registration/fbr.json")
    return p


def _from_cli(args: dict) -> dict:
    params = read_json(args.pop("params")) if args.get("params") else {}
    if not isinstance(params, dict):
        raise SystemExit("--params: expected a JSON object (the config section stages.fbr)")
    projection = args.pop("projection")
    if args.pop("panorama") == "grid":
        projection = "grid"
    if projection:
        params = {**params, "projection": projection}
    return dict(args, params=params)


def _from_snakemake(smk) -> dict:
    """input: scans, panoramas (folders), candidates, prior (the reference's pose); params: scan_ids,
    fbr (the config section); output: poses, pairs."""
    inp = smk.input
    prior = getattr(inp, "prior", None)
    return dict(
        scans=[str(s) for s in inp.scans],
        scan_ids=list(smk.params.scan_ids),
        panoramas=[str(d) for d in inp.panoramas] if hasattr(inp, "panoramas") else None,
        candidates=str(inp.candidates),
        params=dict(getattr(smk.params, "fbr", None) or {}),
        reference_pose=str(prior) if prior else None,
        out_poses=str(smk.output.poses),
        out_pairs=str(smk.output.pairs),
    )


if __name__ == "__main__":
    main(
        "fbr", register_scans, build_parser, _from_cli, _from_snakemake, ("out_poses", "out_pairs"),
        globals().get("snakemake"),
    )  # fmt: skip
