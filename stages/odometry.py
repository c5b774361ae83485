"""odometry: scan poses from the wheel encoders of a differential drive, improved with the IMU's yaw.

Per day, dead reckoning from the day's start (scanflow.odometry.integrate_wheels: ds = pi d f c per wheel,
theta from the wheel difference or from the gyro, x and y along theta); a scan's pose is the robot's pose
in the middle of its stop, times the scanner mount T_robot_scan. Each day's frame is placed in the site
frame by that day's `start` (where the robot is parked each morning). Like every pose source, the poses
are then anchored at the reference scan (the campaign's first): it keeps its prior pose, the others
follow (CONTRACT.md). Days without a `start` cannot be tied to the reference day and are left out.

Writes ``poses/odometry.json`` (with the IMU where the day has one) and ``registration/odometry.json``:
both pose sets (wheels alone and with the IMU), per day the path length and the turn.
"""

import argparse
import logging
from pathlib import Path

import numpy as np

from drivers import imu, scan_stops, wheels
from scanflow import se3
from scanflow.errors import ScanflowError
from scanflow.files import read_json, write_json
from scanflow.odometry import integrate_wheels, mount_transform, pose_at, robot_pose
from scanflow.stage import main


def day_poses(log_dir: Path, scan_ids: list[str], robot: dict, use_imu: bool) -> tuple[dict, dict]:
    """T_day_scan per scan of one day (day frame: the robot where the log starts) and the day's figures."""
    wheel_log = wheels.read(log_dir / "wheels.csv")
    stops = scan_stops.read(log_dir / "stops.csv")
    missing = [s for s in scan_ids if s not in stops]
    if missing:
        raise ScanflowError(str(log_dir / "stops.csv"), "scan_id", f"no stop logged for scans {missing}")
    gyro = None
    if use_imu and (log_dir / "imu.csv").exists():
        gyro = imu.read(log_dir / "imu.csv")
    geometry = (robot["wheel_diameter_m"], 1.0 / robot["counts_per_rev"], robot["wheel_base_m"])
    T_robot_scan = mount_transform(robot.get("mount", {}))
    t = wheel_log["t_s"]
    try:
        track = integrate_wheels(t, wheel_log["left_ticks"], wheel_log["right_ticks"], *geometry,
                                 gyro["yaw_rate_rad_s"] if gyro else None, gyro["t_s"] if gyro else None)  # fmt: skip
        mid = np.array([0.5 * (stops[s][0] + stops[s][1]) for s in scan_ids])
        x, y, theta = pose_at(mid, t, *track)
    except ValueError as e:
        raise ScanflowError(str(log_dir / ("imu.csv" if gyro else "wheels.csv")), None, str(e)) from None
    poses = {s: robot_pose(x[k], y[k], theta[k]) @ T_robot_scan for k, s in enumerate(scan_ids)}
    steps = np.hypot(np.diff(track[0]), np.diff(track[1]))
    figures = {"path_m": float(steps.sum()), "turn_deg": float(np.degrees(np.abs(np.diff(np.unwrap(track[2]))).sum())),
               "imu": gyro is not None}  # fmt: skip
    return poses, figures


def anchored(poses_site: dict[str, np.ndarray], reference: str, reference_prior: np.ndarray) -> dict[str, np.ndarray]:
    """The poses moved rigidly so that the reference scan has its prior pose."""
    shift = reference_prior @ se3.inverse(poses_site[reference])
    return {s: shift @ T for s, T in poses_site.items()}


def odometry(log_dirs: dict[str, str], days: list[dict], robot: dict, use_imu: bool, prior: str,
             out_poses: str, out_report: str) -> None:  # fmt: skip
    """``days``: [{id, start (x, y, yaw_deg) or None, scans: [ids]}] in campaign order."""
    log = logging.getLogger("scanflow.odometry")
    reference = days[0]["scans"][0]
    priors = read_json(prior)
    reference_prior = se3.from_rows(priors[reference], where=f"{prior}: {reference}")
    sets = {"wheels": {}, "imu": {}}
    report_days = {}
    for k, day in enumerate(days):
        start = day.get("start")
        if start is None and k > 0:
            log.warning("%s has no start pose in the config: its scans %s cannot be placed with the reference day",
                        day["id"], ", ".join(day["scans"]))  # fmt: skip
            report_days[day["id"]] = {"placed": False, "reason": "no start pose in the config"}
            continue
        T_site_day = robot_pose(start[0], start[1], np.radians(start[2])) if start else np.eye(4)
        report_days[day["id"]] = {"placed": True}
        for variant in ("wheels", "imu"):
            poses, figures = day_poses(Path(log_dirs[day["id"]]), day["scans"], robot, variant == "imu" and use_imu)
            sets[variant].update({s: T_site_day @ T for s, T in poses.items()})
            report_days[day["id"]][variant] = figures
        log.info("%s: %d scans, path %.1f m, turned %.0f deg (with the IMU: %s)", day["id"], len(day["scans"]),
                 report_days[day["id"]]["imu"]["path_m"], report_days[day["id"]]["imu"]["turn_deg"],
                 report_days[day["id"]]["imu"]["imu"])  # fmt: skip
    if reference not in sets["imu"]:
        raise ScanflowError(prior, reference, "the reference scan has no odometry pose")
    out = {v: {s: se3.to_rows(T) for s, T in anchored(p, reference, reference_prior).items()} for v, p in sets.items()}
    report = {"reference": reference, "days": report_days, "poses_wheels": out["wheels"], "poses_imu": out["imu"],
              "parameters": {"robot": robot, "use_imu": use_imu}}  # fmt: skip
    write_json(out_report, report)
    write_json(out_poses, out["imu"])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/odometry.py", description=__doc__.splitlines()[0])
    p.add_argument("--logs", nargs="+", required=True, metavar="DAY=DIR", help="imported logs per day (import/logs/<day>)")
    p.add_argument("--days", required=True, help="JSON file: [{id, start, scans}] in campaign order")
    p.add_argument("--robot", required=True, help="JSON file: the site config's robot section")
    p.add_argument("--no-imu", action="store_true", help="wheels alone also for poses/odometry.json")
    p.add_argument("--prior", required=True, help="poses/prior.json (the reference scan's pose)")
    p.add_argument("--out-poses", required=True)
    p.add_argument("--out-report", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    from scanflow.stage import day_files

    return dict(log_dirs=day_files(kwargs["logs"]), days=read_json(kwargs["days"]), robot=read_json(kwargs["robot"]),
                use_imu=not kwargs["no_imu"], prior=kwargs["prior"], out_poses=kwargs["out_poses"],
                out_report=kwargs["out_report"])  # fmt: skip


def _from_snakemake(smk) -> dict:
    return dict(log_dirs=dict(zip(smk.params.day_ids, smk.input.logs)), days=smk.params.days, robot=smk.params.robot,
                use_imu=smk.params.use_imu, prior=smk.input.prior, out_poses=smk.output.poses,
                out_report=smk.output.report)  # fmt: skip


if __name__ == "__main__":
    main("odometry", odometry, build_parser, _from_cli, _from_snakemake, ("out_poses", "out_report"), globals().get("snakemake"))
