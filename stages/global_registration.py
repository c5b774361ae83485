"""global_registration: all scan poses at once over the registered pairs (Borrmann et al. 2008; scanflow.lum).

Inputs: the scans' reduced copies (results/<site>/reduced/<scan>.npz, stages/reduce.py: no full scan is
read here) with their ids in campaign order (the first is the reference, which keeps its pose), the
initial poses (poses/icp.json), the pair graph (registration/graph.json: {"edges": [{"pair": [a, b], "kind": ...}, ...]}, registered pairs only) and the
``stages.global`` parameters (config/schema/global.schema.yaml; a JSON file on the command line, the
rule's ``params.params`` mapping or an ``input.params`` file under Snakemake).

Outputs: poses/global.json (the scans connected to the reference; the others are left out with a warning
naming them) and registration/global.json:

  edges          per edge {pair, kind, point_pairs, rms_m, rms_before_m, status ("ok" | "failed")[, reason]}:
                 RMS of the pair distances at the final and at the initial poses
  global_rms_m   RMS over the point pairs of all edges that did not fail
  point_pairs, iterations (outer), converged, max_change_m, max_change_rad (the last round's largest
  move), left_out (scans not connected to the reference), reference, params, seconds
"""

import argparse
import logging

import numpy as np

from scanflow import lum, se3
from scanflow.errors import ScanflowError
from scanflow.files import read_json, write_json
from scanflow.reduced_copies import read_reduced
from scanflow.stage import main

log = logging.getLogger("scanflow.global_registration")


def global_registration(reduced: list[str], scan_ids: list[str], initial: str, graph: str, params,
                        out_poses: str, out_report: str, out_covariance: str, threads: int = 1) -> None:
    """Run the global registration; ``params`` is a JSON file's path or the parameter mapping itself."""
    if len(reduced) != len(scan_ids):
        raise ScanflowError(None, "--scan-ids", f"{len(scan_ids)} scan ids for {len(reduced)} reduced files")
    if len(set(scan_ids)) != len(scan_ids):
        raise ScanflowError(None, "--scan-ids", "a scan id is given twice")
    if isinstance(params, str):
        p = lum.params_from(read_json(params), source=params)
    else:
        p = lum.params_from(params, source="stages.global")
    poses = _read_poses(initial, scan_ids)
    reference = scan_ids[0]
    if reference not in poses:
        raise ScanflowError(initial, reference, "the reference scan (the first of the campaign) has no initial pose")
    edges, kinds = _read_graph(graph, scan_ids, poses, initial)
    component = lum.connected(edges, reference)
    left_out = [s for s in scan_ids if s not in component]
    if left_out:
        log.warning("not connected to the reference scan %s over the graph, left out of the global poses: %s",
                    reference, ", ".join(left_out))
    # The reduced copies the per-scan reduce jobs wrote (stages.global.voxel_m, max_range_m): no full
    # scan is read here; the optimiser's own reduction leaves them as they are.
    points = {}
    for path, sid in zip(reduced, scan_ids):
        if sid in component:
            points[sid] = read_reduced(path, "global", {"global_voxel_m": p.voxel_m, "global_max_range_m": p.max_range_m})
            log.info("read %s: %d reduced points", sid, len(points[sid]))
    solved, report = lum.optimise_scans(points, {s: poses[s] for s in component}, edges, reference, p,
                                        workers=threads)
    for entry in report["edges"]:
        entry["kind"] = kinds[tuple(entry["pair"])]
        if entry["status"] == "failed":
            log.warning("edge %s - %s failed: %s", *entry["pair"], entry["reason"])
    report["left_out"] = left_out
    report["reference"] = reference
    rms = report["global_rms_m"]
    log.info("global registration: %d scans, %d edges, %d outer iterations, global RMS %s, %.1f s",
             len(solved), len(edges), report["iterations"], "n/a" if rms is None else f"{rms:.4g} m", report["seconds"])
    covariance = report.pop("covariance")
    if covariance:
        worst = max(covariance, key=lambda s: np.trace(np.asarray(covariance[s])[3:, 3:]))
        log.info("pose covariance (residual sigma %.3g m): largest position sigma %.3g mm at %s", report["covariance_sigma_m"],
                 1000 * np.sqrt(np.trace(np.asarray(covariance[worst])[3:, 3:])), worst)  # fmt: skip
    write_json(out_poses, {s: se3.to_rows(solved[s]) for s in scan_ids if s in solved})
    write_json(out_covariance, covariance)
    write_json(out_report, report)


def _read_poses(path: str, scan_ids: list[str]) -> dict:
    data = read_json(path)
    if not isinstance(data, dict):
        raise ScanflowError(path, None, "expected a JSON object {scan id: 4x4 pose}")
    poses = {}
    for sid, rows in data.items():
        try:
            poses[sid] = se3.from_rows(rows, where=sid)
        except (ValueError, TypeError) as e:
            raise ScanflowError(path, sid, str(e)) from None
    return poses


def _read_graph(path: str, scan_ids: list[str], poses: dict, initial: str):
    data = read_json(path)
    items = data.get("edges") if isinstance(data, dict) else None
    if not isinstance(items, list):
        raise ScanflowError(path, "edges", "expected {\"edges\": [{\"pair\": [a, b], \"kind\": ...}, ...]}")
    known = set(scan_ids)
    edges, kinds = [], {}
    for k, item in enumerate(items):
        where = f"edges[{k}].pair"
        pair = item.get("pair") if isinstance(item, dict) else None
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(s, str) for s in pair)):
            raise ScanflowError(path, where, f"expected two scan ids, got {pair!r}")
        a, b = pair
        if a == b:
            raise ScanflowError(path, where, f"the edge joins scan {a!r} to itself")
        for s in (a, b):
            if s not in known:
                raise ScanflowError(path, where, f"scan {s!r} is not one of this run's scans")
            if s not in poses:
                raise ScanflowError(path, where, f"scan {s!r} has no initial pose in {initial}")
        if (a, b) in kinds or (b, a) in kinds:
            raise ScanflowError(path, where, f"the pair {a} - {b} is listed twice")
        kinds[(a, b)] = item.get("kind")
        edges.append((a, b))
    return edges, kinds


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/global_registration.py", description=__doc__.splitlines()[0])
    p.add_argument("--reduced", nargs="+", required=True, help="results/<site>/reduced/<scan>.npz (stages/reduce.py)")
    p.add_argument("--scan-ids", nargs="+", required=True, help="their ids, campaign order (first = reference)")
    p.add_argument("--initial", required=True, help="initial poses, e.g. results/<site>/poses/icp.json")
    p.add_argument("--graph", required=True, help="results/<site>/registration/graph.json")
    p.add_argument("--params", required=True, help="JSON object with the stages.global parameters")
    p.add_argument("--out-poses", required=True, help="results/<site>/poses/global.json")
    p.add_argument("--out-report", required=True, help="results/<site>/registration/global.json")
    p.add_argument("--out-covariance", required=True, help="results/<site>/poses/global_covariance.json")
    p.add_argument("--threads", type=int, default=1, help="k-d tree query threads (default 1)")
    return p


def _from_snakemake(smk) -> dict:
    inp = smk.input
    params = smk.params.params if hasattr(smk.params, "params") else str(inp.params)
    return dict(
        reduced=list(inp.reduced),
        scan_ids=list(smk.params.scan_ids),
        initial=str(inp.initial),
        graph=str(inp.graph),
        params=dict(params) if not isinstance(params, str) else params,
        out_poses=str(smk.output.poses),
        out_report=str(smk.output.report),
        out_covariance=str(smk.output.covariance),
        threads=int(smk.threads),
    )


if __name__ == "__main__":
    main("global_registration", global_registration, build_parser, None, _from_snakemake,
         ("out_poses", "out_report", "out_covariance"), globals().get("snakemake"))
