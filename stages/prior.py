"""prior: gather the pose priors that import found (or the config gave) into ``poses/prior.json``.

The file holds only the scans that have a prior, always including the reference scan (the first of
the campaign) that anchors them (CONTRACT.md). Priors without an anchor are left out, with a warning.
"""

import argparse
import logging

import numpy as np

from scanflow import se3
from scanflow.files import read_json, write_json
from scanflow.stage import main


def gather_priors(summaries: list[str], out_poses: str) -> None:
    """``summaries`` are the import JSONs in campaign order; the first is the reference scan."""
    log = logging.getLogger("scanflow.prior")
    entries = [read_json(path) for path in summaries]
    placed = {e["scan_id"]: e["pose_prior"]["T_site_scan"] for e in entries if e.get("pose_prior")}
    reference = entries[0]["scan_id"]
    if reference not in placed:
        if placed:
            log.warning(
                "reference scan %s has no prior: the priors of %s cannot be anchored and are left out",
                reference,
                ", ".join(sorted(placed)),
            )
        placed = {reference: se3.to_rows(np.eye(4))}
    log.info("prior poses for %d of %d scans (reference %s)", len(placed), len(entries), reference)
    write_json(out_poses, placed)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/prior.py", description=__doc__.splitlines()[0])
    p.add_argument("summaries", nargs="+", help="import summaries (results/<site>/import/<scan>.json), reference first")
    p.add_argument("--out-poses", required=True, help="results/<site>/poses/prior.json")
    return p


def _from_snakemake(smk) -> dict:
    return dict(summaries=list(smk.input.summaries), out_poses=smk.output.poses)


if __name__ == "__main__":
    main("prior", gather_priors, build_parser, None, _from_snakemake, ("out_poses",), globals().get("snakemake"))
