"""change: what changed between the earlier campaign and this one (M3C2 by py4dgeo; scanflow.change).

Inputs: both campaigns' imported scans, global poses and pose covariances (poses/global.json,
poses/global_covariance.json; the earlier's from results/<earlier>/, read and never recomputed) and the
epoch registration (epoch/epoch.json: T_earlier_site and its covariance). Parameters: stages.change
(config/schema/change.schema.yaml).

Outputs, in the earlier campaign's site frame (docs/change.md tells how to read them):
  change/change.json   the summary (CONTRACT.md: earlier, T_earlier_site, core_points,
                       significant_fraction, ...), the walls of the map, the parameters
  change/change.laz    the core points with extra dimensions distance_m, lod_m, significant, kind
                       (0 compared, 1 gone, 2 new, 3 not comparable), normal_x/y/z, registration_sigma_m
  change/change_map.png  the top view and each wall unrolled, on a diverging colour scale
"""

import argparse
import logging

import numpy as np

from scanflow import change, se3
from scanflow.change_map import draw_change_map
from scanflow.errors import ScanflowError
from scanflow.epoch import read_campaign
from scanflow.files import read_json, write_json
from scanflow.stage import main

log = logging.getLogger("scanflow.change")

def read_epoch(site: str, poses: str, covariance: str, scans: list[str], scan_ids: list[str],
               T: np.ndarray | None = None) -> change.Epoch:  # fmt: skip
    """A campaign's registered scans, their poses moved by ``T`` (into the earlier site frame)."""
    clouds, P = read_campaign(site, poses, scans, scan_ids)
    C = read_json(covariance)
    if not isinstance(C, dict):
        raise ScanflowError(covariance, None, "expected {scan id: 6x6}")
    cov = {}
    for s in (s for s in clouds if s in C):
        M = np.asarray(C[s], dtype=float)
        if M.shape != (6, 6) or not np.all(np.isfinite(M)):
            raise ScanflowError(covariance, s, f"expected a finite 6x6 matrix, got shape {M.shape}")
        cov[s] = M
    return change.Epoch(clouds, {s: P[s] if T is None else T @ P[s] for s in clouds}, cov)


def detect_change(site: str, earlier: str, epoch_report: str, scans: list[str], scan_ids: list[str], poses: str,
                  covariance: str, earlier_scans: list[str], earlier_scan_ids: list[str], earlier_poses: str,
                  earlier_covariance: str, params: dict, out_report: str, out_laz: str, out_map: str) -> None:  # fmt: skip
    report = read_json(epoch_report)
    if not isinstance(report, dict) or report.get("earlier") != earlier:
        raise ScanflowError(epoch_report, "earlier", f"the epoch registration is not onto {earlier!r}")
    try:
        T = se3.from_rows(report["T_earlier_site"], where="T_earlier_site")
        C_epoch = np.asarray(report["covariance"], dtype=float).reshape(6, 6)
    except (KeyError, ValueError, TypeError) as e:
        raise ScanflowError(epoch_report, "T_earlier_site / covariance", str(e)) from None
    older = read_epoch(earlier, earlier_poses, earlier_covariance, earlier_scans, earlier_scan_ids)
    later = read_epoch(site, poses, covariance, scans, scan_ids, T)
    result = change.detect(older, later, T, C_epoch, params)
    summary = result.summary()
    log.info("%d core points: %.2f %% significant (%s); level of detection median %.2f mm", len(result),
             100 * summary["significant_fraction"], ", ".join(f"{v} {k}" for k, v in summary["kinds"].items()),
             1000 * (summary["lod_m"]["median"] or float("nan")))  # fmt: skip
    change.write_laz(out_laz, result)
    positions = np.array([P[:2, 3] for P in later.poses.values()])
    walls = draw_change_map(out_map, result.xyz, result.normal, result.distance_m, result.lod_m, result.significant,
                            result.kind, limit_m=params["colour_limit_m"], scan_positions=positions,
                            title=f"{site} against {earlier}: M3C2 distances at {len(result)} core points, "
                                  f"{summary['significant_fraction']:.1%} significant")  # fmt: skip
    write_json(out_report, {
        "earlier": earlier,
        "T_earlier_site": se3.to_rows(T),
        **summary,
        "epoch_registration_rms_m": report.get("residual_m", {}).get("rms_stable"),
        "walls": walls,
        "frame": f"{earlier}'s site frame",
        "params": params,
    })  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/change.py", description=__doc__.splitlines()[0])
    p.add_argument("--site", required=True)
    p.add_argument("--earlier", required=True)
    p.add_argument("--epoch", required=True, help="results/<site>/epoch/epoch.json")
    p.add_argument("--scans", nargs="+", required=True)
    p.add_argument("--scan-ids", nargs="+", required=True)
    p.add_argument("--poses", required=True, help="results/<site>/poses/global.json")
    p.add_argument("--covariance", required=True, help="results/<site>/poses/global_covariance.json")
    p.add_argument("--earlier-scans", nargs="+", required=True)
    p.add_argument("--earlier-scan-ids", nargs="+", required=True)
    p.add_argument("--earlier-poses", required=True)
    p.add_argument("--earlier-covariance", required=True)
    p.add_argument("--params", help="JSON of stages.change (default: the schema's defaults)")
    p.add_argument("--out-report", required=True, help="results/<site>/change/change.json")
    p.add_argument("--out-laz", required=True, help="results/<site>/change/change.laz")
    p.add_argument("--out-map", required=True, help="results/<site>/change/change_map.png")
    return p


def _from_cli(args: dict) -> dict:
    from scanflow.config import stage_section

    args["params"] = stage_section("change", read_json(args["params"]) if args.get("params") else {}, args.get("params") or "--params")
    args["epoch_report"] = args.pop("epoch")
    return args


def _from_snakemake(smk) -> dict:
    inp = smk.input
    return dict(
        site=smk.params.site, earlier=smk.params.earlier, epoch_report=str(inp.epoch), scans=list(inp.scans),
        scan_ids=list(smk.params.scan_ids), poses=str(inp.poses), covariance=str(inp.covariance),
        earlier_scans=list(inp.earlier_scans), earlier_scan_ids=list(smk.params.earlier_scan_ids),
        earlier_poses=str(inp.earlier_poses), earlier_covariance=str(inp.earlier_covariance),
        params=dict(smk.params.params), out_report=str(smk.output.report), out_laz=str(smk.output.laz),
        out_map=str(smk.output.map),
    )  # fmt: skip


if __name__ == "__main__":
    main("change", detect_change, build_parser, _from_cli, _from_snakemake, ("out_report", "out_laz", "out_map"),
         globals().get("snakemake"))  # fmt: skip
