"""evaluate: the pipeline's results against the simulator's ground truth (the only stage that reads truth/).

Writes ``results/<site>/evaluate/evaluation.json``, the `evaluation` section of metrics.json
(CONTRACT.md): camera extrinsics per day and for a single all-days calibration, and colouring.
"""

import argparse
import logging

import numpy as np

from scanflow import se3
from scanflow.files import read_json, write_json
from scanflow.stage import day_files, main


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
) -> None:
    log = logging.getLogger("scanflow.evaluate")
    result = {}
    if truth_cameras and extrinsics:
        result["camera"] = evaluate_camera(truth_cameras, extrinsics, single_extrinsic, intrinsics)
        for day, e in result["camera"].items():
            if "extrinsic_trans_err_m" in e:
                log.info("camera %s: %.2f mm, %.3f deg", day, 1000 * e["extrinsic_trans_err_m"], e["extrinsic_rot_err_deg"])
    if truth_colour and colour_choices:
        result["colour"] = evaluate_colour(truth_colour, colour_choices)
        log.info("colour: wrong %s, coverage %.3f", result["colour"]["wrong_colour_fraction"], result["colour"]["coverage_of_visible"])
    write_json(out_evaluation, result)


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
    )


if __name__ == "__main__":
    main("evaluate", evaluate, build_parser, _from_cli, _from_snakemake, ("out_evaluation",), globals().get("snakemake"))
