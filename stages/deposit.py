"""deposit: the archive hand-off, a BagIt bag at results/<site>/deposit/ (docs/deposit.md).

data/ holds:
  raw/               every raw file the site config names (scans, pose files, logs, photos, calibration)
  model/             the registered model: <site>.laz (merged, coloured, CRS), the same as
                     <site>.copc.laz (COPC, for streaming viewers) and <site>.e57 (scans in their own
                     frames with poses, plus the photos)
  matrices/, frames/ T_site_scan per scan as text and as 3DTK .frames/.pose
  report/            index.html, floorplan.png/.svg, metrics.json, export.json
  change/            a later campaign's comparison with the earlier one it names: change.json,
                     change.laz (core points with distance, level of detection, significance),
                     change_map.png, and the epoch registration (epoch.json, stable.png)
  config/<site>.yaml the site config the run used
  metadata/          ADS laser-scanning metadata (ads.json, ads.txt)
  viewer/            the static web viewer (a seeded subset of the merged model)
  ro-crate-metadata.json  provenance: every job that made the payload (Snakemake's records), its
                     parameters, its inputs' and outputs' SHA-256, the software versions
The bag is validated after it is built; a bag that does not validate is not left in place.
"""

import argparse
import datetime
import json
import logging
import shutil
from pathlib import Path

import numpy as np

from scanflow import archive_metadata, provenance
from scanflow import floorplan as fp
from scanflow.deposit import build_bag, source_roots, validate_bag
from scanflow.files import read_json, read_poses
from scanflow.stage import main
from scanflow.viewer import write_viewer

log = logging.getLogger("scanflow.deposit")

# The config section of each rule whose name differs from it (the others are named alike).
RULE_SECTIONS = {"import_scan": "import", "import_calibration": "import", "global_registration": "global"}
# The workflow's own files, deposited so that the run can be repeated from the bag alone.
WORKFLOW_FILES = ("Snakefile", "Containerfile", "pyproject.toml", "requirements.lock", "viewer/package.json",
                  "viewer/package-lock.json")
WORKFLOW_FOLDERS = ("stages", "scanflow", "drivers", "simulator", "envs", "config/schema", "profiles", "viewer/template")


def workflow_entries(basedir: Path) -> list[tuple[str, str]]:
    """(source, dest) of the workflow code, caches left out. Sources are named relative to the working
    directory where the workflow lives there (as Snakemake names its Snakefile, so that the crate links
    the two), else absolute."""
    basedir = Path(basedir).resolve()
    here = Path.cwd().resolve()
    prefix = basedir.relative_to(here).as_posix() + "/" if basedir.is_relative_to(here) else f"{basedir}/"
    prefix = "" if prefix == "./" else prefix
    names = [name for name in WORKFLOW_FILES if (basedir / name).is_file()]
    for folder in WORKFLOW_FOLDERS:
        for f in sorted((basedir / folder).rglob("*")):
            if f.is_file() and "__pycache__" not in f.parts and f.suffix != ".pyc":
                names.append(f.relative_to(basedir).as_posix())
    return [(prefix + name, f"workflow/{name}") for name in names]


def registration_method(config: dict, metrics: dict) -> str:
    """The registration method in words, from the config that ran and the figures it gave."""
    stages = config["stages"]
    icp, glob = stages["icp"], stages["global"]
    reg = metrics.get("registration") or {}
    if not icp.get("enabled", True) or not reg:
        return "Not registered by scanflow: the scan poses are the priors the raw data or the config gave."
    starts = {
        "fbr": "feature-based registration (SIFT features on the scans' reflectance panoramas, ratio-test matching, "
               "RANSAC over 3-point triangles with Horn's closed-form solution)",
        "odometry": "wheel odometry improved with the IMU's yaw",
        "tracking": "the external tracking system, calibrated to the scanner from reflective markers",
        "prior": "the poses the raw data gave",
    }  # fmt: skip
    pairs = reg.get("pairs", {})
    text = (f"Scans were registered pairwise, each scan to the one before it, with ICP ({icp['method'].replace('_', '-')}, "
            f"closest points within {icp['max_pair_distance_m']} m), starting from {starts.get(icp['initial'], icp['initial'])}")
    if icp.get("fallback"):
        text += f"; pairs that could not start from it started from {', '.join(icp['fallback'])}"
    text += (f". {pairs.get('registered', '?')} of {pairs.get('total', '?')} pairs registered"
             + (f"; failed: {'; '.join(f'{a}-{b} ({why})' for a, b, why in pairs.get('failed', []))}" if pairs.get('failed') else "")
             + ". All poses were then optimised together over the graph of overlapping scan pairs (globally consistent "
             f"registration after Borrmann et al. 2008, {glob['measurement'].replace('_', '-')} measurements), so that "
             "pairwise errors do not add up")  # fmt: skip
    if reg.get("global_rms_m") is not None:
        text += f"; global RMS point-pair distance {reg['global_rms_m'] * 1000:.1f} mm"
    return text + "."


def viewer_points(laz: str, max_points: int, seed: int):
    """A seeded subset of the merged model, read in chunks; photo colour, or reflectance grey."""
    import laspy

    with laspy.open(laz) as f:
        total = f.header.point_count
        keep = np.sort(np.random.default_rng(seed).choice(total, size=min(max_points, total), replace=False))
        xyz, rgb, start = [], [], 0
        for chunk in f.chunk_iterator(1_000_000):
            n = len(chunk)
            sel = keep[(keep >= start) & (keep < start + n)] - start
            start += n
            if not len(sel):
                continue
            pts = chunk[sel]
            xyz.append(np.column_stack([pts.x, pts.y, pts.z]))
            colour = (np.column_stack([pts.red, pts.green, pts.blue]) // 257).astype(np.uint8)
            rgb.append(fp.point_colours(colour, np.asarray(pts.coloured).astype(bool),
                                        np.asarray(pts["reflectance"]), len(sel)))  # fmt: skip
    return np.vstack(xyz), np.vstack(rgb)


def deposit(raw: list[str], raw_names: list[str], raw_root: str, model: list[str], matrices: str, frames: str,
            report: list[str], summaries: list[str], poses: str, config: dict, config_file: str, params: dict,
            results: str, workflow_dir: str, out_bag: str, change: list[str] | None = None) -> None:  # fmt: skip
    site = config["site"]
    metrics = read_json(next(p for p in report if p.endswith("metrics.json")))
    export_summary = read_json(next(p for p in report if p.endswith("export.json")))
    entries = [(path, f"raw/{name}") for path, name in zip(raw, raw_names)]
    entries += [(path, f"model/{Path(path).name}") for path in model]
    entries += [(matrices, "matrices"), (frames, "frames"), (config_file, f"config/{Path(config_file).name}")]
    entries += [(path, f"report/{Path(path).name}") for path in report]
    entries += [(path, f"change/{Path(path).name}") for path in change or []]
    code = workflow_entries(Path(workflow_dir))
    entries += code
    method = registration_method(config, metrics)
    scan_summaries = {s["scan_id"]: s for s in map(read_json, summaries)}
    ads = archive_metadata.ads_metadata(config, metrics, dict(export_summary, file=f"model/{site['id']}.laz",
                                        matrices={s: f"matrices/{s}.txt" for s in export_summary["per_scan"]}),
                                        method, scan_summaries=scan_summaries)  # fmt: skip
    generated = {
        "metadata/ads.json": (json.dumps(ads, indent=2, sort_keys=True) + "\n").encode(),
        "metadata/ads.txt": archive_metadata.render_text(ads).encode(),
    }
    viewer_dir = Path(out_bag).with_name(".viewer.part")
    xyz, rgb = viewer_points(next(p for p in model if p.endswith(".laz") and not p.endswith(".copc.laz")), params["viewer_max_points"], params["seed"])
    positions = {s: np.asarray(T, float)[:3, 3] for s, T in read_poses(poses).items()}
    shown = write_viewer(viewer_dir, xyz, rgb, title=site["name"], scan_positions=positions,
                         max_points=params["viewer_max_points"], seed=params["seed"])  # fmt: skip
    log.info("viewer: %d of the model's points", shown["points"])
    entries.append((str(viewer_dir), "viewer"))

    # the provenance of every job upstream of what the deposit holds
    made = [p for p in raw if _recorded(p)] + model + [matrices, frames] + report + list(change or [])
    jobs = provenance.job_records(made)
    # this job too: it has no Snakemake record while it runs; its result is the bag, its time is the bag's date
    jobs.append({
        "id": "deposit-0", "rule": "deposit", "job_hash": None, "outputs": [], "inputs": sorted(made), "logs": [],
        "params": [json.dumps(params, sort_keys=True)], "code": None, "shellcmd": None, "conda_env": None,
        "software_stack_hash": None, "container_img_url": None, "starttime": None, "endtime": None,
        "input_checksums": {}, "files": {}, "modified": [],
    })  # fmt: skip
    log.info("provenance: %d jobs of %d stages", len(jobs), len({j["rule"] for j in jobs}))
    stage_params = {}
    for rule in sorted({j["rule"] for j in jobs} | {"deposit"}):
        section = RULE_SECTIONS.get(rule, rule)
        if section in config["stages"]:
            stage_params[rule] = config["stages"][section]
    stage_params["deposit"] = params

    def crate(payload: dict) -> bytes:
        files = {dest: {"sha256": v["sha256"], "size": v["size"], "source": v.get("source")} for dest, v in payload.items()}
        return provenance.crate_bytes(provenance.ro_crate(jobs, files, site, stage_params,
                                                          provenance.software_versions(),
                                                          name=f"{site['name']}: scanflow deposit",
                                                          description=site.get("description") or None))  # fmt: skip

    generated["ro-crate-metadata.json"] = crate
    last_day = max((d["date"] for d in config["days"] if d.get("date")), default=None)
    bag_info = {
        "Source-Organization": site.get("organisation") or "not recorded",
        "Contact-Name": site.get("operator") or "not recorded",
        "External-Description": f"{site['name']}: registered, coloured laser-scanning model with raw data, "
                                "matrices, report and provenance (scanflow)",
        "External-Identifier": site["id"],
        "Bagging-Date": datetime.date.today().isoformat(),  # the one date of the bag: when it was made
    }
    if last_day:
        bag_info["Date-Of-Last-Survey"] = last_day
    try:
        roots = source_roots(results, raw_root, config_file, [source for source, _ in code])
        counts = build_bag(out_bag, entries, generated, bag_info, allowed_roots=roots)
    finally:
        shutil.rmtree(viewer_dir, ignore_errors=True)
    validate_bag(out_bag)
    log.info("deposit %s: %d payload files, %.1f MB, valid", out_bag, counts["files"], counts["bytes"] / 1e6)


def _recorded(path: str) -> bool:
    return provenance.read_record(path) is not None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/deposit.py", description=__doc__.splitlines()[0])
    p.add_argument("--site-config", required=True)
    p.add_argument("--out", required=True, help="results/<site>/deposit")
    return p


def _from_cli(a: dict) -> dict:
    raise SystemExit("stages/deposit.py runs under Snakemake (it reads Snakemake's job records for the provenance): "
                     "make run SITE=<site> ARGS=results/<site>/deposit")  # fmt: skip


def _from_snakemake(smk) -> dict:
    i = smk.input
    return dict(
        raw=list(i.raw), raw_names=list(smk.params.raw_names), raw_root=smk.params.raw_root, model=list(i.model),
        matrices=i.matrices, frames=i.frames, report=list(i.report), summaries=list(i.summaries), poses=i.poses,
        config=smk.config, config_file=smk.params.config_file, params=dict(smk.params.params),
        results=smk.params.results, workflow_dir=smk.params.workflow_dir, out_bag=smk.output.bag,
        change=list(i.change),
    )


if __name__ == "__main__":
    main("deposit", deposit, build_parser, _from_cli, _from_snakemake, ("out_bag",), globals().get("snakemake"))
