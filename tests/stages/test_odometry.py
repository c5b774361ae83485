"""The odometry stage: dead reckoning of a known drive, day starts, anchoring, and the demo's logs."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers import csv_log, imu, scan_stops, wheels
from scanflow import se3

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "odometry.py"
ROBOT = {"wheel_diameter_m": 0.26, "counts_per_rev": 4096, "wheel_base_m": 0.48, "mount": {"height_m": 1.1, "tilt_deg": 0}}


def write_day(folder: Path, drive, stops: dict, rate_bias=0.0):
    """A day's logs from (t, v, omega) segments: exact ticks of a differential drive, an exact gyro."""
    folder.mkdir(parents=True, exist_ok=True)
    dt = 0.01
    t, v, w = [], [], []
    now = 0.0
    for duration, speed, turn in drive:
        n = int(round(duration / dt))
        t += list(now + dt * np.arange(n))
        v += [speed] * n
        w += [turn] * n
        now += n * dt
    t, v, w = np.array(t), np.array(v), np.array(w)
    per_tick = np.pi * ROBOT["wheel_diameter_m"] / ROBOT["counts_per_rev"]
    left = np.floor(np.cumsum((v - w * ROBOT["wheel_base_m"] / 2) * dt) / per_tick).astype(int)
    right = np.floor(np.cumsum((v + w * ROBOT["wheel_base_m"] / 2) * dt) / per_tick).astype(int)
    csv_log.write_log(folder / "wheels.csv", wheels.TAG, wheels.FORMATS, {"t_s": t, "left_ticks": left, "right_ticks": right})
    csv_log.write_log(folder / "imu.csv", imu.TAG, imu.FORMATS, {"t_s": t, "yaw_rate_rad_s": w + rate_bias})
    ids = list(stops)
    csv_log.write_log(folder / "stops.csv", scan_stops.TAG, scan_stops.FORMATS,
                      {"scan_id": ids, "t_start_s": [stops[s][0] for s in ids], "t_end_s": [stops[s][1] for s in ids]})  # fmt: skip


def run(tmp_path, days, logs, prior=None):
    (tmp_path / "days.json").write_text(json.dumps(days))
    (tmp_path / "robot.json").write_text(json.dumps(ROBOT))
    ref = days[0]["scans"][0]
    (tmp_path / "prior.json").write_text(json.dumps(prior or {ref: se3.to_rows(np.eye(4))}))
    cmd = [sys.executable, str(SCRIPT), "--logs", *[f"{d}={p}" for d, p in logs.items()], "--days", str(tmp_path / "days.json"),
           "--robot", str(tmp_path / "robot.json"), "--prior", str(tmp_path / "prior.json"),
           "--out-poses", str(tmp_path / "odometry.json"), "--out-report", str(tmp_path / "report.json")]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True)


def test_square_drive_and_a_second_day(tmp_path):
    """Drive 2 m, turn 90 deg left, drive 1 m: the scans land where the geometry says, to 1 cm / 0.1 deg;
    day 2 starts at its configured start pose."""
    turn = np.pi / 2 / 4.0  # 90 deg over 4 s
    drive = [(2, 0, 0), (4, 0.5, 0), (2, 0, 0), (4, 0, turn), (2, 0, 0), (2, 0.5, 0), (2, 0, 0)]
    write_day(tmp_path / "d1", drive, {"s0": (0.2, 1.8), "s1": (6.2, 7.8), "s2": (16.2, 17.8)})
    write_day(tmp_path / "d2", [(2, 0, 0), (2, 0.5, 0), (2, 0, 0)], {"s3": (0.2, 1.8), "s4": (4.2, 5.8)})
    days = [{"id": "d1", "start": [0, 0, 0], "scans": ["s0", "s1", "s2"]}, {"id": "d2", "start": [5, 5, 90], "scans": ["s3", "s4"]}]
    proc = run(tmp_path, days, {"d1": tmp_path / "d1", "d2": tmp_path / "d2"})
    assert proc.returncode == 0, proc.stderr
    poses = {s: np.array(T) for s, T in json.loads((tmp_path / "odometry.json").read_text()).items()}
    # anchored at the reference (identity): the mount height is shifted out with it
    expect = {"s0": (0, 0, 0), "s1": (2, 0, 0), "s2": (2, 1, 90), "s3": (5, 5, 90), "s4": (5, 6, 90)}
    for s, (x, y, yaw) in expect.items():
        assert np.allclose(poses[s][:3, 3], [x, y, 0], atol=0.01), (s, poses[s][:3, 3])
        assert np.degrees(se3.rotation_angle(poses[s][:3, :3])) == pytest.approx(yaw, abs=0.1)
    report = json.loads((tmp_path / "report.json").read_text())
    # turning in place, the ticks of the two wheels alternate: half-tick steps add 2 cm of "path"
    assert report["days"]["d1"]["imu"]["path_m"] == pytest.approx(3.0, abs=0.03)
    assert report["days"]["d1"]["wheels"]["turn_deg"] == pytest.approx(90, abs=1.0)  # same tick alternation


def test_gyro_bias_is_removed_during_stops(tmp_path):
    """A gyro bias of 0.002 rad/s over the stops would turn the heading; the still intervals remove it."""
    drive = [(30, 0, 0), (4, 0.5, 0), (30, 0, 0), (4, 0.5, 0), (30, 0, 0)]
    write_day(tmp_path / "d1", drive, {"s0": (1, 29), "s1": (35, 63), "s2": (69, 97)}, rate_bias=0.002)
    proc = run(tmp_path, [{"id": "d1", "start": None, "scans": ["s0", "s1", "s2"]}], {"d1": tmp_path / "d1"})
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    yaw = np.degrees(se3.rotation_angle(np.array(report["poses_imu"]["s2"])[:3, :3]))
    assert yaw < 0.05 and np.allclose(np.array(report["poses_imu"]["s2"])[:3, 3], [4, 0, 0], atol=0.01)


def test_missing_stop_is_named(tmp_path):
    write_day(tmp_path / "d1", [(2, 0, 0), (2, 0.5, 0)], {"s0": (0.2, 1.8)})
    proc = run(tmp_path, [{"id": "d1", "start": [0, 0, 0], "scans": ["s0", "s1"]}], {"d1": tmp_path / "d1"})
    assert proc.returncode == 2 and "stops.csv" in proc.stderr and "s1" in proc.stderr
    assert not (tmp_path / "odometry.json").exists() and not (tmp_path / "report.json").exists()


def test_demo_imu_beats_wheels(tmp_path):
    """On the demo's logs (slippery floor in the tablinum) the IMU improves the heading: smaller median error."""
    demo = REPO / "results" / "demo"
    if not (demo / "import" / "logs" / "day1").is_dir():
        pytest.skip("the demo has not been run: `make demo` first")
    from scanflow.config import load_site
    from scanflow.pose_errors import source_errors

    config = load_site(REPO / "config" / "sites" / "demo.yaml")
    days = [{"id": d["id"], "start": d["start"], "scans": [s["id"] for s in d["scans"]]} for d in config["days"]]
    proc = run(tmp_path, days, {d["id"]: demo / "import" / "logs" / d["id"] for d in days})
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    truth = {s: np.array(T) for s, T in json.loads((demo / "truth" / "poses.json").read_text()).items()}
    errors = {v: source_errors({s: np.array(T) for s, T in report[f"poses_{v}"].items()}, truth, "scan000")
              for v in ("wheels", "imu")}  # fmt: skip
    # day 1 alone (day 2 adds the unknown few-decimetre parking offset to both)
    day1 = ["scan001", "scan002", "scan003"]
    wheels_rot = np.median([errors["wheels"]["per_scan"][s]["rot_err_deg"] for s in day1])
    imu_rot = np.median([errors["imu"]["per_scan"][s]["rot_err_deg"] for s in day1])
    assert imu_rot < wheels_rot
    assert errors["imu"]["trans_err_m"]["median"] < 1.0
