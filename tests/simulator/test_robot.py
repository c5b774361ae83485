"""The simulated robot: routes through doors, motion, and wheel/IMU logs that dead reckoning can undo."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import imu as imu_driver, scan_stops, wheels
from simulator import robot
from scanflow import odometry

# Three rooms with 0.2 m walls: A in the middle of an L, B east of A, C north of A; no door B-C.
ROOMS = [
    {"id": "A", "x": [0.0, 10.0], "y": [0.0, 8.0], "floor_z": 0.0, "height_m": 4.0, "outdoor": False},
    {"id": "B", "x": [10.2, 20.0], "y": [0.0, 8.0], "floor_z": 0.0, "height_m": 4.0, "outdoor": False},
    {"id": "C", "x": [0.0, 10.0], "y": [8.2, 16.0], "floor_z": 0.0, "height_m": 4.0, "outdoor": False},
]
DOORS = [{"at": [10.1, 4.0], "width_m": 1.0, "height_m": 2.1}, {"at": [5.0, 8.1], "width_m": 1.0, "height_m": 2.1}]
BASE = (2.0, 2.0, 0.0)
SCANS = [
    ("s0", 8.0, 6.0, 0.5),
    ("s1", 3.0, 12.0, 2.0),
    ("s2", 15.0, 6.0, -1.0),
    ("s3", 18.0, 2.0, 0.3),
    ("s4", 2.0, 3.0, 3.0),
]
SLIPPERY = [{"x": [12.0, 20.0], "y": [0.0, 8.0], "slip": 0.15}]  # the floor of room B
NOISE_FREE = robot.RobotParams(wheel_scale_sigma=0.0, gyro_bias_rad_s=0.0, gyro_bias_walk=0.0, gyro_noise=0.0)


def day(params, seed=7):
    rng = np.random.default_rng(seed)
    start = robot.day_start_pose(BASE, rng)
    legs, here = [], start[:2]
    for _, x, y, _ in SCANS:
        legs.append(robot.plan_route(ROOMS, DOORS, here, (x, y)))
        here = np.array([x, y])
    stops = [{"id": i, "yaw": yaw, "xy": (x, y)} for i, x, y, yaw in SCANS]
    return start, legs, robot.drive(legs, stops, params, rng, start_yaw=start[2]), rng


def dead_reckon(enc, p, start, imu=None):
    rate = (imu["yaw_rate_rad_s"], imu["t_s"]) if imu is not None else (None, None)
    return odometry.integrate_wheels(
        enc["t_s"],
        enc["left_ticks"],
        enc["right_ticks"],
        p.wheel_diameter_m,
        p.rotations_per_tick,
        p.wheel_base_m,
        *rate,
        start=start,
    )


def errors_at_stops(traj, track):
    """Position (m) and heading (deg) error of an odometry track at the middle of every stop."""
    mid = np.array([0.5 * (a + b) for a, b in traj.stops.values()])
    x, y, th = odometry.pose_at(mid, traj.t, *track)
    true = traj.evaluate(mid)
    dyaw = np.angle(np.exp(1j * (th - true["yaw"])))
    return np.hypot(x - true["x"], y - true["y"]), np.degrees(np.abs(dyaw))


def test_route_through_doors():
    route = robot.plan_route(ROOMS, DOORS, (2.0, 14.0), (18.0, 2.0))  # C -> A -> B: two doors
    assert np.allclose(route[0], (2.0, 14.0)) and np.allclose(route[-1], (18.0, 2.0))
    assert robot._inside(route, ROOMS).any(axis=1).all(), "every waypoint lies in a room rectangle"
    for door in DOORS:
        c = np.array(door["at"])
        a, b = route[:-1], route[1:]
        u = np.clip(np.einsum("ij,ij->i", c - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
        assert np.min(np.linalg.norm(a + u[:, None] * (b - a) - c, axis=1)) < 1e-9, f"route misses door {c}"
    # every segment stays inside one room, or is the straight passage through a door
    for a, b in zip(route[:-1], route[1:]):
        ends = robot._inside(np.array([a, b]), ROOMS)
        assert (ends[0] & ends[1]).any() or np.isclose(np.linalg.norm(b - a), 2 * robot.DOOR_CLEARANCE_M)
    # within one room: the straight line
    assert robot.plan_route(ROOMS, DOORS, (1, 1), (9, 7)).tolist() == [[1, 1], [9, 7]]


def test_route_errors():
    with pytest.raises(ValueError, match=r"no route from \(15.000, 6.000\) to \(3.000, 12.000\)"):
        robot.plan_route(ROOMS, DOORS[:1], (15, 6), (3, 12))  # C has no door left
    with pytest.raises(ValueError, match=r"goal point \(30.000, 1.000\) is in no room"):
        robot.plan_route(ROOMS, DOORS, (1, 1), (30, 1))
    with pytest.raises(ValueError, match=r"door at \(15.000, 4.000\)"):
        robot.plan_route(ROOMS, [{"at": [15.0, 4.0], "width_m": 1, "height_m": 2}], (1, 1), (2, 2))


def test_noise_free_odometry_returns_the_true_path():
    start, legs, traj, rng = day(NOISE_FREE)
    path = sum(float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1))) for w in legs)
    turns = sum(len(w) - 1 for w in legs)
    assert path > 30 and turns >= 8 and traj.s[-1] == pytest.approx(path)
    enc = robot.encoder_log(traj, NOISE_FREE, [], rng)
    imu = robot.imu_log(traj, NOISE_FREE, rng)
    for name, track in (
        ("wheels", dead_reckon(enc, NOISE_FREE, start)),
        ("wheels+imu", dead_reckon(enc, NOISE_FREE, start, imu)),
    ):
        pos, head = errors_at_stops(traj, track)
        assert (
            pos.max() < 0.01 and head.max() < 0.1
        ), f"{name}: {pos.max() * 1000:.2f} mm, {head.max():.4f} deg over {path:.1f} m"


def test_imu_helps_on_slippery_floors():
    p = robot.RobotParams()  # default sensor noise: scale errors, gyro bias, walk and noise
    start, legs, traj, rng = day(p)
    enc = robot.encoder_log(traj, p, SLIPPERY, rng)
    imu = robot.imu_log(traj, p, rng)
    wheel_only = np.degrees(abs(dead_reckon(enc, p, start)[2][-1] - traj.yaw[-1]))
    with_imu = np.degrees(abs(dead_reckon(enc, p, start, imu)[2][-1] - traj.yaw[-1]))
    assert (
        with_imu < 0.5 * wheel_only
    ), f"heading error at the end: wheels only {wheel_only:.2f} deg, with IMU {with_imu:.2f} deg"
    # and the slip is what hurts the wheels: the same day on a dry floor
    dry = np.degrees(
        abs(dead_reckon(robot.encoder_log(traj, p, [], np.random.default_rng(1)), p, start)[2][-1] - traj.yaw[-1])
    )
    assert dry < wheel_only, f"dry floor {dry:.2f} deg, slippery {wheel_only:.2f} deg"


def write_day(tmp_path, seed):
    p = robot.RobotParams()
    _, _, traj, rng = day(p, seed)
    enc = robot.encoder_log(traj, p, SLIPPERY, rng)
    imu = robot.imu_log(traj, p, rng)
    truth = robot.write_logs(tmp_path / str(seed), "day1", traj, enc, imu, traj.stops)
    folder = tmp_path / str(seed) / "day1"
    return (
        {name: (folder / name).read_bytes() for name in ("wheels.csv", "imu.csv", "scans.csv")},
        truth,
        traj,
        enc,
        imu,
    )


def test_logs_deterministic_and_readable(tmp_path):
    a, truth, traj, enc, imu = write_day(tmp_path / "a", 3)
    b, _, _, _, _ = write_day(tmp_path / "b", 3)
    c, _, _, _, _ = write_day(tmp_path / "c", 4)
    assert a == b
    assert all(a[name] != c[name] for name in a)
    folder = tmp_path / "a" / "3" / "day1"
    w = wheels.read(folder / "wheels.csv")
    np.testing.assert_array_equal(w["left_ticks"], enc["left_ticks"])
    np.testing.assert_allclose(imu_driver.read(folder / "imu.csv")["yaw_rate_rad_s"], imu["yaw_rate_rad_s"], atol=1e-9)
    stops = scan_stops.read(folder / "scans.csv")
    assert list(stops) == [s[0] for s in SCANS]
    for scan_id, _x, _y, yaw in SCANS:
        x, y, yaw_mid = truth[scan_id]
        assert (x, y) == pytest.approx((_x, _y), abs=1e-9) and np.cos(yaw_mid - yaw) == pytest.approx(1.0)
        t0, t1 = stops[scan_id]
        assert 55 - 1e-6 <= t1 - t0 <= 65 + 1e-6
        still = (traj.t >= t0) & (traj.t <= t1)
        assert np.ptp(w["left_ticks"][still]) == 0 and np.ptp(w["right_ticks"][still]) == 0  # it stands while scanning


def test_day_start_jitter_within_bounds():
    rng = np.random.default_rng(11)
    poses = np.array([robot.day_start_pose(BASE, rng) for _ in range(500)])
    offset = np.hypot(poses[:, 0] - BASE[0], poses[:, 1] - BASE[1])
    dyaw = np.degrees(np.abs(poses[:, 2] - BASE[2]))
    assert offset.max() <= 0.3 and dyaw.max() <= 5.0
    assert offset.min() > 0 and offset.max() > 0.25 and dyaw.max() > 4.5  # near, not at, the base pose
