"""The raw layout of a simulated site: what its campaign will write, known before anything is simulated
(the site's days with their scans, photos, logs and calibration captures; docs/simulation.md).

This is the whole interface between the workflow and the simulator (the top-level ``simulator``
package, which scanflow never imports):
- the config loader turns a site's ``simulation`` block into the ``days``, ``camera`` and ``robot``
  sections every site has (``derive_days``, ``derive_camera``, ``derive_robot``);
- the ``simulate`` rule declares ``raw_files`` and ``truth_files`` as its outputs;
- the simulator writes exactly those files, naming captures and dates with ``capture_ids`` and ``day_date``.

Pure and cheap (no geometry): the workflow derives its DAG from it when it reads the site config.
"""

from __future__ import annotations

import math

import datetime as dt


def capture_ids(sim: dict, day_id: str) -> list[str]:
    """Calibration capture ids of one day."""
    return [f"{day_id}-cal{j}" for j in range(sim["calibration"]["captures_per_day"])]


def photo_files(folder: str, stem: str, count: int) -> list[str]:
    return [f"{folder}/{stem}_p{k}.jpg" for k in range(count)]


def day_date(sim: dict, index: int) -> str:
    start = dt.date.fromisoformat(sim["start_date"])
    return (start + dt.timedelta(days=index)).isoformat()


def start_in_site(start, site_frame: dict | None) -> list[float]:
    """The robot's nominal start [x, y, yaw_deg], given in the scene's frame, in the campaign's site frame
    (``simulation.site_frame``: where the site frame sits in the scene; the days' ``start`` is site frame)."""
    x, y, yaw = (float(v) for v in start)
    if not site_frame:
        return [x, y, yaw]
    x0, y0 = (float(v) for v in site_frame.get("at", [0.0, 0.0, 0.0])[:2])
    turn = float(site_frame.get("yaw_deg", 0.0))
    c, s = math.cos(math.radians(turn)), math.sin(math.radians(turn))
    dx, dy = x - x0, y - y0
    return [c * dx + s * dy, -s * dx + c * dy, yaw - turn]


def derive_days(sim: dict) -> list[dict]:
    """The ``days`` section of the site config for a (schema-validated) ``simulation`` block."""
    n_photos = sim["camera"]["photos_per_scan"]
    tracking = sim["tracking"]["enabled"]
    days = []
    for index, day in enumerate(sim["days"]):
        d = day["id"]
        logs = {
            "wheels": {"file": f"logs/{d}/wheels.csv", "driver": "wheels"},
            "imu": {"file": f"logs/{d}/imu.csv", "driver": "imu"},
            "stops": {"file": f"logs/{d}/scans.csv", "driver": "scan-stops"},
            "head_angles": {"file": f"logs/{d}/head_angles.csv", "driver": "head-angles"},
        }
        if tracking:
            logs["tracking"] = {"file": f"tracking/{d}.csv", "driver": "tracking"}
            logs["markers"] = {"file": "tracking/markers.csv", "driver": "markers"}
        days.append(
            {
                "id": d,
                "date": day_date(sim, index),
                # the operator knows where the robot is parked each morning, not the few cm and degrees it is off
                "start": start_in_site(sim["robot"].get("start", sim["days"][0]["scans"][0]["at"]), sim.get("site_frame")),
                "scans": [
                    {
                        "id": s["id"],
                        "scan": {"file": f"scans/{s['id']}.e57", "driver": "e57"},
                        "photos": {"files": photo_files(f"photos/{s['id']}", s["id"], n_photos)},
                    }
                    for s in day["scans"]
                ],
                "logs": logs,
                "calibration": [
                    {
                        "id": c,
                        "scan": {"file": f"calibration/{d}/{c}.e57", "driver": "e57"},
                        "photos": {"files": photo_files(f"calibration/{d}", c, 1)},
                    }
                    for c in capture_ids(sim, d)
                ],
            }
        )
    return days


def derive_camera(sim: dict) -> dict:
    """The ``camera`` section of the site config: the board and the intrinsic calibration photos."""
    cal = sim["calibration"]
    camera = {"board": {"cols": cal["board_cols"], "rows": cal["board_rows"], "square_m": cal["square_m"]}}
    if cal["intrinsic_photos"]:
        camera["intrinsic_photos"] = {"files": [f"calibration/intrinsics/board_{k:02d}.jpg" for k in range(cal["intrinsic_photos"])]}
    return camera


def derive_robot(sim: dict) -> dict:
    """The ``robot`` section of the site config: the platform's wheel geometry and the scanner mount."""
    r, m = sim["robot"], sim["mount"]
    return {
        "wheel_diameter_m": r["wheel_diameter_m"],
        "counts_per_rev": r["counts_per_rev"],
        "wheel_base_m": r["wheel_base_m"],
        "mount": {"height_m": m["height_m"], "tilt_deg": m["tilt_deg"]},
    }


def raw_files(days: list[dict], camera: dict | None = None) -> list[str]:
    """Every raw file the simulation writes (relative to raw_dir), for the `simulate` rule's outputs."""
    files: list[str] = list((camera or {}).get("intrinsic_photos", {}).get("files", []))
    for day in days:
        for scan in day["scans"] + day["calibration"]:
            files.append(scan["scan"]["file"])
            files.extend(scan.get("photos", {}).get("files", []))
        files.extend(log["file"] for log in day["logs"].values())
    return sorted(set(files))


def truth_files(days: list[dict], tracking: bool, changes: bool = False) -> list[str]:
    """Every ground-truth file (relative to truth/); only the evaluate stage reads them. ``changes``: a
    later epoch (``simulation.changes``) adds the epoch, its changes and each scan's per-point change."""
    files = ["poses.json", "cameras.json", "scenario.json", "calibration.json"]
    files += [f"colour/{s['id']}.npz" for day in days for s in day["scans"]]
    files += [f"paths/{day['id']}.csv" for day in days]
    if tracking:
        files.append("tracking.json")
    if changes:
        files += ["epoch.json", "changes.json"] + [f"change/{s['id']}.npz" for day in days for s in day["scans"]]
    return files
