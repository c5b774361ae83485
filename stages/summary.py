"""summary: gather the figures of every stage that ran into ``results/<site>/report/metrics.json``.

Each section is built from that stage's own small JSON files; a section is present when its stage ran
(CONTRACT.md lists the keys).
"""

import argparse
import logging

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
) -> None:
    metrics = {}
    if import_summaries:
        metrics["import"] = import_section(import_summaries, photo_summaries or [], capture_summaries or [], log_summaries or [])
    if intrinsics:
        metrics["camera"] = camera_section(intrinsics, extrinsics or {})
    if colour_summaries:
        metrics["colour"] = colour_section(colour_summaries)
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
    )


if __name__ == "__main__":
    main("summary", summarise, build_parser, _from_cli, _from_snakemake, ("out_metrics",), globals().get("snakemake"))
