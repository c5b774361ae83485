"""The whole simulated campaign: raw sensor files in results/<site>/raw/, ground truth in truth/.

Every random draw comes from one SeedSequence spawned per component and per day, so that the same
seed gives byte-identical files and changing, say, the number of photos does not change the scans.
Raw layout (docs/simulation.md): scans/<scan>.e57, photos/<scan>/<scan>_p<k>.jpg,
logs/<day>/{wheels,imu,scans,head_angles}.csv, tracking/<day>.csv, tracking/markers.csv,
calibration/<day>/<capture>.e57 and <capture>_p0.jpg.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from pathlib import Path

import numpy as np

from drivers.csv_log import write_log
from drivers.sim import camera as cam
from drivers.sim import robot, tracking
from drivers.sim.plan import capture_ids, day_date
from drivers.sim.scanner import ScannerSpec, simulate_scan, write_e57
from scanflow import se3
from scanflow.files import atomic_path, write_json

log = logging.getLogger("scanflow.simulate")

GPS_EPOCH = dt.datetime(1980, 1, 6)
GPS_LEAP_S = 18  # GPS - UTC since 2017
SCAN_START_S = 3.0  # the scan starts this long after the robot stopped
PHOTO_START_S = 40.0  # the head has turned back: photos from here, one every PHOTO_EVERY_S
PHOTO_EVERY_S = 3.0
CALIBRATION_LEAD_S = 1200.0  # calibration captures happen before the day's run starts (t < 0)
ROBOT_KEYS = set(robot.RobotParams.__dataclass_fields__)


def _streams(seed: int, names: list[str]) -> dict[str, np.random.Generator]:
    children = np.random.SeedSequence(seed).spawn(len(names))
    return {name: np.random.default_rng(child) for name, child in zip(names, children)}


def local_time(sim: dict, day_index: int, t_s: float) -> dt.datetime:
    start = dt.datetime.fromisoformat(f"{day_date(sim, day_index)}T{sim['start_time']}")
    return start + dt.timedelta(seconds=float(t_s))


def gps_seconds(moment: dt.datetime) -> float:
    """E57 times are GPS seconds; the site clock is taken as UTC."""
    return (moment - GPS_EPOCH).total_seconds() + GPS_LEAP_S


def mount_transform(mount: dict) -> np.ndarray:
    """T_robot_scan: the scanner origin ``height_m`` above the floor, tilted about the robot's y axis."""
    return se3.from_axis_angle([0.0, 1.0, 0.0], np.radians(mount["tilt_deg"]), [0.0, 0.0, mount["height_m"]])


def robot_pose(x: float, y: float, yaw: float, floor_z: float = 0.0) -> np.ndarray:
    return se3.from_axis_angle([0.0, 0.0, 1.0], yaw, [x, y, floor_z])


def simulate_campaign(sim: dict, raw_dir: str | Path, truth_dir: str | Path) -> dict:
    """Write the campaign described by the (validated) ``simulation`` block; return a short summary."""
    from drivers.sim.scene import build_scene

    started = time.monotonic()
    raw, truth = Path(raw_dir), Path(truth_dir)
    day_ids = [d["id"] for d in sim["days"]]
    rngs = _streams(sim["seed"], ["scene", "tracking", "markers"] + [f"{d}/{k}" for d in day_ids for k in ("camera", "robot", "encoder", "imu", "scans", "photos", "tracking", "calibration")])
    scene = build_scene(sim["scene"], seed=sim["seed"])
    log.info("scene: %d rooms, thinnest wall %.2f m, built in %.1f s", len(scene.rooms), scene.thinnest_wall_m, time.monotonic() - started)
    _check_positions(scene, sim)

    spec = ScannerSpec.from_dict(sim["scanner"])
    c = sim["camera"]
    camera = cam.Camera.from_dslr(c["width_px"], c["focal_mm"], c["sensor_width_mm"], c["dist"], sensor_height_mm=c["sensor_height_mm"])
    T_robot_scan = mount_transform(sim["mount"])
    params = robot.RobotParams.from_dict({k: v for k, v in sim["robot"].items() if k in ROBOT_KEYS})
    first = sim["days"][0]["scans"][0]["at"]
    nominal_start = sim["robot"].get("start", first)
    tracking_on = sim["tracking"]["enabled"]
    T_track_site, T_scan_sensor = tracking.default_T_track_site(), tracking.default_T_scan_sensor()

    poses, cameras, calibration_truth = {}, {}, {}
    n_photos_total = 0
    for day_index, day in enumerate(sim["days"]):
        d = day["id"]
        T_scan_camera0 = cam.default_T_scan_camera0(rngs[f"{d}/camera"], c["remount_jitter_m"], c["remount_jitter_deg"])
        cameras[d] = {"intrinsics": camera.to_dict(), "T_scan_camera": se3.to_rows(T_scan_camera0)}
        start = robot.day_start_pose(
            [nominal_start[0], nominal_start[1], np.radians(nominal_start[2])],
            rngs[f"{d}/robot"],
            sim["robot"]["start_jitter_m"],
            sim["robot"]["start_jitter_deg"],
        )
        traj = _drive_day(scene, day, start, params, rngs[f"{d}/robot"])
        encoder = robot.encoder_log(traj, params, sim["robot"]["slippery"], rngs[f"{d}/encoder"])
        imu = robot.imu_log(traj, params, rngs[f"{d}/imu"])
        stop_xyyaw = robot.write_logs(raw / "logs", d, traj, encoder, imu)
        _write_path(truth / "paths" / f"{d}.csv", traj)

        head_rows = []
        stop_T = {}
        for scan in day["scans"]:
            sid = scan["id"]
            x, y, yaw = stop_xyyaw[sid]
            T_site_scan = robot_pose(x, y, yaw) @ T_robot_scan
            poses[sid] = se3.to_rows(T_site_scan)
            stop_T[sid] = T_site_scan
            t0 = traj.stops[sid][0]
            sim_scan = simulate_scan(scene, T_site_scan, spec, rngs[f"{d}/scans"])
            write_e57(raw / "scans" / f"{sid}.e57", sim_scan, sid, spec=spec, gps_time_s=gps_seconds(local_time(sim, day_index, t0 + SCAN_START_S)))
            angles = cam.head_angles(c["photos_per_scan"])
            visible = np.zeros((len(sim_scan.xyz), len(angles)), dtype=bool)
            for k, angle in enumerate(angles):
                name = f"{sid}_p{k}.jpg"
                t_photo = t0 + PHOTO_START_S + PHOTO_EVERY_S * k
                T_site_camera = T_site_scan @ cam.T_scan_camera_at(T_scan_camera0, angle)
                image = cam.render(scene, camera, T_site_camera, rng=rngs[f"{d}/photos"])
                cam.write_jpeg(raw / "photos" / sid / name, image, time_iso=local_time(sim, day_index, t_photo).isoformat(), focal_mm=c["focal_mm"])
                visible[:, k] = cam.visible_from(scene, camera, T_site_camera, sim_scan.true_site)
                head_rows.append((sid, name, float(np.degrees(angle)), t_photo))
            n_photos_total += len(angles)
            _, true_rgb = scene.surface(sim_scan.true_site, sim_scan.prim)
            _write_npz(truth / "colour" / f"{sid}.npz", rgb=true_rgb, visible=np.packbits(visible, axis=1), photos=len(angles))
            log.info("%s: %d points, %d photos (%.0f s so far)", sid, len(sim_scan.xyz), len(angles), time.monotonic() - started)

        calibration_truth[d] = _calibration_day(sim, day_index, scene, spec, camera, T_scan_camera0, robot_pose(*start) @ T_robot_scan, raw, head_rows, rngs[f"{d}/calibration"])
        cam.write_head_angle_log(raw / "logs" / d / "head_angles.csv", sorted(head_rows, key=lambda r: r[3]))
        if tracking_on:
            tparams = tracking.TrackingParams.from_dict({k: sim["tracking"][k] for k in ("noise_m", "noise_deg", "reflection_gain")})
            logged = tracking.tracking_log(stop_T, traj.stops, T_track_site, T_scan_sensor, scene.windows, scene.chandeliers, tparams, rngs[f"{d}/tracking"])
            tracking.write_tracking(raw / "tracking" / f"{d}.csv", logged)

    if tracking_on:
        markers = {m["id"]: m["centre"] for m in scene.markers}
        tracking.write_markers(raw / "tracking" / "markers.csv", tracking.markers_file(markers, T_track_site, rng=rngs["markers"]))
        write_json(truth / "tracking.json", {"T_track_site": se3.to_rows(T_track_site), "T_scan_sensor": se3.to_rows(T_scan_sensor)})
    write_json(truth / "poses.json", poses)
    write_json(truth / "cameras.json", cameras)
    write_json(truth / "calibration.json", calibration_truth)
    write_json(
        truth / "scenario.json",
        {
            "days": {d["id"]: [s["id"] for s in d["scans"]] for d in sim["days"]},
            "unregistrable_pairs": sim["unregistrable_pairs"],
            "thinnest_wall_m": float(scene.thinnest_wall_m),
            "calibration": {d["id"]: capture_ids(sim, d["id"]) for d in sim["days"]},
            "seed": sim["seed"],
            "tilt_deg": sim["mount"]["tilt_deg"],
            "tracking": tracking_on,
        },
    )
    summary = {"scans": len(poses), "photos": n_photos_total, "days": len(day_ids), "seconds": time.monotonic() - started}
    log.info("campaign written: %(scans)d scans, %(photos)d photos, %(days)d days in %(seconds).1f s", summary)
    return summary


def _check_positions(scene, sim: dict) -> None:
    for d, day in enumerate(sim["days"]):
        xy = np.array([s["at"][:2] for s in day["scans"]], dtype=float)
        free = scene.is_free(xy)
        if not free.all():
            k = int(np.flatnonzero(~free)[0])
            raise ValueError(f"simulation.days[{d}].scans[{k}].at: {xy[k].tolist()} is not free floor inside a room")


def _drive_day(scene, day: dict, start, params, rng):
    legs, stops = [], []
    here = start[:2]
    for scan in day["scans"]:
        goal = np.asarray(scan["at"][:2], dtype=float)
        legs.append(robot.plan_route(scene.rooms, scene.doors, here, goal))
        stops.append({"id": scan["id"], "yaw": np.radians(scan["at"][2]), "xy": goal})
        here = goal
    return robot.drive(legs, stops, params, rng, start_yaw=float(start[2]))


def _write_path(path: Path, traj) -> None:
    step = max(1, len(traj.t) // max(1, int(traj.t[-1] * 10)))  # 10 Hz is plenty for plots and checks
    rows = {"t_s": traj.t[::step], "x_m": traj.x[::step], "y_m": traj.y[::step], "yaw_rad": traj.yaw[::step]}
    write_log(path, "scanflow-true-path v1", {k: "%.6f" for k in rows}, rows)


def _write_npz(path: Path, **arrays) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def _calibration_day(sim, day_index, scene, spec, camera, T_scan_camera0, T_site_scan, raw, head_rows, rng) -> dict:
    """Each morning: the board on its tripod at several places in front of the parked robot, a fine
    scan of its surroundings and a photo with the head turned towards it."""
    cal = sim["calibration"]
    d = sim["days"][day_index]["id"]
    out = {}
    for j, cid in enumerate(capture_ids(sim, d)):
        board, T_site_board, az, el = _place_board(scene, cal, T_site_scan, rng, j)
        scene_j = scene.with_objects([board], seed=sim["seed"])
        half = cal["window_deg"] / 2
        fine = ScannerSpec(**{**spec.__dict__, "step_deg": cal["step_deg"], "azimuth_deg": (np.degrees(az) - half, np.degrees(az) + half), "elevation_deg": (np.degrees(el) - half, np.degrees(el) + half)})
        t = -CALIBRATION_LEAD_S + 120.0 * j
        sim_scan = simulate_scan(scene_j, T_site_scan, fine, rng)
        write_e57(raw / "calibration" / d / f"{cid}.e57", sim_scan, cid, spec=spec, gps_time_s=gps_seconds(local_time(sim, day_index, t)))
        T_site_camera = T_site_scan @ cam.T_scan_camera_at(T_scan_camera0, az)
        image = cam.render(scene_j, camera, T_site_camera, rng=rng)
        name = f"{cid}_p0.jpg"
        cam.write_jpeg(raw / "calibration" / d / name, image, time_iso=local_time(sim, day_index, t + 60).isoformat(), focal_mm=sim["camera"]["focal_mm"])
        head_rows.append((cid, name, float(np.degrees(az)), t + 60))
        corners = scene_j.chessboard_corners(board)
        uv, inside = camera.project(se3.transform_points(se3.inverse(T_site_camera), corners))
        out[cid] = {
            "T_site_scan": se3.to_rows(T_site_scan),
            "T_site_board": se3.to_rows(T_site_board),
            "head_angle_rad": float(az),
            "corners_site": corners.tolist(),
            "corners_px": uv.tolist(),
            "corners_in_photo": int(inside.sum()),
            "board": {k: board[k] for k in ("cols", "rows", "square_m")},
        }
        log.info("%s: board at %.2f m, azimuth %.1f deg, %d points in the fine scan", cid, np.linalg.norm(T_site_board[:3, 3] - T_site_scan[:3, 3]), np.degrees(az), len(sim_scan.xyz))
    return out


def _place_board(scene, cal, T_site_scan, rng, j):
    """A board pose facing the scanner with free space around it; (object, T_site_board, az, el)."""
    cols, rows, sq = cal["board_cols"], cal["board_rows"], cal["square_m"]
    centre_local = np.array([(cols - 1) * sq / 2, (rows - 1) * sq / 2, 0.0])
    n = max(cal["captures_per_day"], 1)
    for _ in range(200):
        az = np.radians(-35 + 70 * (j + rng.uniform(0.2, 0.8)) / n)
        dist = rng.uniform(*cal["distance_m"])
        dir_scan = np.array([np.cos(az), np.sin(az), 0.0])
        dir_site = T_site_scan[:3, :3] @ dir_scan
        origin = T_site_scan[:3, 3]
        hit = scene.cast(origin[None], dir_site[None])
        if not hit.t[0] > dist + 0.8:
            continue
        centre = origin + dir_site * dist
        # Board frame: z towards the scanner (tilted a little), x horizontal, y down the board.
        z = -dir_site
        tilt = se3.from_axis_angle(rng.normal(size=3), np.radians(rng.uniform(5, 20)))[:3, :3]
        z = tilt @ z
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.column_stack([x, y, z])
        T_site_board = se3.make(R, centre - R @ centre_local)
        board = {"type": "chessboard", "T_site_board": se3.to_rows(T_site_board), "cols": cols, "rows": rows, "square_m": sq}
        el = float(np.arctan2(centre[2] - origin[2], np.linalg.norm(centre[:2] - origin[:2])))
        # The scan window is centred in the scanner frame: express the board direction there.
        local = se3.transform_points(se3.inverse(T_site_scan), centre[None])[0]
        return board, T_site_board, float(np.arctan2(local[1], local[0])), float(np.arctan2(local[2], np.hypot(local[0], local[1])))
    raise ValueError("calibration: found no free place for the board in front of the robot's start pose")
