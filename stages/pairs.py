"""pairs: the candidate scan pairs for feature-based registration (``registration/candidates.json``).

Always the sequential pairs (scan n and n-1 in campaign order: the robot's path), the pairs the config
lists (like a floor-plan graph), and, when the config names a pose source in ``auto_from``, the pairs
that source puts close together whose points overlap (tested with a loose tolerance: those poses are
rough). Each candidate says where it came from (``kind``).
"""

import argparse
import logging

from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.files import read_json, read_poses, write_json
from scanflow.pairgraph import close_pairs, ordered, overlap_fraction, reduced, sequential_pairs
from scanflow.scanfile import read_scan
from scanflow.stage import main

AUTO_VOXEL_M = 0.2
AUTO_TOLERANCE_M = 0.3


def candidate_pairs(scan_ids: list[str], params: dict, auto_poses: str | None = None, scans: list[str] | None = None,
                    where: str = "stages.pairs") -> list[dict]:  # fmt: skip
    order = {s: k for k, s in enumerate(scan_ids)}
    out = [{"pair": list(p), "kind": "sequential"} for p in sequential_pairs(scan_ids)]
    seen = {tuple(p["pair"]) for p in out}
    for k, pair in enumerate(params.get("explicit", [])):
        unknown = [s for s in pair if s not in order]
        if unknown or pair[0] == pair[1]:
            raise ScanflowError(None, f"{where}.explicit[{k}]", f"not a pair of two scans of this site: {pair}")
        p = ordered(pair, order)
        if p not in seen:
            out.append({"pair": list(p), "kind": "config"})
            seen.add(p)
    if auto_poses:
        poses = read_poses(auto_poses)
        points = {s: reduced(read_scan(path).xyz, AUTO_VOXEL_M) for s, path in zip(scan_ids, scans)}
        for a, b in close_pairs(poses, scan_ids, params["max_distance_m"]):
            if (a, b) in seen:
                continue
            share = overlap_fraction(points[a], points[b], se3.inverse(poses[a]) @ poses[b], AUTO_TOLERANCE_M)
            if share >= params["min_overlap"]:
                out.append({"pair": [a, b], "kind": params["auto_from"], "overlap_by_prior": round(share, 4)})
                seen.add((a, b))
    return out


def pairs(scan_ids: list[str], params: dict, out_candidates: str, auto_poses: str | None = None,
          scans: list[str] | None = None) -> None:  # fmt: skip
    log = logging.getLogger("scanflow.pairs")
    out = candidate_pairs(scan_ids, params, auto_poses, scans)
    kinds = {}
    for p in out:
        kinds[p["kind"]] = kinds.get(p["kind"], 0) + 1
    log.info("%d candidate pairs over %d scans: %s", len(out), len(scan_ids), ", ".join(f"{n} {k}" for k, n in kinds.items()))
    write_json(out_candidates, {"scans": scan_ids, "pairs": out, "parameters": params})


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/pairs.py", description=__doc__.splitlines()[0])
    p.add_argument("--scan-ids", nargs="+", required=True, help="campaign order")
    p.add_argument("--params", required=True, help="JSON file: the stages.pairs section")
    p.add_argument("--auto-poses", help="poses/<auto_from>.json")
    p.add_argument("--scans", nargs="*", help="imported scans (with --auto-poses), in --scan-ids order")
    p.add_argument("--out-candidates", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    kwargs["params"] = read_json(kwargs["params"])
    return kwargs


def _from_snakemake(smk) -> dict:
    auto = getattr(smk.input, "auto_poses", None)
    return dict(scan_ids=list(smk.params.scan_ids), params=dict(smk.params.pairs), auto_poses=auto,
                scans=list(smk.input.scans) if auto else None, out_candidates=smk.output.candidates)  # fmt: skip


if __name__ == "__main__":
    main("pairs", pairs, build_parser, _from_cli, _from_snakemake, ("out_candidates",), globals().get("snakemake"))
