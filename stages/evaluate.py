"""evaluate: the pipeline's results against the ground truth (the only stage that reads truth/).

Writes ``results/<site>/evaluate/evaluation.json``, the `evaluation` section of metrics.json
(CONTRACT.md): every pose source's errors relative to the first scan, the registered pairs' errors, the
failed pairs against the scenario's unregistrable ones, the tracking calibration, camera extrinsics per
day and for a single all-days calibration, and colouring; and ``evaluate/topview.png``, the model from
above with each source's scan positions (all in the reference scan's frame).
"""

import argparse
import logging

import numpy as np

from scanflow import se3
from scanflow.files import atomic_path, read_json, read_poses, write_json
from scanflow.pose_errors import pair_errors, source_errors
from scanflow.stage import day_files, main

MODEL_POINTS_PER_SCAN = 20000  # the top view's model: a strided sample of every scan


def read_truth_poses(path: str, driver: str, stems: dict[str, str] | None = None) -> dict[str, np.ndarray]:
    """Ground-truth T_site_scan per scan id: a pose JSON (the simulator's) or a Stanford .conf."""
    if driver == "stanford-conf":
        from drivers.stanford_conf import read_conf

        poses = read_conf(path)
        return {scan: poses[stem] for scan, stem in (stems or {}).items() if stem in poses}
    return read_poses(path)


def evaluate_registration(truth: dict, sources: dict[str, str], scan_ids: list[str], odometry_report: str | None) -> dict:
    """Per pose source (and wheels-only odometry) the errors relative to the first scan."""
    reference = scan_ids[0]
    estimates = {name: read_poses(path) for name, path in sources.items()}
    if odometry_report:
        report = read_json(odometry_report)
        estimates["odometry_wheels"] = {s: np.asarray(T, float) for s, T in report["poses_wheels"].items()}
    return {name: source_errors(est, truth, reference) for name, est in estimates.items()}, estimates


def evaluate_failed_pairs(graph: str, scenario: str | None) -> dict:
    failed = sorted(sorted(f[:2]) for f in read_json(graph)["failed"])
    out = {"failed": failed}
    if scenario:
        expected = sorted(sorted(p) for p in read_json(scenario)["unregistrable_pairs"])
        out |= {"expected": expected, "match": failed == expected}
    return out


def evaluate_tracking(calibration: str, truth_tracking: str) -> dict:
    X = np.asarray(read_json(calibration)["X"], float)
    X_true = se3.inverse(np.asarray(read_json(truth_tracking)["T_scan_sensor"], float))
    t, r = se3.pose_error(X, X_true)
    return {"trans_err_m": float(t), "rot_err_deg": float(np.degrees(r))}


def write_topview(path: str, scans: list[str], scan_ids: list[str], truth: dict, estimates: dict, site: str,
                  errors: dict | None = None) -> None:  # fmt: skip
    from scanflow.scanfile import read_scan
    from scanflow.topview import plot_topview

    reference = scan_ids[0]
    model_source = next((n for n in ("global", "icp", "fbr", "tracking", "odometry") if n in estimates), None)
    frames = {"truth": truth} | estimates
    model = []
    if model_source:
        poses = estimates[model_source]
        to_ref = se3.inverse(poses[reference])
        for s, scan_path in zip(scan_ids, scans):
            if s in poses:
                xyz = read_scan(scan_path).xyz
                xyz = xyz[:: max(1, len(xyz) // MODEL_POINTS_PER_SCAN)]
                model.append(se3.transform_points(to_ref @ poses[s], xyz)[:, :2])
    trajectories = {}
    for name, poses in frames.items():
        if reference not in poses or name == "prior":
            continue
        to_ref = se3.inverse(poses[reference])
        trajectories[name] = [(to_ref @ poses[s])[:2, 3] if s in poses else None for s in scan_ids]
    with atomic_path(path) as tmp:
        plot_topview(str(tmp) + ".png", np.vstack(model) if model else np.zeros((0, 2)), trajectories, scan_ids,
                     f"{site}: scan positions per pose source, model by {model_source}",
                     {n: {s: e["trans_err_m"] for s, e in v["per_scan"].items()} for n, v in (errors or {}).items() if n != "prior"})  # fmt: skip
        __import__("os").replace(str(tmp) + ".png", tmp)


def _extrinsic_error(estimate: dict, truth: dict) -> dict:
    t, r = se3.pose_error(np.array(estimate["T_scan_camera"]), np.array(truth["T_scan_camera"]))
    return {"extrinsic_trans_err_m": t, "extrinsic_rot_err_deg": float(np.degrees(r))}


def evaluate_camera(truth_cameras: str, extrinsics: dict[str, str], single: str | None, intrinsics: str | None) -> dict:
    """Per-day extrinsic errors; the single calibration against every day's truth; intrinsics errors."""
    truth = read_json(truth_cameras)
    out = {day: _extrinsic_error(read_json(path), truth[day]) for day, path in sorted(extrinsics.items())}
    if single:
        estimate = read_json(single)
        per_day = {day: _extrinsic_error(estimate, truth[day]) for day in sorted(extrinsics)}
        out["single_calibration"] = {
            "days": per_day,
            "extrinsic_trans_err_m": float(np.mean([e["extrinsic_trans_err_m"] for e in per_day.values()])),
            "extrinsic_rot_err_deg": float(np.mean([e["extrinsic_rot_err_deg"] for e in per_day.values()])),
        }
    if intrinsics:
        est, ref = read_json(intrinsics), next(iter(truth.values()))["intrinsics"]
        out["intrinsics"] = {k: float(est[k] - ref[k]) for k in ("fx", "fy", "cx", "cy")} | {
            "dist": [float(a - b) for a, b in zip(est["dist"], ref["dist"])]
        }
    return out


def evaluate_colour(truth_colour: list[str], choices: list[str]) -> dict:
    """Wrong colour: the chosen photo cannot see the point by the truth. Coverage: the share of points
    some photo sees (by the truth) that got a colour. Pooled over all scans."""
    wrong = {"with_test": 0, "without_test": 0}
    coloured = {"with_test": 0, "without_test": 0}
    visible_total = covered = 0
    for truth_path, choice_path in zip(truth_colour, choices):
        truth = np.load(truth_path)
        n_photos = int(truth["photos"])
        visible = np.unpackbits(truth["visible"], axis=1)[:, :n_photos].astype(bool)
        choice = np.load(choice_path)
        for key, field in (("with_test", "photo"), ("without_test", "photo_without_test")):
            photo = choice[field].astype(np.int64)
            if photo.shape[0] != visible.shape[0]:
                raise ValueError(f"{choice_path}: {photo.shape[0]} points, truth has {visible.shape[0]}")
            has = photo >= 0
            coloured[key] += int(has.sum())
            wrong[key] += int((~visible[np.flatnonzero(has), photo[has]]).sum())
        seen = visible.any(axis=1)
        visible_total += int(seen.sum())
        covered += int((seen & (choice["photo"] >= 0)).sum())
    return {
        "wrong_colour_fraction": {k: wrong[k] / max(coloured[k], 1) for k in wrong},
        "coverage_of_visible": covered / max(visible_total, 1),
        "coloured_points": coloured,
        "wrong_points": wrong,
    }


def evaluate(
    out_evaluation: str,
    truth_cameras: str | None = None,
    extrinsics: dict[str, str] | None = None,
    single_extrinsic: str | None = None,
    intrinsics: str | None = None,
    truth_colour: list[str] | None = None,
    colour_choices: list[str] | None = None,
    truth_poses: str | None = None,
    truth_driver: str = "pose-json",
    truth_stems: dict[str, str] | None = None,
    scan_ids: list[str] | None = None,
    pose_sources: dict[str, str] | None = None,
    odometry_report: str | None = None,
    pair_files: dict[str, str] | None = None,
    graph: str | None = None,
    scenario: str | None = None,
    tracking_calibration: str | None = None,
    truth_tracking: str | None = None,
    scans: list[str] | None = None,
    out_topview: str | None = None,
    site: str = "",
    change_files: dict[str, str] | None = None,
) -> None:
    log = logging.getLogger("scanflow.evaluate")
    result = {}
    truth = read_truth_poses(truth_poses, truth_driver, truth_stems) if truth_poses else None
    estimates = {}
    if truth and pose_sources:
        result["registration"], estimates = evaluate_registration(truth, pose_sources, scan_ids, odometry_report)
        for name, e in result["registration"].items():
            log.info("poses %-15s %2d scans: median %.1f mm / %.3f deg, p90 %.1f mm, max %.1f mm / %.3f deg", name,
                     e["scans_placed"], 1000 * (e["trans_err_m"]["median"] or 0), e["rot_err_deg"]["median"] or 0,
                     1000 * (e["trans_err_m"]["p90"] or 0), 1000 * (e["trans_err_m"]["max"] or 0),
                     e["rot_err_deg"]["max"] or 0)  # fmt: skip
        result["pairs"] = {name: pair_errors(read_json(path)["pairs"], truth) for name, path in (pair_files or {}).items()}
        if graph:
            result["failed_pairs"] = evaluate_failed_pairs(graph, scenario)
    if out_topview and truth:
        write_topview(out_topview, scans or [], scan_ids, truth, estimates, site, result.get("registration"))
    if tracking_calibration and truth_tracking:
        result["tracking_calibration"] = evaluate_tracking(tracking_calibration, truth_tracking)
        log.info("tracking calibration: %.2f mm, %.3f deg", 1000 * result["tracking_calibration"]["trans_err_m"],
                 result["tracking_calibration"]["rot_err_deg"])  # fmt: skip
    if truth_cameras and extrinsics:
        result["camera"] = evaluate_camera(truth_cameras, extrinsics, single_extrinsic, intrinsics)
        for day, e in result["camera"].items():
            if "extrinsic_trans_err_m" in e:
                log.info("camera %s: %.2f mm, %.3f deg", day, 1000 * e["extrinsic_trans_err_m"], e["extrinsic_rot_err_deg"])
    if truth_colour and colour_choices:
        result["colour"] = evaluate_colour(truth_colour, colour_choices)
        log.info("colour: wrong %s, coverage %.3f", result["colour"]["wrong_colour_fraction"], result["colour"]["coverage_of_visible"])
    if change_files:
        result["change"] = evaluate_change(change_files, truth)
        c = result["change"]
        log.info("change: epoch %.2f mm / %.4f deg (without robust weights %.2f mm), changed >= 1 cm detected %.1f %%, "
                 "unchanged flagged %.2f %%, patch median %.2f mm", 1000 * c["epoch_trans_err_m"], c["epoch_rot_err_deg"],
                 1000 * c["epoch_without_robust_weights"]["trans_err_m"], 100 * (c["changed_detected_fraction"] or 0),
                 100 * (c["stable_flagged_fraction"] or 0), 1000 * (c["patch_median_m"] or float("nan")))  # fmt: skip
    write_json(out_evaluation, result)


def evaluate_change(files: dict[str, str], truth: dict) -> dict:
    """A later campaign's epoch registration and change detection against the simulated truth."""
    from scanflow.change import read_change_laz
    from scanflow.change_truth import evaluate_change as compare

    return compare(read_change_laz(files["change"]), read_json(files["epoch"]), read_json(files["truth_epoch"]),
                   read_json(files["truth_changes"]), read_poses(files["earlier_poses"]),
                   read_poses(files["earlier_truth_poses"]), read_poses(files["poses"]), truth)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/evaluate.py", description=__doc__.splitlines()[0])
    p.add_argument("--truth-cameras")
    p.add_argument("--extrinsic", action="append", default=[], metavar="DAY=FILE", help="a day's extrinsic (repeat)")
    p.add_argument("--single-extrinsic")
    p.add_argument("--intrinsics")
    p.add_argument("--truth-colour", nargs="*", default=[])
    p.add_argument("--colour-choices", nargs="*", default=[])
    p.add_argument("--out-evaluation", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    kwargs["extrinsics"] = day_files(kwargs.pop("extrinsic"))
    return kwargs


def _from_snakemake(smk) -> dict:
    i = smk.input
    return dict(
        out_evaluation=smk.output.evaluation,
        truth_cameras=i.get("truth_cameras"),
        extrinsics=dict(zip(smk.params.extrinsic_days, i.get("extrinsics", []))),
        single_extrinsic=(list(i.get("single_extrinsic", [])) or [None])[0],
        intrinsics=i.get("intrinsics"),
        truth_colour=list(i.get("truth_colour", [])),
        colour_choices=list(i.get("colour_choices", [])),
        truth_poses=i.get("truth_poses"),
        truth_driver=smk.params.truth_driver,
        truth_stems=dict(smk.params.truth_stems),
        scan_ids=list(smk.params.scan_ids),
        pose_sources=dict(zip(smk.params.pose_sources, i.get("poses", []))),
        odometry_report=i.get("odometry_report"),
        pair_files=dict(zip(smk.params.pair_sources, i.get("pairs", []))),
        graph=i.get("graph"),
        scenario=i.get("scenario"),
        tracking_calibration=i.get("tracking_calibration"),
        truth_tracking=i.get("truth_tracking"),
        scans=list(i.get("scans", [])),
        out_topview=smk.output.get("topview"),
        site=smk.params.site,
        change_files={k: str(i.get(f"change_{k}")) for k in CHANGE_INPUTS} if i.get("change_change") else None,
    )


# The evaluate rule's inputs of a later campaign (change_<key>), where its truth has the changes.
CHANGE_INPUTS = ("change", "epoch", "truth_epoch", "truth_changes", "earlier_poses", "earlier_truth_poses", "poses")


if __name__ == "__main__":
    main("evaluate", evaluate, build_parser, _from_cli, _from_snakemake, ("out_evaluation",), globals().get("snakemake"))
