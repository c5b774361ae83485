"""summary: gather the figures of every stage that ran into ``results/<site>/report/metrics.json``.

Each section is built from that stage's own small JSON files; a section is present when its stage ran
(CONTRACT.md lists the keys).
"""

import argparse
import logging

from scanflow.files import read_json, write_json
from scanflow.stage import main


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


def summarise(
    out_metrics: str,
    import_summaries: list[str] | None = None,
    photo_summaries: list[str] | None = None,
    capture_summaries: list[str] | None = None,
    log_summaries: list[str] | None = None,
) -> None:
    metrics = {}
    if import_summaries:
        metrics["import"] = import_section(import_summaries, photo_summaries or [], capture_summaries or [], log_summaries or [])
    logging.getLogger("scanflow.summary").info("metrics sections: %s", ", ".join(metrics) or "none")
    write_json(out_metrics, metrics)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/summary.py", description=__doc__.splitlines()[0])
    p.add_argument("--import-summaries", nargs="+", help="results/<site>/import/<scan>.json files")
    p.add_argument("--photo-summaries", nargs="*", help="results/<site>/import/photos/<id>.json files")
    p.add_argument("--capture-summaries", nargs="*", help="results/<site>/import/calibration/<id>.json files")
    p.add_argument("--log-summaries", nargs="*", help="results/<site>/import/logs/<day>.json files")
    p.add_argument("--out-metrics", required=True, help="results/<site>/report/metrics.json")
    return p


def _from_snakemake(smk) -> dict:
    return dict(
        out_metrics=smk.output.metrics,
        import_summaries=list(smk.input.imports),
        photo_summaries=list(smk.input.photos),
        capture_summaries=list(smk.input.captures),
        log_summaries=list(smk.input.logs),
    )


if __name__ == "__main__":
    main("summary", summarise, build_parser, None, _from_snakemake, ("out_metrics",), globals().get("snakemake"))
