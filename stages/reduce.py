"""reduce: one scan's voxel-reduced copies for the campaign stages (``results/<site>/reduced/<scan>.npz``).

``global``: the global registration's reduction (``stages.global.voxel_m``, ``max_range_m``);
``graph``: the pair graph's overlap test (``stages.graph.voxel_m``). See scanflow/reduced_copies.py.
"""

import argparse
import logging

from scanflow.reduced_copies import reduce_scan, write_reduced
from scanflow.scanfile import read_scan
from scanflow.stage import main


def reduce(scan: str, scan_id: str, global_voxel_m: float, global_max_range_m, graph_voxel_m: float, out: str) -> None:
    log = logging.getLogger("scanflow.reduce")
    xyz = read_scan(scan).validated(scan).xyz  # empty scan, NaN coordinates: named
    copies = reduce_scan(xyz, float(global_voxel_m), global_max_range_m, float(graph_voxel_m))
    params = {"global_voxel_m": global_voxel_m, "global_max_range_m": global_max_range_m, "graph_voxel_m": graph_voxel_m}
    write_reduced(out, scan_id, copies, params, len(xyz))
    log.info("%s: %d points -> global %d, graph %d", scan_id, len(xyz), len(copies["global"]), len(copies["graph"]))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/reduce.py", description=__doc__.splitlines()[0])
    p.add_argument("--scan", required=True, help="results/<site>/import/<scan>.ply")
    p.add_argument("--scan-id", required=True)
    p.add_argument("--global-voxel-m", type=float, required=True)
    p.add_argument("--global-max-range-m", type=float, default=None)
    p.add_argument("--graph-voxel-m", type=float, required=True)
    p.add_argument("--out", required=True, help="results/<site>/reduced/<scan>.npz")
    return p


def _from_snakemake(smk) -> dict:
    return dict(scan=smk.input.scan, scan_id=smk.wildcards.scan, global_voxel_m=smk.params.global_voxel_m,
                global_max_range_m=smk.params.global_max_range_m, graph_voxel_m=smk.params.graph_voxel_m,
                out=smk.output.reduced)  # fmt: skip


if __name__ == "__main__":
    main("reduce", reduce, build_parser, None, _from_snakemake, ("out",), globals().get("snakemake"))
