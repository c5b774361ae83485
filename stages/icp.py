"""icp: sequential scan matching, scan n against scan n-1 (scanflow.icp), from the site's initial poses.

The initial relative pose of a pair comes from the chosen pose source (odometry, tracking, fbr or the
prior), so each pair starts where that source put it. Where a sequential pair cannot be registered, the
scan is matched along the other pairs the initial source registered (FBR's reconnections), so a failed
pair never breaks the chain silently: it is listed with its reason, and scans that no registered pair
reaches are left out of ``poses/icp.json`` with a warning.

Also writes the overlap residual of every sequential pair (3DTK's judgement of a solution,
shared/data/3dtk_dat/REFERENCE_slam6d.md) for the ICP poses, the initial poses and any reference
solution the config names, with the differences.
"""

import argparse
import logging

import numpy as np

from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.files import read_json, read_poses, write_json, write_poses
from scanflow.icp import IcpParams, overlap_residuals, preprocess, register_pair
from scanflow.pairgraph import chain_poses, sequential_pairs
from scanflow.scan_store import ScanStore
from scanflow.stage import main


CLOUD_CACHE = 8  # reduced clouds kept (a few MB each): sequential pairs need two, reconnections a few more


def _cm(value) -> str:
    return "-" if value is None else f"{100 * value:.2f} cm"


def pairs_to_register(scan_ids: list[str], initial_pairs: str | None) -> list[dict]:
    """Sequential pairs, then the non-sequential pairs the initial source registered (e.g. FBR's)."""
    pairs = [{"pair": list(p), "kind": "sequential"} for p in sequential_pairs(scan_ids)]
    if initial_pairs:
        seen = {tuple(p["pair"]) for p in pairs}
        for record in read_json(initial_pairs)["pairs"]:
            if record["status"] == "registered" and tuple(record["pair"]) not in seen:
                pairs.append({"pair": list(record["pair"]), "kind": record.get("kind", "other")})
    return pairs


def coarse_to_fine(a, b, start, params: IcpParams, schedule: list[float]):
    """ICP at each distance of ``schedule`` (coarse first), then at the final ``max_pair_distance_m``: a
    rough start (odometry) first moves by decimetres, the last pass keeps pairs below the thinnest wall."""
    import dataclasses

    T = start
    for d in schedule:
        step = register_pair(a, b, T, dataclasses.replace(params, max_pair_distance_m=d, min_overlap=0.0))
        if step.T_a_b is None:
            return step
        T = step.T_a_b
    return register_pair(a, b, T, params)


def icp(scans: list[str], scan_ids: list[str], initial: str, initial_source: str, params: dict,
        out_poses: str, out_pairs: str, initial_pairs: str | None = None,
        fallback: dict[str, str] | None = None) -> None:  # fmt: skip
    """``fallback``: source name -> pose file, tried in order for a pair the initial source cannot start
    (a scan it did not place), with the coarse-to-fine schedule ``fallback_schedule_m``."""
    log = logging.getLogger("scanflow.icp")
    fallback_poses = {name: read_poses(path) for name, path in (fallback or {}).items()}
    schedule = list(params.get("fallback_schedule_m", []))
    residual = params.get("residual", {"max_range_m": 5.0, "max_distance_m": 0.25})
    compare = params.get("compare_with")
    relative = params.get("initial_relative", True)
    try:
        icp_params = IcpParams.from_dict({k: v for k, v in params.items() if k not in ("residual", "compare_with", "initial", "enabled", "initial_relative", "fallback", "fallback_schedule_m", "reconnect_candidates")})
    except (TypeError, ValueError) as e:
        raise ScanflowError(None, "stages.icp", str(e)) from None
    init = read_poses(initial)
    reference = scan_ids[0]
    if reference not in init:
        raise ScanflowError(initial, reference, "the initial poses do not hold the reference scan")
    # A pair at a time, not the campaign: sequential pairs share a scan, so two in memory read each once.
    store = ScanStore(dict(zip(scan_ids, scans)), capacity=2)
    xyz = store.xyz
    clouds: dict = {}  # scan -> its reduced cloud (about 100 000 points): reduced once for both its pairs

    def cloud(s: str):
        if s not in clouds:
            if len(clouds) >= CLOUD_CACHE:
                clouds.pop(next(iter(clouds)))
            clouds[s] = preprocess(xyz(s), icp_params)
        return clouds[s]
    records = []
    order = {s: k for k, s in enumerate(scan_ids)}
    placed = {reference: init[reference]}  # ICP poses so far, for absolute starts
    todo = pairs_to_register(scan_ids, initial_pairs)
    for k, item in enumerate(todo):
        a, b = item["pair"]
        source = next((n for n, P in [(initial_source, init)] + list(fallback_poses.items()) if a in P and b in P), None)
        if source is None:
            missing = [s for s in (a, b) if s not in init]
            record = item | {"status": "failed", "start": None,
                             "reason": f"no initial pose for {', '.join(missing)} in {initial_source}"
                             + (f" or {', '.join(fallback_poses)}" if fallback_poses else "")}  # fmt: skip
        elif source == initial_source:
            # relative: the previous scan's correction carries over to the next (3DTK's sequential ICP);
            # absolute: each scan starts at its own initial pose (turntable angles do not accumulate errors)
            start = placed[a] if not relative and a in placed else init[a]
            result = register_pair(cloud(a), cloud(b), se3.inverse(start) @ init[b], icp_params)
            record = item | {"start": source} | result.record()
        else:
            P = fallback_poses[source]
            result = coarse_to_fine(cloud(a), cloud(b), se3.inverse(P[a]) @ P[b], icp_params, schedule)
            record = item | {"start": source} | result.record()
        if record["status"] == "registered" and b not in placed and a in placed:
            placed[b] = placed[a] @ result.T_a_b
        records.append(record)
        log.info("pair %d/%d %s-%s (%s, from %s): %s%s", k + 1, len(todo), a, b, item["kind"], record["start"], record["status"],
                 f", overlap {record['overlap']:.1%}, rms {record['rms_m'] * 100:.2f} cm, {record['seconds']:.2f} s"
                 if "overlap" in record else f": {record['reason']}")  # fmt: skip
    registered = [r for r in records if r["status"] == "registered"]
    poses = chain_poses(scan_ids, registered, init[reference])
    attempts = []
    if fallback_poses and params.get("reconnect_candidates", 0):
        # scans no pair placed: match them to their nearest placed scans by the fallback poses (the ICP
        # analogue of FBR's reconnection); failed attempts are listed apart, they are not graph pairs
        for b in [s for s in scan_ids if s not in poses]:
            source = next((n for n, P in fallback_poses.items() if b in P), None)
            if source is None:
                continue
            P = fallback_poses[source]
            near = sorted((s for s in poses if s in P), key=lambda s: np.linalg.norm(P[s][:3, 3] - P[b][:3, 3]))
            for a in near[: params["reconnect_candidates"]]:
                result = coarse_to_fine(cloud(a), cloud(b), se3.inverse(P[a]) @ P[b], icp_params, schedule)
                record = {"pair": [a, b] if order[a] < order[b] else [b, a], "kind": "reconnect", "start": source}
                if order[a] > order[b] and result.T_a_b is not None:
                    result.T_a_b = se3.inverse(result.T_a_b)
                record |= result.record()
                log.info("reconnect %s-%s (from %s): %s%s", *record["pair"], source, record["status"],
                         f", overlap {record['overlap']:.1%}" if record["status"] == "registered" else f": {record['reason']}")  # fmt: skip
                if result.status == "registered":
                    records.append(record)
                    registered.append(record)
                    poses = chain_poses(scan_ids, registered, init[reference])
                    break
                attempts.append(record)
    # a pair that failed from a poor start (odometry across a night) but whose scans other pairs placed:
    # once more from the chain's poses; a success replaces the failure, the first attempt stays recorded
    for k, record in enumerate(records):
        a, b = record["pair"]
        if record["status"] != "failed" or a not in poses or b not in poses:
            continue
        result = register_pair(cloud(a), cloud(b), se3.inverse(poses[a]) @ poses[b], icp_params)
        if result.status == "registered":
            log.info("pair %s-%s again from the chained poses: registered, overlap %.1f%%", a, b, 100 * result.overlap)
            attempts.append(record)
            records[k] = {"pair": [a, b], "kind": record["kind"], "start": "chain"} | result.record()
    lost = [s for s in scan_ids if s not in poses]
    if lost:
        log.warning("no registered pair reaches %s: left out of the ICP poses", ", ".join(lost))
    solutions = {"icp": poses, initial_source: init}
    if compare:
        solutions[compare["name"]] = {s: np.asarray(T, float) for s, T in compare["poses"].items()}
    residuals = []
    for a, b in sequential_pairs(scan_ids):
        entry = {"pair": [a, b]}
        transforms = {name: se3.inverse(sol[a]) @ sol[b] for name, sol in solutions.items() if a in sol and b in sol}
        if transforms:
            entry |= overlap_residuals(xyz(a), xyz(b), transforms, residual["max_range_m"], residual["max_distance_m"])
        if "icp" in entry:
            entry |= {"kept_fraction": entry["icp"]["kept_fraction"], "mean_m": entry["icp"]["mean_m"]}
            entry["difference_m"] = {n: entry["icp"]["mean_m"] - entry[n]["mean_m"] for n in solutions
                                     if n != "icp" and n in entry and None not in (entry["icp"]["mean_m"], entry[n]["mean_m"])}  # fmt: skip
            log.info("overlap residual %s-%s: ICP %.1f%% kept, mean %s; %s", a, b, 100 * entry["kept_fraction"],
                     _cm(entry["mean_m"]), ", ".join(f"{n} {_cm(entry[n]['mean_m'])}" for n in solutions if n != "icp" and n in entry))  # fmt: skip
        residuals.append(entry)
    failed = [[r["pair"][0], r["pair"][1], r["reason"]] for r in records if r["status"] == "failed"]
    write_json(out_pairs, {"initial_source": initial_source, "pairs": records, "overlap_residual": residuals,
                           "failed": failed, "unplaced": lost, "attempts": attempts, "parameters": params})  # fmt: skip
    write_poses(out_poses, poses)
    log.info("scans read %d times, at most %d at once", store.loads, store.peak_live)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/icp.py", description=__doc__.splitlines()[0])
    p.add_argument("--scans", nargs="+", required=True, help="imported scans, campaign order (the first is the reference)")
    p.add_argument("--scan-ids", nargs="+", required=True)
    p.add_argument("--initial", required=True, help="poses/<source>.json the pairs start from")
    p.add_argument("--initial-source", required=True, help="its name: odometry, tracking, fbr or prior")
    p.add_argument("--initial-pairs", help="registration/fbr.json: its registered non-sequential pairs are matched too")
    p.add_argument("--fallback", nargs="*", default=[], metavar="SOURCE=FILE",
                   help="pose sources for pairs the initial source cannot start, in order")
    p.add_argument("--params", required=True, help="JSON file: the stages.icp section")
    p.add_argument("--out-poses", required=True)
    p.add_argument("--out-pairs", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    kwargs["params"] = read_json(kwargs["params"])
    bad = [f for f in kwargs["fallback"] if "=" not in f]
    if bad:
        raise SystemExit(f"--fallback: expected SOURCE=FILE, got {bad[0]!r}")
    kwargs["fallback"] = dict(f.split("=", 1) for f in kwargs["fallback"])
    return kwargs


def _from_snakemake(smk) -> dict:
    return dict(scans=list(smk.input.scans), scan_ids=list(smk.params.scan_ids), initial=smk.input.initial,
                initial_source=smk.params.initial_source, params=dict(smk.params.icp),
                initial_pairs=getattr(smk.input, "initial_pairs", None), out_poses=smk.output.poses,
                fallback=dict(zip(smk.params.fallback, smk.input.get("fallback", []))),
                out_pairs=smk.output.pairs)  # fmt: skip


if __name__ == "__main__":
    main("icp", icp, build_parser, _from_cli, _from_snakemake, ("out_poses", "out_pairs"), globals().get("snakemake"))
