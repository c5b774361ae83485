"""epoch: register a later campaign onto the earlier campaign it names (monitoring; scanflow.epoch).

Inputs: both campaigns' imported scans (results/<site>/import/<scan>.ply), global poses
(poses/global.json) and, for the coarse FBR step, panoramas (panoramas/<scan>/<projection>.npz); the
earlier campaign's are read from results/<earlier>/ and never recomputed. Parameters: stages.epoch
(config/schema/epoch.schema.yaml) and this site's stages.fbr.

Outputs: epoch/epoch.json (T_earlier_site, maps this site's frame into the earlier's; the coarse pair,
the ICP stages, residuals, the stable share, the covariance, the run without robust weights) and
epoch/stable.png (the later model from above: which parts the registration kept as stable).
"""

import argparse
import logging
from pathlib import Path

import numpy as np

from scanflow import epoch, fbr
from scanflow.files import atomic_path, read_json, write_json
from scanflow.stage import main

log = logging.getLogger("scanflow.epoch")


def campaign(site: str, poses_file: str, scans: list[str], scan_ids: list[str], panoramas: list[str] | None,
             projection: str) -> epoch.Campaign:  # fmt: skip
    """One campaign's registered scans (those with a global pose, in campaign order) and their panoramas."""
    clouds, poses = epoch.read_campaign(site, poses_file, scans, scan_ids)
    pano = dict(zip(scan_ids, panoramas)) if panoramas else {}

    def panorama(scan_id: str):  # the points are read already: the panorama's index refers to them
        xyz = clouds[scan_id]
        return fbr.load_panorama(Path(pano[scan_id]) / f"{projection}.npz", len(xyz)), xyz

    return epoch.Campaign(site, clouds, poses, panorama if pano else None)


def register_epoch(site: str, earlier: str, scans: list[str], scan_ids: list[str], poses: str,
                   earlier_scans: list[str], earlier_scan_ids: list[str], earlier_poses: str, params: dict,
                   fbr_params: dict, out_report: str, out_picture: str, panoramas: list[str] | None = None,
                   earlier_panoramas: list[str] | None = None) -> None:  # fmt: skip
    fbr_p = fbr.check_params(fbr_params, list(scan_ids), "stages.fbr")
    projection = fbr_p["projection"] if fbr_p["projection"] != "grid" else "equirectangular"
    older = campaign(earlier, earlier_poses, earlier_scans, earlier_scan_ids, earlier_panoramas, projection)
    later = campaign(site, poses, scans, scan_ids, panoramas, projection)
    report, arrays = epoch.register(older, later, params, fbr_p)
    write_json(out_report, report)
    draw_stable(out_picture, arrays, report, site, earlier)


def draw_stable(path: str, arrays: dict, report: dict, site: str, earlier: str) -> None:
    """The later model from above in the earlier frame: stable points grey, points the robust kernel gave
    no weight orange (what changed), points with no earlier point within reach blue (new, or what the
    earlier campaign did not see)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xyz, w, r = arrays["xyz"], arrays["weight"], arrays["residual_m"]
    order = np.argsort(xyz[:, 2], kind="stable")  # higher points drawn last, as seen from above
    xyz, w, r = xyz[order], w[order], r[order]
    fig, ax = plt.subplots(figsize=(10, 8), dpi=120)
    # Stable first: the floor and the vaults would hide what matters, which is drawn over them.
    groups = [(w > 0, "0.6", "stable (weighted)"),
              (~np.isfinite(r), "tab:blue", "no earlier point within reach (new, or unseen before)"),
              (np.isfinite(r) & (w == 0), "tab:orange", "given no weight (changed)")]  # fmt: skip
    for mask, colour, label in groups:
        share = np.count_nonzero(mask) / max(len(mask), 1)
        ax.scatter(xyz[mask, 0], xyz[mask, 1], s=0.3, c=colour, lw=0, rasterized=True, label=f"{label}: {share:.1%}")
    ax.set_aspect("equal")
    ax.set_xlabel(f"x (m, {earlier}'s site frame)")
    ax.set_ylabel("y (m)")
    sigma = report["residual_m"]["weighted_sigma"]
    ax.set_title(f"{site} registered onto {earlier}: {report['stable_fraction']:.1%} stable, residual sigma "
                 f"{1000 * sigma:.2f} mm; without robust weights {1000 * report['without_robust_weights']['difference']['trans_m']:.2f} mm away")  # fmt: skip
    ax.legend(loc="upper right", markerscale=20, fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/epoch.py", description=__doc__.splitlines()[0])
    p.add_argument("--site", required=True, help="this (later) campaign's site id")
    p.add_argument("--earlier", required=True, help="the earlier campaign's site id")
    p.add_argument("--scans", nargs="+", required=True, help="this campaign's imported scans")
    p.add_argument("--scan-ids", nargs="+", required=True)
    p.add_argument("--poses", required=True, help="results/<site>/poses/global.json")
    p.add_argument("--panoramas", nargs="+", help="results/<site>/panoramas/<scan> folders, one per scan")
    p.add_argument("--earlier-scans", nargs="+", required=True, help="results/<earlier>/import/<scan>.ply")
    p.add_argument("--earlier-scan-ids", nargs="+", required=True)
    p.add_argument("--earlier-poses", required=True, help="results/<earlier>/poses/global.json")
    p.add_argument("--earlier-panoramas", nargs="+", help="results/<earlier>/panoramas/<scan> folders")
    p.add_argument("--params", help="JSON of stages.epoch (default: the schema's defaults)")
    p.add_argument("--fbr-params", help="JSON of stages.fbr (default: the schema's defaults)")
    p.add_argument("--out-report", required=True, help="results/<site>/epoch/epoch.json")
    p.add_argument("--out-picture", required=True, help="results/<site>/epoch/stable.png")
    return p


def _from_cli(args: dict) -> dict:
    from scanflow.config import stage_section

    args["params"] = stage_section("epoch", read_json(args["params"]) if args.get("params") else {}, args.get("params") or "--params")
    args["fbr_params"] = read_json(args["fbr_params"]) if args.get("fbr_params") else {}
    return args


def _from_snakemake(smk) -> dict:
    inp = smk.input
    return dict(
        site=smk.params.site, earlier=smk.params.earlier, scans=list(inp.scans), scan_ids=list(smk.params.scan_ids),
        poses=str(inp.poses), panoramas=list(inp.panoramas) or None, earlier_scans=list(inp.earlier_scans),
        earlier_scan_ids=list(smk.params.earlier_scan_ids), earlier_poses=str(inp.earlier_poses),
        earlier_panoramas=list(inp.earlier_panoramas) or None, params=dict(smk.params.params),
        fbr_params=dict(smk.params.fbr), out_report=str(smk.output.report), out_picture=str(smk.output.picture),
    )  # fmt: skip


if __name__ == "__main__":
    main("epoch", register_epoch, build_parser, _from_cli, _from_snakemake, ("out_report", "out_picture"),
         globals().get("snakemake"))  # fmt: skip
