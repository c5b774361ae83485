"""graph: the pairs the global optimisation runs on (``registration/graph.json``).

The pairs ICP registered; the config's explicit pairs and loop pairs (scans the ICP poses put within
``max_distance_m`` of each other) when their points overlap by the ICP poses. A failed pair never enters
the graph; it stays listed under ``failed`` with its reason. Scans ICP could not place are left out.
"""

import argparse
import logging

from scanflow import se3
from scanflow.files import read_json, read_poses, write_json
from scanflow.pairgraph import close_pairs, ordered, overlap_fraction
from scanflow.reduced_copies import read_reduced
from scanflow.stage import main


def graph(reduced: list[str], scan_ids: list[str], icp_poses: str, icp_pairs: str, params: dict, explicit: list,
          out_graph: str) -> None:  # fmt: skip
    log = logging.getLogger("scanflow.graph")
    order = {s: k for k, s in enumerate(scan_ids)}
    poses = read_poses(icp_poses)
    records = read_json(icp_pairs)["pairs"]
    # A pair ICP registered between scans it could not place (no chain of registered pairs from the
    # reference reaches them) has no initial poses for the global optimisation: kept out, with why.
    registered = [r for r in records if r["status"] == "registered"]
    edges = [{"pair": r["pair"], "kind": r["kind"], "source": "icp", "overlap": r["overlap"]}
             for r in registered if all(s in poses for s in r["pair"])]  # fmt: skip
    failed = [[r["pair"][0], r["pair"][1], r["reason"]] for r in records if r["status"] == "failed"]
    for r in registered:
        unplaced = [s for s in r["pair"] if s not in poses]
        if unplaced:
            failed.append([r["pair"][0], r["pair"][1], f"registered, but ICP placed no pose for {' and '.join(unplaced)} "
                           "(no registered chain from the reference scan reaches it)"])  # fmt: skip
    seen = {tuple(e["pair"]) for e in edges} | {tuple(f[:2]) for f in failed}
    wanted = [(ordered(p, order), "config") for p in explicit]
    if params["loops"]:
        wanted += [(p, "loop") for p in close_pairs(poses, scan_ids, params["max_distance_m"])]
    points = {}
    for (a, b), kind in wanted:
        if (a, b) in seen or a not in poses or b not in poses:
            continue
        seen.add((a, b))
        for s in (a, b):
            if s not in points:
                points[s] = read_reduced(reduced[order[s]], "graph", {"graph_voxel_m": params["voxel_m"]})
        share = overlap_fraction(points[a], points[b], se3.inverse(poses[a]) @ poses[b], params["tolerance_m"])
        if share >= params["min_overlap"]:
            edges.append({"pair": [a, b], "kind": kind, "source": "icp poses", "overlap": round(share, 4)})
        elif kind == "config":
            failed.append([a, b, f"overlap {share:.1%} by the ICP poses below min_overlap {params['min_overlap']:.0%}"])
    kinds = {}
    for e in edges:
        kinds[e["kind"]] = kinds.get(e["kind"], 0) + 1
    log.info("graph: %d scans, %d edges (%s), %d failed pairs kept out", len(poses), len(edges),
             ", ".join(f"{n} {k}" for k, n in kinds.items()), len(failed))  # fmt: skip
    write_json(out_graph, {"scans": [s for s in scan_ids if s in poses], "edges": edges, "failed": failed,
                           "parameters": params})  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/graph.py", description=__doc__.splitlines()[0])
    p.add_argument("--reduced", nargs="+", required=True, help="results/<site>/reduced/<scan>.npz, campaign order")
    p.add_argument("--scan-ids", nargs="+", required=True)
    p.add_argument("--icp-poses", required=True)
    p.add_argument("--icp-pairs", required=True, help="registration/icp.json")
    p.add_argument("--params", required=True, help="JSON file: the stages.graph section")
    p.add_argument("--explicit", help="JSON file: the stages.pairs.explicit list")
    p.add_argument("--out-graph", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    kwargs["params"] = read_json(kwargs["params"])
    kwargs["explicit"] = read_json(kwargs["explicit"]) if kwargs["explicit"] else []
    return kwargs


def _from_snakemake(smk) -> dict:
    return dict(reduced=list(smk.input.reduced), scan_ids=list(smk.params.scan_ids), icp_poses=smk.input.poses,
                icp_pairs=smk.input.pairs, params=dict(smk.params.graph), explicit=list(smk.params.explicit),
                out_graph=smk.output.graph)  # fmt: skip


if __name__ == "__main__":
    main("graph", graph, build_parser, _from_cli, _from_snakemake, ("out_graph",), globals().get("snakemake"))
