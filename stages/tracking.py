"""tracking: calibrate the tracking system's sensor on the scanner and place every scan it saw.

Per scan: the marker blobs (tracking/markers/<scan>.json, scanner frame) are matched to the day's
markers (markers.csv, tracking frame) without a prior pose (scanflow.markers.match_markers: triangles
of consistent side lengths, Horn), giving T_track_scan,i; T_track_sensor,i is the robust mean of the
tracking samples (tracking.csv) logged during the scan's stop (stops.csv). Then (CONTRACT.md)
X_i = inv(T_track_sensor,i) @ T_track_scan,i, X = their chordal/arithmetic mean without the outlier
scans, and every scan with samples gets T_track_scan,i = T_track_sensor,i @ X - also the scans where no
marker was matched. The poses are anchored at the reference scan (the first of the campaign), which
keeps its prior pose: T_site_scan,i = T_site_ref @ inv(T_track_scan,ref) @ T_track_scan,i.

Writes ``poses/tracking.json`` and ``tracking/calibration.json``: ``X`` (rows of T_sensor_scan),
``residual_m: {median, max}`` (the metrics' ``tracking`` section: per used scan, the RMS distance between
its markers and its blobs placed by T_track_sensor,i @ X, each blob weighted by 1 / sigma^2 as in the
fit), per scan the match (markers, fit RMS), the sensor samples kept, |X_i - X| and why a scan was not
used; ``scans_used``, ``scans_rejected``.
"""

import argparse
import logging
from pathlib import Path

import numpy as np

from drivers import scan_stops, tracking_log
from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.files import read_json, write_json, write_poses
from scanflow.markers import MatchParams, match_markers
from scanflow.stage import json_arg, main
from scanflow.tracking_calibration import (
    CalibrationParams,
    anchored_poses,
    average_offsets,
    deviations,
    offsets,
    robust_sensor_pose,
)

MATCH_KEYS = {"tolerance_m", "min_markers", "min_side_m", "max_triangles", "seed"}


def _split_params(params: dict | None) -> tuple[MatchParams, CalibrationParams]:
    params = dict(params or {})
    try:
        match = MatchParams.from_dict({k: v for k, v in params.items() if k in MATCH_KEYS})
        calib = CalibrationParams.from_dict({k: v for k, v in params.items() if k not in MATCH_KEYS})
    except (TypeError, ValueError) as e:
        raise ScanflowError(None, "stages.tracking", str(e)) from None
    return match, calib


def _read_day(day: str, log_dir: Path) -> dict:
    files = {name: log_dir / f"{name}.csv" for name in ("stops", "tracking", "markers")}
    for name, path in files.items():
        if not path.exists():
            raise ScanflowError(path, None, f"day {day}: the {name} log is missing (the tracking stage needs it)")
    return {
        "files": files,
        "stops": scan_stops.read(files["stops"]),
        "tracking": tracking_log.read(files["tracking"]),
        "markers": tracking_log.read_markers(files["markers"]),
    }


def calibrate_tracking(
    marker_files: list[str],
    log_dirs: dict[str, str],
    prior: str,
    out_poses: str,
    out_calibration: str,
    params: dict | None = None,
) -> None:
    """``marker_files``: the markers stage's JSONs in campaign order (the first is the reference scan);
    ``log_dirs``: day -> imported log folder (stops.csv, tracking.csv, markers.csv)."""
    log = logging.getLogger("scanflow.tracking")
    match_p, calib_p = _split_params(params)
    if not marker_files:
        raise ScanflowError(None, "inputs", "no marker files given")
    days = {d: _read_day(d, Path(p)) for d, p in log_dirs.items()}
    scans, reference = [], None
    for path in marker_files:
        m = read_json(path)
        if not isinstance(m, dict) or "scan_id" not in m or not isinstance(m.get("blobs"), list):
            raise ScanflowError(path, "scan_id, blobs", "not a markers file (expected scan_id and a list of blobs)")
        reference = reference or str(m["scan_id"])  # the campaign's first scan anchors the poses
        if m.get("day") is not None and str(m["day"]) not in log_dirs:
            log.warning("%s: day %s has no tracking logs among the inputs: not placed", m["scan_id"], m["day"])
            continue
        scans.append((str(m["scan_id"]), path, m["blobs"]))
    if not scans:
        raise ScanflowError(marker_files[0], "day", "none of the scans is from a day with tracking logs")
    if reference not in [s for s, _, _ in scans]:
        raise ScanflowError(
            marker_files[0],
            "day",
            f"the reference scan {reference} is from a day without tracking logs: nothing to anchor",
        )
    ids = [s for s, _, _ in scans]
    dup = sorted({s for s in ids if ids.count(s) > 1})
    if dup:
        raise ScanflowError(marker_files[ids.index(dup[0])], "scan_id", f"scan {dup[0]} given twice")

    T_sensor, sensor_info, T_fit, per_scan, blob_sigma = {}, {}, {}, {}, {}
    for scan_id, path, blobs in scans:
        day = next((d for d, v in days.items() if scan_id in v["stops"]), None)
        if day is None:
            raise ScanflowError(
                path, "scan_id", f"scan {scan_id} has no stop in any day's stops.csv ({', '.join(days)})"
            )
        dv = days[day]
        entry = {"day": day, "blobs": len(blobs)}
        per_scan[scan_id] = entry
        t0, t1 = dv["stops"][scan_id]
        t = dv["tracking"]["t_s"]
        sel = np.flatnonzero((t >= t0) & (t <= t1))
        if sel.size == 0:
            raise ScanflowError(
                dv["files"]["tracking"],
                f"t_s {t0:.3f}-{t1:.3f} s",
                f"no tracking samples during the stop of scan {scan_id} (stops.csv); the tracking system did not"
                " see the sensor there",
            )
        T_sensor[scan_id], sensor_info[scan_id] = robust_sensor_pose(dv["tracking"]["T_track_sensor"][sel], calib_p)
        entry["sensor"] = sensor_info[scan_id]
        # blobs -> markers without a prior pose
        try:
            centres = np.array([b["centre"] for b in blobs], float).reshape(-1, 3)
            sigmas = np.array([b["sigma_m"] for b in blobs], float).reshape(-1)
        except (KeyError, TypeError, ValueError):
            raise ScanflowError(path, "blobs", "every blob needs a centre [x, y, z] and sigma_m") from None
        match = match_markers(centres, sigmas, dv["markers"], match_p)
        entry["match"] = {
            "status": match.status,
            "reason": match.reason,
            "markers": [mid for _, mid in match.pairs],
            "blob_of_marker": {mid: b for b, mid in match.pairs},
            "residuals_m": match.residuals_m,
            "fit_rms_m": match.rms_m,
            "fit_weighted_rms_m": match.weighted_rms_m,
            "triangle_pairs": match.candidates,
        }
        if match.status != "matched":
            entry["status"] = "no markers"
            entry["reason"] = match.reason
            log.info("%s: %d blobs, not matched: %s", scan_id, len(blobs), match.reason)
            continue
        log.info(
            "%s: %d blobs, %d matched to markers %s, fit RMS %.1f mm (weighted %.1f mm)",
            scan_id, len(blobs), len(match.pairs), ",".join(entry["match"]["markers"]), match.rms_m * 1000,
            match.weighted_rms_m * 1000,
        )  # fmt: skip
        if match.weighted_rms_m > calib_p.max_fit_rms_m:
            entry["status"] = "rejected"
            entry["reason"] = (
                f"weighted marker fit RMS {match.weighted_rms_m * 1000:.1f} mm > {calib_p.max_fit_rms_m * 1000:.1f} mm"
            )
            continue
        T_fit[scan_id] = (match.T, centres, match)
        blob_sigma[scan_id] = sigmas

    X_i = offsets(T_sensor, {s: v[0] for s, v in T_fit.items()})
    try:
        X, used, rejected = average_offsets(X_i, calib_p)
    except ValueError as e:
        raise ScanflowError(
            None, "tracking calibration", f"{e}: no scan had at least {match_p.min_markers} markers matched ("
            + "; ".join(f"{s}: {per_scan[s].get('reason', 'rejected')}" for s in ids if s not in X_i) + ")"
        ) from None  # fmt: skip
    dev = deviations(X_i, X)
    T_track_scan = {s: T_sensor[s] @ X for s in T_sensor}
    residual = {}
    for s, (_, centres, match) in T_fit.items():
        ids_m = [mid for _, mid in match.pairs]
        b_idx = [b for b, _ in match.pairs]
        day_markers = days[per_scan[s]["day"]]["markers"]
        M = np.array([day_markers[mid] for mid in ids_m])
        r = np.linalg.norm(se3.transform_points(T_track_scan[s], centres[b_idx]) - M, axis=1)
        w = 1.0 / np.array([blob_sigma[s][b] for b in b_idx]) ** 2
        residual[s] = float(np.sqrt(np.sum(w * r**2) / np.sum(w)))
    for s in ids:
        e = per_scan[s]
        if s in dev:
            e["X_deviation_m"], e["X_deviation_deg"] = dev[s][0], float(np.degrees(dev[s][1]))
            e["marker_rms_final_m"] = residual[s]
        if s in used:
            e["status"], e["reason"] = "used", None
        elif s in rejected:
            e["status"], e["reason"] = "rejected", rejected[s]
        log.info(
            "%s: %s%s", s, e["status"],
            f", |X_i - X| {dev[s][0] * 1000:.1f} mm {np.degrees(dev[s][1]):.3f} deg, markers under T_sensor X "
            f"{residual[s] * 1000:.1f} mm weighted RMS" if s in dev else f" ({e.get('reason')})",
        )  # fmt: skip
    if rejected:
        log.warning("scans left out of the average: %s", "; ".join(f"{s}: {r}" for s, r in rejected.items()))
    if reference not in T_track_scan:
        raise ScanflowError(None, reference, "the reference scan has no tracking pose")
    priors = read_json(prior)
    if reference not in priors:
        raise ScanflowError(prior, reference, "the reference scan has no prior pose")
    try:
        T_site_ref = se3.from_rows(priors[reference], where=f"{reference}")
    except ValueError as e:
        raise ScanflowError(prior, reference, str(e)) from None
    poses = anchored_poses(T_track_scan, reference, T_site_ref)
    used_res = np.array([residual[s] for s in used])
    d_t = np.array([dev[s][0] for s in used])
    d_r = np.degrees([dev[s][1] for s in used])
    report = {
        "X": se3.to_rows(X),
        "X_is": "T_sensor_scan: scanner frame to the tracked sensor frame (X_i = inv(T_track_sensor,i) T_track_scan,i)",
        "reference": reference,
        "residual_m": {"median": float(np.median(used_res)), "max": float(np.max(used_res))},
        "X_deviation": {
            "trans_m": {"median": float(np.median(d_t)), "max": float(np.max(d_t))},
            "rot_deg": {"median": float(np.median(d_r)), "max": float(np.max(d_r))},
        },
        "scans_used": used,
        "scans_rejected": {s: per_scan[s]["reason"] for s in ids if per_scan[s]["status"] != "used"},
        "scans_placed": sorted(poses),
        "scans": per_scan,
        "parameters": {
            "match": {k: getattr(match_p, k) for k in sorted(match_p.__dataclass_fields__)},
            "calibration": {k: getattr(calib_p, k) for k in sorted(calib_p.__dataclass_fields__)},
        },
    }
    log.info(
        "X from %d of %d scans: t = [%s] m; marker residual median %.1f mm, max %.1f mm; %d scans placed",
        len(used), len(ids), ", ".join(f"{v:.4f}" for v in X[:3, 3]), report["residual_m"]["median"] * 1000,
        report["residual_m"]["max"] * 1000, len(poses),
    )  # fmt: skip
    write_json(out_calibration, report)
    write_poses(out_poses, poses)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/tracking.py", description=__doc__.splitlines()[0])
    p.add_argument("markers", nargs="+", help="tracking/markers/<scan>.json in campaign order, reference first")
    p.add_argument(
        "--logs", nargs="+", required=True, metavar="DAY=DIR", help="imported logs per day (import/logs/<day>)"
    )
    p.add_argument("--prior", required=True, help="poses/prior.json (the reference scan's pose)")
    p.add_argument("--params", type=json_arg, help="the stages.tracking config section as JSON (or @file)")
    p.add_argument("--out-poses", required=True, help="poses/tracking.json")
    p.add_argument("--out-calibration", required=True, help="tracking/calibration.json")
    return p


def _from_cli(kwargs: dict) -> dict:
    from scanflow.stage import day_files

    return dict(
        marker_files=kwargs["markers"],
        log_dirs=day_files(kwargs["logs"]),
        prior=kwargs["prior"],
        params=kwargs["params"],
        out_poses=kwargs["out_poses"],
        out_calibration=kwargs["out_calibration"],
    )


def _from_snakemake(smk) -> dict:
    return dict(
        marker_files=list(smk.input.markers),
        log_dirs=dict(zip(smk.params.day_ids, smk.input.logs)),
        prior=smk.input.prior,
        params=dict(getattr(smk.params, "stage", None) or {}),
        out_poses=smk.output.poses,
        out_calibration=smk.output.calibration,
    )


if __name__ == "__main__":
    main(
        "tracking",
        calibrate_tracking,
        build_parser,
        _from_cli,
        _from_snakemake,
        ("out_poses", "out_calibration"),
        globals().get("snakemake"),
    )
