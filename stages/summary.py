"""summary: gather the figures of every stage that ran into ``results/<site>/report/metrics.json``.

Each section is built from that stage's own small JSON files; a section is present when its stage ran
(CONTRACT.md lists the keys).
"""

import argparse
import logging

import numpy as np

from scanflow.files import read_json, write_json
from scanflow.stage import day_files, main


def import_section(scans: list[str], photos: list[str], captures: list[str], logs: list[str]) -> dict:
    """CONTRACT.md's {scans, points_total}, plus what else import listed."""
    entries = [read_json(path) for path in scans]
    section = {"scans": len(entries), "points_total": int(sum(e["points"] for e in entries))}
    if photos:
        section["photos"] = int(sum(read_json(p)["count"] for p in photos))
    if captures:
        section["calibration_captures"] = len(captures)
    if logs:
        section["logs"] = int(sum(len(read_json(p)["logs"]) for p in logs))
    return section


def camera_section(intrinsics: str, extrinsics: dict[str, str]) -> dict:
    """CONTRACT.md: {intrinsics_rms_px, intrinsics: {model, fx, fy, cx, cy, dist}, days: {...}}."""
    cam = read_json(intrinsics)
    section = {
        "intrinsics_rms_px": cam.get("rms_px"),
        "intrinsics": {k: cam[k] for k in ("model", "fx", "fy", "cx", "cy", "dist")},
        "days": {},
    }
    for day, path in sorted(extrinsics.items()):
        e = read_json(path)
        section["days"][day] = {"reprojection_px": e.get("reprojection_px"), "captures_used": e.get("captures_used")}
    return section


def colour_section(summaries: list[str]) -> dict:
    """CONTRACT.md: {points, coloured, hidden, seen_by_no_photo, stage_seconds, tests_per_second}, summed over scans."""
    entries = [read_json(p) for p in summaries]
    total = {k: int(sum(e[k] for e in entries)) for k in ("points", "coloured", "hidden", "seen_by_no_photo")}
    seconds = float(sum(e["stage_seconds"] for e in entries))
    visibility_s = float(sum(e.get("visibility_seconds", 0.0) for e in entries))
    tests = float(sum(e.get("tests", 0) for e in entries))
    return total | {"stage_seconds": seconds, "tests_per_second": tests / visibility_s if visibility_s else None}


def registration_section(icp: str, graph: str, global_report: str | None, fbr: str | None) -> dict:
    """CONTRACT.md: pairs {total, registered, failed}, fbr_inliers, global_rms_m, overlap_residual.

    A pair counts as failed when a stage tried it and it never entered the graph; its reason names
    every stage that failed it. ``registered`` counts the graph's edges (loop pairs included)."""
    g = read_json(graph)
    edges = {tuple(e["pair"]) for e in g["edges"]}
    reasons: dict[tuple, list[str]] = {}
    tried = set(edges)
    for stage, path in (("fbr", fbr), ("icp", icp)):
        if not path:
            continue
        for r in read_json(path)["pairs"]:
            tried.add(tuple(r["pair"]))
            if r["status"] == "failed":
                reasons.setdefault(tuple(r["pair"]), []).append(f"{stage}: {r['reason']}")
    for a, b, reason in g["failed"]:
        tried.add((a, b))
        why = reasons.setdefault((a, b), [])
        if not why:  # the graph stage repeats the ICP failures; only its own (explicit pairs) are new
            why.append(f"graph: {reason}")
    failed = [[a, b, "; ".join(why)] for (a, b), why in reasons.items() if (a, b) not in edges]
    out = {"pairs": {"total": len(tried), "registered": len(edges), "failed": sorted(failed)}}
    if fbr:
        inliers = [r["inliers"] for r in read_json(fbr)["pairs"] if r["status"] == "registered"]
        out["fbr_inliers"] = {"min": int(min(inliers)) if inliers else None,
                              "median": float(np.median(inliers)) if inliers else None}  # fmt: skip
    if global_report:
        out["global_rms_m"] = read_json(global_report)["global_rms_m"]
    out["overlap_residual"] = [
        {k: r[k] for k in ("pair", "kept_fraction", "mean_m", "difference_m") if k in r}
        for r in read_json(icp)["overlap_residual"] if "kept_fraction" in r
    ]  # fmt: skip
    return out


def tracking_section(calibration: str) -> dict:
    return {"residual_m": read_json(calibration)["residual_m"]}


def export_section(summary: str) -> dict:
    """CONTRACT.md: {points, scans, images} of the exported model."""
    data = read_json(summary)
    return {"points": int(data["points"]), "scans": int(data["scans"]), "images": int(data["images"])}


def change_section(report: str) -> dict:
    """CONTRACT.md: {earlier, core_points, significant_fraction, epoch_registration_rms_m}, and the level of
    detection, the kinds of core points and the registration sigma the change stage used."""
    data = read_json(report)
    keys = ("earlier", "core_points", "significant_fraction", "epoch_registration_rms_m", "kinds", "lod_m",
            "registration_sigma_m")  # fmt: skip
    return {k: data.get(k) for k in keys}


def summarise(
    out_metrics: str,
    import_summaries: list[str] | None = None,
    photo_summaries: list[str] | None = None,
    capture_summaries: list[str] | None = None,
    log_summaries: list[str] | None = None,
    intrinsics: str | None = None,
    extrinsics: dict[str, str] | None = None,
    colour_summaries: list[str] | None = None,
    evaluation: str | None = None,
    icp: str | None = None,
    graph: str | None = None,
    global_report: str | None = None,
    fbr: str | None = None,
    tracking: str | None = None,
    export: str | None = None,
    change: str | None = None,
) -> None:
    metrics = {}
    if import_summaries:
        metrics["import"] = import_section(import_summaries, photo_summaries or [], capture_summaries or [], log_summaries or [])
    if icp and graph:
        metrics["registration"] = registration_section(icp, graph, global_report, fbr)
    if tracking:
        metrics["tracking"] = tracking_section(tracking)
    if intrinsics:
        metrics["camera"] = camera_section(intrinsics, extrinsics or {})
    if colour_summaries:
        metrics["colour"] = colour_section(colour_summaries)
    if export:
        metrics["export"] = export_section(export)
    if change:
        metrics["change"] = change_section(change)
    if evaluation:
        metrics["evaluation"] = read_json(evaluation)
    logging.getLogger("scanflow.summary").info("metrics sections: %s", ", ".join(metrics) or "none")
    write_json(out_metrics, metrics)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/summary.py", description=__doc__.splitlines()[0])
    p.add_argument("--import-summaries", nargs="+", help="results/<site>/import/<scan>.json files")
    p.add_argument("--photo-summaries", nargs="*", help="results/<site>/import/photos/<id>.json files")
    p.add_argument("--capture-summaries", nargs="*", help="results/<site>/import/calibration/<id>.json files")
    p.add_argument("--log-summaries", nargs="*", help="results/<site>/import/logs/<day>.json files")
    p.add_argument("--intrinsics", help="results/<site>/camera/intrinsics.json")
    p.add_argument("--extrinsic", action="append", default=[], metavar="DAY=FILE", help="a day's camera/extrinsics/<day>.json")
    p.add_argument("--colour-summaries", nargs="*", help="results/<site>/colour/<scan>.json files")
    p.add_argument("--evaluation", help="results/<site>/evaluate/evaluation.json")
    p.add_argument("--icp", help="results/<site>/registration/icp.json")
    p.add_argument("--graph", help="results/<site>/registration/graph.json")
    p.add_argument("--global-report", help="results/<site>/registration/global.json")
    p.add_argument("--fbr", help="results/<site>/registration/fbr.json")
    p.add_argument("--tracking", help="results/<site>/tracking/calibration.json")
    p.add_argument("--export", help="results/<site>/export/export.json")
    p.add_argument("--change", help="results/<site>/change/change.json")
    p.add_argument("--out-metrics", required=True, help="results/<site>/report/metrics.json")
    return p


def _from_cli(kwargs: dict) -> dict:
    kwargs["extrinsics"] = day_files(kwargs.pop("extrinsic"))
    return kwargs


def _from_snakemake(smk) -> dict:
    i = smk.input
    return dict(
        out_metrics=smk.output.metrics,
        import_summaries=list(i.imports),
        photo_summaries=list(i.photos),
        capture_summaries=list(i.captures),
        log_summaries=list(i.logs),
        intrinsics=i.get("intrinsics"),
        extrinsics=dict(zip(getattr(smk.params, "extrinsic_days", []), i.get("extrinsics", []))),
        colour_summaries=list(i.get("colour", [])),
        evaluation=i.get("evaluation"),
        icp=i.get("icp"),
        graph=i.get("graph"),
        global_report=i.get("global_report"),
        fbr=i.get("fbr"),
        tracking=i.get("tracking"),
        export=i.get("export"),
        change=i.get("change"),
    )


if __name__ == "__main__":
    main("summary", summarise, build_parser, _from_cli, _from_snakemake, ("out_metrics",), globals().get("snakemake"))
