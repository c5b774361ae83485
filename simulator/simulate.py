"""The whole simulated campaign: raw sensor files in results/<site>/raw/, ground truth in truth/.

Every random draw comes from one SeedSequence spawned per component and per day, so that the same
seed gives byte-identical files and changing, say, the number of photos does not change the scans.
Raw layout (docs/simulation.md): scans/<scan>.e57, photos/<scan>/<scan>_p<k>.jpg,
logs/<day>/{wheels,imu,scans,head_angles}.csv, tracking/<day>.csv, tracking/markers.csv,
calibration/<day>/<capture>.e57 and <capture>_p0.jpg.

Frames: the scene, the scan positions and the robot's start are given in the scene's (world) frame, and
the physics (ray casting, the robot, the tracking system) happens there. The truth that is "in the site
frame" (poses.json, paths/, calibration.json, tracking.json's T_track_site) is written in this campaign's
site frame, ``simulation.site_frame`` (T_world_site; the identity by default, and then nothing is
transformed): T_site_x = inv(T_world_site) @ T_world_x. A later epoch (``simulation.changes``,
simulator/changes.py) adds truth/epoch.json, truth/changes.json and truth/change/<scan>.npz.
"""

from __future__ import annotations

import datetime as dt
import logging
import multiprocessing
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from drivers.csv_log import write_log
from scanflow import se3
from scanflow.files import write_json, write_npz
from scanflow.odometry import mount_transform, robot_pose  # the same robot and mount the odometry stage assumes
from scanflow.simulated_layout import capture_ids, day_date
from simulator import camera as cam
from simulator import robot, tracking
from simulator.scanner import ScannerSpec, ray_grid, simulate_scan, write_e57

log = logging.getLogger("scanflow.simulate")

GPS_EPOCH = dt.datetime(1980, 1, 6)
GPS_LEAP_S = 18  # GPS - UTC since 2017
SCAN_START_S = 3.0  # the scan starts this long after the robot stopped
PHOTO_START_S = 40.0  # the head has turned back: photos from here, one every PHOTO_EVERY_S
PHOTO_EVERY_S = 3.0
CALIBRATION_LEAD_S = 1200.0  # calibration captures happen before the day's run starts (t < 0)
INTRINSIC_TILT_DEG = (10.0, 40.0)  # tilt of the board in the intrinsic calibration photos
INTRINSIC_FILL = (0.35, 0.5)  # share of the image width the board covers
BOARD_MARGIN_M = 0.06  # the scene's default white margin around a chessboard's squares
ROBOT_KEYS = set(robot.RobotParams.__dataclass_fields__)


def _streams(seed: int, names: list[str]) -> dict[str, np.random.Generator]:
    children = np.random.SeedSequence(seed).spawn(len(names))
    return {name: np.random.default_rng(child) for name, child in zip(names, children)}


def task_rng(seed: int, name: str) -> np.random.Generator:
    """The stream of one scan or capture: independent of the order (or process) in which tasks run."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),)))


def local_time(sim: dict, day_index: int, t_s: float) -> dt.datetime:
    start = dt.datetime.fromisoformat(f"{day_date(sim, day_index)}T{sim['start_time']}")
    return start + dt.timedelta(seconds=float(t_s))


def gps_seconds(moment: dt.datetime) -> float:
    """E57 times are GPS seconds; the site clock is taken as UTC."""
    return (moment - GPS_EPOCH).total_seconds() + GPS_LEAP_S


def simulate_campaign(sim: dict, raw_dir: str | Path, truth_dir: str | Path, workers: int = 1, earlier: str | None = None) -> dict:
    """Write the campaign described by the (validated) ``simulation`` block; return a short summary.
    ``earlier``: the site id of the earlier campaign of the same site (the site config's ``earlier``), whose
    site frame truth/epoch.json relates this one's to (config/sites/<earlier>.yaml; none: the scene's frame)."""
    with single_threaded_blas():  # inherited by the forked workers
        return _simulate_campaign(sim, raw_dir, truth_dir, workers, earlier)


def single_threaded_blas():
    """Hold the BLAS libraries numpy and scipy loaded to one thread (threadpoolctl), restored on exit.

    The simulator's BLAS calls are (N, 3) @ (3, 3) products: a second BLAS thread only adds its start-up
    and busy-waiting, which on 2 shared cores (Embree's threads, a second worker) made them 10-30 times
    slower (0.2-0.3 s instead of 10 ms for a scan's points). One thread computes the same bytes: the split
    between threads is over rows, never inside a dot product. OPENBLAS_NUM_THREADS has no effect once
    numpy is imported, hence the library's runtime call.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1, user_api="blas")


def _simulate_campaign(sim: dict, raw_dir, truth_dir, workers: int, earlier: str | None = None) -> dict:
    from simulator import changes as epoch
    from simulator.scene import build_scene

    started = time.monotonic()
    compiling = compile_in_background()
    raw, truth = Path(raw_dir), Path(truth_dir)
    day_ids = [d["id"] for d in sim["days"]]
    rngs = _streams(sim["seed"], ["scene", "tracking", "markers", "intrinsics"] + [f"{d}/{k}" for d in day_ids for k in ("camera", "robot", "encoder", "imu", "tracking", "calibration")])
    T_world_site = epoch.site_frame(sim.get("site_frame"))
    T_site_world = None if T_world_site is None else se3.inverse(T_world_site)
    later = "changes" in sim  # a later epoch: the scene with its changes, and the truth of them
    T_world_earlier = epoch.earlier_site_frame(earlier) if later else None
    scene = build_scene(sim["scene"], seed=sim.get("scene_seed", sim["seed"]))  # a later epoch keeps the earlier's scene
    if later:
        scene = epoch.apply_changes(scene, sim["changes"])
    log.info("scene: %d rooms, thinnest wall %.2f m, %d changes, built in %.1f s", len(scene.rooms), scene.thinnest_wall_m,
             len(scene.changes), time.monotonic() - started)  # fmt: skip
    _check_positions(scene, sim)

    spec = ScannerSpec.from_dict(sim["scanner"])
    c = sim["camera"]
    camera = cam.Camera.from_dslr(c["width_px"], c["focal_mm"], c["sensor_width_mm"], c["dist"], sensor_height_mm=c["sensor_height_mm"])
    # The camera's pixel rays (a second or more of OpenCV and numpy, which release the GIL) are computed on
    # the other core while this thread plans the campaign; _run_tasks waits for them before the fork.
    pool = ThreadPoolExecutor(1, thread_name_prefix="pixel-rays")
    rays = pool.submit(camera.pixel_rays)
    pool.shutdown(wait=False)  # its one thread ends with this job
    T_robot_scan = mount_transform(sim["mount"])
    params = robot.RobotParams.from_dict({k: v for k, v in sim["robot"].items() if k in ROBOT_KEYS})
    first = sim["days"][0]["scans"][0]["at"]
    nominal_start = sim["robot"].get("start", first)
    tracking_on = sim["tracking"]["enabled"]
    T_track_site, T_scan_sensor = tracking.default_T_track_site(), tracking.default_T_scan_sensor()

    # poses and paths are planned in the scene's frame (below, T_site_scan is T_world_scan) and written in the site's
    poses, cameras, calibration_truth = {}, {}, {}
    n_photos_total = 0
    tasks: list[tuple] = []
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
        _write_path(truth / "paths" / f"{d}.csv", traj, T_site_world)

        head_rows = []
        stop_T = {}
        for scan in day["scans"]:
            sid = scan["id"]
            x, y, yaw = stop_xyyaw[sid]
            T_site_scan = robot_pose(x, y, yaw) @ T_robot_scan
            poses[sid] = se3.to_rows(_in_site(T_site_world, T_site_scan))
            stop_T[sid] = T_site_scan
            t0 = traj.stops[sid][0]
            photos = []
            for k, angle in enumerate(cam.head_angles(c["photos_per_scan"])):
                t_photo = t0 + PHOTO_START_S + PHOTO_EVERY_S * k
                photos.append((f"{sid}_p{k}.jpg", float(angle), local_time(sim, day_index, t_photo).isoformat()))
                head_rows.append((sid, photos[-1][0], float(np.degrees(angle)), t_photo))
            tasks.append(("scan", sid, T_site_scan, T_scan_camera0, photos, gps_seconds(local_time(sim, day_index, t0 + SCAN_START_S))))
            n_photos_total += len(photos)

        if day_index == 0 and sim["calibration"]["intrinsic_photos"]:
            calibration_truth["intrinsics"] = _plan_intrinsic_photos(sim, scene, camera, robot_pose(*start) @ T_robot_scan, T_scan_camera0, tasks, rngs["intrinsics"])
        calibration_truth[d] = _plan_calibration(sim, day_index, scene, camera, T_scan_camera0, robot_pose(*start) @ T_robot_scan, head_rows, tasks, rngs[f"{d}/calibration"])
        cam.write_head_angle_log(raw / "logs" / d / "head_angles.csv", sorted(head_rows, key=lambda r: r[3]))
        if tracking_on:
            tparams = tracking.TrackingParams.from_dict({k: sim["tracking"][k] for k in ("noise_m", "noise_deg", "reflection_gain", "multipath_m", "multipath_deg")})
            logged = tracking.tracking_log(stop_T, traj.stops, T_track_site, T_scan_sensor, scene.windows, scene.chandeliers, tparams, rngs[f"{d}/tracking"])
            tracking.write_tracking(raw / "tracking" / f"{d}.csv", logged)

    rays.result()  # raises here if the distortion could not be inverted
    for proc in compiling:
        proc.join()  # its loops are in numba's cache now (a failed compile is redone, and raised, below)
    _run_tasks(tasks, scene, spec, camera, sim, raw, truth, workers, started)
    if tracking_on:
        markers = {m["id"]: m["centre"] for m in scene.markers}
        tracking.write_markers(raw / "tracking" / "markers.csv", tracking.markers_file(markers, T_track_site, rng=rngs["markers"]))
        # T_track_site above maps the scene's frame (the transmitters stand in the scene); the truth maps this site frame
        T_track_site_truth = T_track_site if T_world_site is None else T_track_site @ T_world_site
        write_json(truth / "tracking.json", {"T_track_site": se3.to_rows(T_track_site_truth), "T_scan_sensor": se3.to_rows(T_scan_sensor)})
    write_json(truth / "poses.json", poses)
    write_json(truth / "cameras.json", cameras)
    write_json(truth / "calibration.json", _calibration_in_site(calibration_truth, T_site_world))
    if later:
        _write_epoch(truth, scene, earlier, T_world_earlier, T_world_site)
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


def _in_site(T_site_world, T: np.ndarray) -> np.ndarray:
    """A pose in the scene's frame, in the site frame (unchanged, bits and all, with the identity frame)."""
    return T if T_site_world is None else T_site_world @ T


def planar(T: np.ndarray, x, y, yaw):
    """Ground-plane positions and headings moved by ``T`` (a rotation about z and a shift)."""
    R, t = T[:2, :2], T[:2, 3]
    return R[0, 0] * x + R[0, 1] * y + t[0], R[1, 0] * x + R[1, 1] * y + t[1], yaw + np.arctan2(R[1, 0], R[0, 0])


def _write_path(path: Path, traj, T_site_world=None) -> None:
    step = max(1, len(traj.t) // max(1, int(traj.t[-1] * 10)))  # 10 Hz is plenty for plots and checks
    x, y, yaw = traj.x[::step], traj.y[::step], traj.yaw[::step]
    if T_site_world is not None:  # the site frame's z axis is the scene's (site_frame is a yaw and a shift)
        x, y, yaw = planar(T_site_world, x, y, yaw)
    rows = {"t_s": traj.t[::step], "x_m": x, "y_m": y, "yaw_rad": yaw}
    write_log(path, "scanflow-true-path v1", {k: "%.6f" for k in rows}, rows)


def _calibration_in_site(calibration: dict, T_site_world) -> dict:
    """truth/calibration.json's captures (scanner and board poses, corners) in the site frame."""
    if T_site_world is None:
        return calibration
    out = {}
    for day, captures in calibration.items():
        if day == "intrinsics":  # board poses in the camera's frame
            out[day] = captures
            continue
        out[day] = {
            cid: dict(
                c,
                T_site_scan=se3.to_rows(T_site_world @ np.array(c["T_site_scan"])),
                T_site_board=se3.to_rows(T_site_world @ np.array(c["T_site_board"])),
                corners_site=se3.transform_points(T_site_world, np.array(c["corners_site"])).tolist(),
            )
            for cid, c in captures.items()
        }
    return out


def _write_epoch(truth: Path, scene, earlier, T_world_earlier, T_world_site) -> None:
    """truth/epoch.json (T_earlier_site) and truth/changes.json (every change in both site frames)."""
    from simulator import changes as epoch

    T_earlier_site = epoch.relative_frame(T_world_earlier, T_world_site)
    write_json(truth / "epoch.json", {"earlier": earlier, "T_earlier_site": se3.to_rows(T_earlier_site)})
    frames = {
        "earlier": np.eye(4) if T_world_earlier is None else se3.inverse(T_world_earlier),
        "site": np.eye(4) if T_world_site is None else se3.inverse(T_world_site),
    }
    write_json(
        truth / "changes.json",
        {
            "earlier": earlier,
            "T_earlier_site": se3.to_rows(T_earlier_site),
            "frames": "each change's geometry in the earlier campaign's site frame (earlier) and in this one's (site)",
            "kinds": {str(k): v for k, v in epoch.KINDS.items()},
            "changes": epoch.describe(scene.changes, frames),
        },
    )


def _plan_intrinsic_photos(sim, scene, camera, T_site_scan, T_scan_camera0, tasks, rng) -> dict:
    """Photos of the board close to the camera, filling 35-50 % of the image width, tilted 10-40 degrees, at places
    spread over the image (a 4 x 3 grid of targets) so that its corners reach the image's edges:
    what an intrinsic calibration needs to see the distortion."""
    cal = sim["calibration"]
    board_spec = {"type": "chessboard", "cols": cal["board_cols"], "rows": cal["board_rows"], "square_m": cal["square_m"]}
    centre_local = np.array([(cal["board_cols"] - 1) * cal["square_m"] / 2, (cal["board_rows"] - 1) * cal["square_m"] / 2, 0.0])
    board_w = (cal["board_cols"] + 1) * cal["square_m"]
    out = {}
    for k in range(cal["intrinsic_photos"]):
        gx, gy = k % 4, (k // 4) % 3
        for attempt in range(300):
            angle = 2 * np.pi * (k + rng.uniform()) / cal["intrinsic_photos"] if attempt < 150 else rng.uniform(0, 2 * np.pi)
            T_site_camera = T_site_scan @ cam.T_scan_camera_at(T_scan_camera0, angle)
            target = np.array([[(0.28 + 0.44 * (gx + rng.uniform()) / 4) * camera.width, (0.3 + 0.4 * (gy + rng.uniform()) / 3) * camera.height]])
            ray = np.append(camera.undistort_pixels(target)[0], 1.0)
            ray /= np.linalg.norm(ray)
            centre_cam = ray * camera.fx * board_w / (rng.uniform(*INTRINSIC_FILL) * camera.width)
            # Facing the camera, then tilted by 10-40 degrees about an axis in the board's plane.
            z = -ray
            x = np.cross([0.0, -1.0, 0.0], z)
            x /= np.linalg.norm(x)
            R = np.column_stack([x, np.cross(z, x), z])
            axis = R @ np.append(rng.normal(size=2), 0.0)
            R = se3.from_axis_angle(axis, np.radians(rng.uniform(*INTRINSIC_TILT_DEG)))[:3, :3] @ R
            T_camera_board = se3.make(R, centre_cam - R @ centre_local)
            board = dict(board_spec, T_site_board=se3.to_rows(T_site_camera @ T_camera_board))
            outline = _board_outline(board)
            # the free line of sight first: near the start pose's wall it fails 19 times in 20, and it is
            # the cheapest test (no test draws random numbers: their order changes no outcome)
            if not _unobstructed(scene, outline, [T_site_camera[:3, 3]]):
                continue
            uv, inside = camera.project(se3.transform_points(se3.inverse(T_site_camera), outline))
            # half the white margin in view too: a board cut at its squares is often not detected
            _, framed = camera.project(se3.transform_points(se3.inverse(T_site_camera), _board_outline(board, 0.5)))
            if inside.all() and framed.all():
                break
        else:
            raise ValueError(f"calibration: found no free place for intrinsic photo {k} in front of the camera")
        name = f"board_{k:02d}.jpg"
        t = -CALIBRATION_LEAD_S - 900.0 + 20.0 * k
        tasks.append(("intrinsic", name, T_site_camera, board, local_time(sim, 0, t).isoformat()))
        out[name] = {"T_camera_board": se3.to_rows(T_camera_board), "corners_px": uv[: cal["board_cols"] * cal["board_rows"]].tolist()}
    return out


def _plan_calibration(sim, day_index, scene, camera, T_scan_camera0, T_site_scan, head_rows, tasks, rng) -> dict:
    """Each morning: the board on its tripod at several places in front of the parked robot, a fine
    scan of its surroundings and a photo with the head turned towards it (rendered as tasks)."""
    cal = sim["calibration"]
    d = sim["days"][day_index]["id"]
    out = {}
    for j, cid in enumerate(capture_ids(sim, d)):
        # The camera centre once the head has turned to azimuth az (the board must be in its view too).
        camera_at = lambda az: (T_site_scan @ cam.T_scan_camera_at(T_scan_camera0, az))[:3, 3]  # noqa: E731
        board, T_site_board, az, el = _place_board(scene, cal, T_site_scan, rng, j, viewpoints=[camera_at])
        t = -CALIBRATION_LEAD_S + 120.0 * j
        name = f"{cid}_p0.jpg"
        head_rows.append((cid, name, float(np.degrees(az)), t + 60))
        T_site_camera = T_site_scan @ cam.T_scan_camera_at(T_scan_camera0, az)
        corners = scene.chessboard_corners(board)
        uv, inside = camera.project(se3.transform_points(se3.inverse(T_site_camera), corners))
        photo = (name, az, local_time(sim, day_index, t + 60).isoformat())
        tasks.append(("capture", cid, T_site_scan, T_scan_camera0, [photo], gps_seconds(local_time(sim, day_index, t)), board, az, el, d))
        out[cid] = {
            "T_site_scan": se3.to_rows(T_site_scan),
            "T_site_board": se3.to_rows(T_site_board),
            "head_angle_rad": float(az),
            "corners_site": corners.tolist(),
            "corners_px": uv.tolist(),
            "corners_in_photo": int(inside.sum()),
            "board": {k: board[k] for k in ("cols", "rows", "square_m")},
        }
    return out


_SCENE = None  # the scene of the running campaign, inherited by forked workers


def compile_in_background() -> list:
    """Start two forked processes that compile the simulator's loops into numba's disk cache, half each,
    while this one builds the scene and plans the campaign: on a fresh machine compiling them takes about
    16 s on one core. Nothing is started without a cache folder, or once this kernels.py's loops are in the
    cache (kernels.compiled_stamp): later runs only load them, in about a second."""
    from simulator import kernels
    from simulator.scene import compile_texture_loops

    if not kernels.CACHED or kernels.compiled_stamp().exists():  # nothing to gain when they only load
        return []
    procs = [multiprocessing.get_context("fork").Process(target=compile_texture_loops, args=(k,), daemon=True) for k in (0, 1)]
    for proc in procs:
        proc.start()
    return procs


def _run_tasks(tasks, scene, spec, camera, sim, raw, truth, workers, started) -> None:
    """Scans, photos and calibration captures, independent of each other: run in ``workers`` processes."""
    from simulator import kernels
    from simulator.scene import compile_texture_loops, set_ray_threads

    global _SCENE
    _SCENE = scene
    # The longest first, so that the two workers finish together (each task writes only its own files
    # from its own random stream: the order changes nothing in them).
    scan_rays = int(np.prod(ray_grid(spec)[3]))
    order = sorted(range(len(tasks)), key=lambda i: -_task_rays(tasks[i], scan_rays, camera, sim))
    jobs = [(tasks[i], spec, camera, sim, raw, truth) for i in order]
    camera.pixel_rays()  # cached: computed once here, inherited by the forked workers
    scene.cast(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))  # and the ray-casting structure
    compile_texture_loops()  # and the compiled texture loops (whatever material the first triangle has)
    kernels.mark_compiled()
    if workers > 1:
        with multiprocessing.get_context("fork").Pool(workers, initializer=set_ray_threads, initargs=(1,)) as pool:
            for done, name in enumerate(pool.imap(_run_task, jobs), 1):
                log.info("%s written (%d/%d, %.0f s)", name, done, len(jobs), time.monotonic() - started)
    else:
        for done, job in enumerate(jobs, 1):
            log.info("%s written (%d/%d, %.0f s)", _run_task(job), done, len(jobs), time.monotonic() - started)
    _SCENE = None


def _task_rays(task, scan_rays: int, camera, sim) -> int:
    """Rays a task casts (photos, scan, visibility of the scan's points from each photo): its cost."""
    pixels = camera.width * camera.height
    if task[0] == "intrinsic":
        return 2 * pixels  # the board's area sampled 9 times
    n_photos = len(task[4])
    if task[0] == "capture":
        side = sim["calibration"]["window_deg"] / sim["calibration"]["step_deg"] + 1
        return int(side * side) + n_photos * pixels * 3 // 2
    return scan_rays * (1 + n_photos) + n_photos * pixels


def _run_task(job) -> str:
    task, spec, camera, sim, raw, truth = job
    if task[0] == "intrinsic":
        _, name, T_site_camera, board, time_iso = task
        image = cam.render(_SCENE.with_objects([board], seed=sim["seed"]), camera, T_site_camera, rng=task_rng(sim["seed"], name),
                           area_box=_board_box(camera, T_site_camera, board))  # fmt: skip
        cam.write_jpeg(raw / "calibration" / "intrinsics" / name, image, time_iso=time_iso, focal_mm=sim["camera"]["focal_mm"])
        return f"intrinsic calibration photo {name}"
    kind, pid, T_site_scan, T_scan_camera0, photos, gps_time = task[:6]
    rng = task_rng(sim["seed"], pid)
    scene = _SCENE
    folder = raw / "photos" / pid
    if kind == "capture":
        board, az, el, day = task[6:]
        scene = scene.with_objects([board], seed=sim["seed"])
        half = sim["calibration"]["window_deg"] / 2
        spec = ScannerSpec(**{**spec.__dict__, "step_deg": sim["calibration"]["step_deg"], "azimuth_deg": (np.degrees(az) - half, np.degrees(az) + half), "elevation_deg": (np.degrees(el) - half, np.degrees(el) + half)})
        scan_path, folder = raw / "calibration" / day / f"{pid}.e57", raw / "calibration" / day
    else:
        scan_path = raw / "scans" / f"{pid}.e57"
    sim_scan = simulate_scan(scene, T_site_scan, spec, rng)
    write_e57(scan_path, sim_scan, pid, spec=spec, gps_time_s=gps_time)
    visible = np.zeros((len(sim_scan.xyz), len(photos)), dtype=bool)
    for k, (name, angle, time_iso) in enumerate(photos):
        T_site_camera = T_site_scan @ cam.T_scan_camera_at(T_scan_camera0, angle)
        box = _board_box(camera, T_site_camera, task[6]) if kind == "capture" else None
        image = cam.render(scene, camera, T_site_camera, rng=rng, area_box=box)
        cam.write_jpeg(folder / name, image, time_iso=time_iso, focal_mm=sim["camera"]["focal_mm"])
        if kind == "scan":
            visible[:, k] = cam.visible_from(scene, camera, T_site_camera, sim_scan.true_site)
    changed = ""
    if kind == "scan":
        _, true_rgb = scene.surface(sim_scan.true_site, sim_scan.prim)
        write_npz(truth / "colour" / f"{pid}.npz", rgb=true_rgb, visible=np.packbits(visible, axis=1), photos=len(photos))
        if "changes" in sim:
            from simulator.changes import KINDS, point_truth

            change_m, point_kind = point_truth(scene, sim_scan.true_site, sim_scan.prim)
            write_npz(truth / "change" / f"{pid}.npz", change_m=change_m, kind=point_kind)
            counts = np.bincount(point_kind, minlength=len(KINDS))
            changed = " (" + ", ".join(f"{KINDS[k]} {counts[k]}" for k in range(1, len(KINDS))) + ")"
    return f"{pid}: {len(sim_scan.xyz)} points{changed}, {len(photos)} photos"


def _unobstructed(scene, points: np.ndarray, viewpoints) -> bool:
    """Nothing of the scene lies between any viewpoint and any of ``points`` (the board is not in ``scene``)."""
    for origin in viewpoints:
        vec = points - origin
        dist = np.linalg.norm(vec, axis=1)
        hits = scene.cast(np.broadcast_to(origin, vec.shape), vec / dist[:, None])
        if np.any(hits.t < dist + 0.05):  # also keeps the board 5 cm clear of anything behind it
            return False
    return True


def _board_box(camera, T_site_camera, board: dict, margin_px: float = 4.0):
    """The pixel box (u0, v0, u1, v1) around a calibration board in a photo, where the photo integrates
    over each pixel's area (cam.render); None when the board is not wholly in front of the camera."""
    points = se3.transform_points(se3.inverse(T_site_camera), _board_outline(board))
    if np.any(points[:, 2] <= 0):
        return None
    uv, _ = camera.project(points)
    if not np.isfinite(uv).all():
        return None
    (u0, v0), (u1, v1) = uv.min(axis=0) - margin_px, uv.max(axis=0) + margin_px
    return u0, v0, u1, v1


def _board_outline(board: dict, margin_share: float = 0.0) -> np.ndarray:
    """Inner corners plus the four outer corners of the squares, moved out by ``margin_share`` of the
    white margin around them (detectors need some of it in view), in the site frame."""
    from simulator.scene import chessboard_corners

    T = np.asarray(board["T_site_board"], dtype=float)
    corners = chessboard_corners({**board, "T_site_board": T})  # an array pose: a board built here, not validated again
    sq, cols, rows = board["square_m"], board["cols"], board["rows"]
    e = sq + margin_share * board.get("margin_m", BOARD_MARGIN_M)
    outer = np.array([[-e, -e, 0], [(cols - 1) * sq + e, -e, 0], [-e, (rows - 1) * sq + e, 0], [(cols - 1) * sq + e, (rows - 1) * sq + e, 0]], dtype=float)
    return np.vstack([corners, se3.transform_points(T, outer)])


def _place_board(scene, cal, T_site_scan, rng, j, viewpoints=()):
    """A board pose facing the scanner, fully in view of the scanner and ``viewpoints`` (the camera
    centres that will photograph it) with free space behind it; (object, T_site_board, az, el)."""
    cols, rows, sq = cal["board_cols"], cal["board_rows"], cal["square_m"]
    centre_local = np.array([(cols - 1) * sq / 2, (rows - 1) * sq / 2, 0.0])
    n = max(cal["captures_per_day"], 1)
    for attempt in range(400):
        # First within this capture's slot of the field in front of the robot, then anywhere in it.
        slot = (j + rng.uniform(0.1, 0.9)) / n if attempt < 100 else rng.uniform()
        az = np.radians(-50 + 100 * slot)
        dist = rng.uniform(*cal["distance_m"])
        dir_scan = np.array([np.cos(az), np.sin(az), 0.0])
        dir_site = T_site_scan[:3, :3] @ dir_scan
        origin = T_site_scan[:3, 3]
        hit = scene.cast(origin[None], dir_site[None])
        if not hit.t[0] > dist + 0.6:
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
        if not _unobstructed(scene, _board_outline(board), [origin, *[v(az) for v in viewpoints]]):
            continue
        # The scan window is centred in the scanner frame: express the board direction there.
        local = se3.transform_points(se3.inverse(T_site_scan), centre[None])[0]
        return board, T_site_board, float(np.arctan2(local[1], local[0])), float(np.arctan2(local[2], np.hypot(local[0], local[1])))
    raise ValueError("calibration: found no free place for the board in front of the robot's start pose")
