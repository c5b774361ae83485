"""summary: gather the figures of every stage that ran into ``results/<site>/report/metrics.json``.

Each section is built from that stage's own small JSON files; a section is present when its stage ran
(CONTRACT.md lists the keys).
"""

import argparse
import logging

from scanflow.files import read_json, write_json
from scanflow.stage import main


def import_section(summaries: list[str]) -> dict:
    entries = [read_json(path) for path in summaries]
    return {"scans": len(entries), "points_total": int(sum(e["points"] for e in entries))}


SECTIONS = {"import": import_section}


def summarise(out_metrics: str, import_summaries: list[str] | None = None) -> None:
    sections = {"import": import_summaries}
    metrics = {name: SECTIONS[name](files) for name, files in sections.items() if files}
    logging.getLogger("scanflow.summary").info("metrics sections: %s", ", ".join(metrics) or "none")
    write_json(out_metrics, metrics)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/summary.py", description=__doc__.splitlines()[0])
    p.add_argument("--import-summaries", nargs="+", help="results/<site>/import/<scan>.json files")
    p.add_argument("--out-metrics", required=True, help="results/<site>/report/metrics.json")
    return p


def _from_snakemake(smk) -> dict:
    return dict(out_metrics=smk.output.metrics, import_summaries=list(smk.input.imports))


if __name__ == "__main__":
    main("summary", summarise, build_parser, None, _from_snakemake, ("out_metrics",), globals().get("snakemake"))
