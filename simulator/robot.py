"""The robot: routes through doors, differential-drive motion, wheel-encoder and IMU logs.

Frames (simulator/__init__.py): site frame z up; robot x forward, y left, z up; yaw about +z,
counter-clockwise seen from above, so the right wheel runs faster in a left turn. Time starts at 0 at
the day's start. The scene is passed in as plain structures (``rooms``, ``doors``), never imported.

The robot moves in two kinds of pieces only, as a differential drive without a planner does: turn
in place, then drive straight. Both have acceleration ramps, so wheel speeds and the yaw rate are
continuous (a step in the yaw rate would make the trapezoid integral of a perfect gyro wrong by up to
omega*dt/2 per turn).
"""

from __future__ import annotations

import dataclasses
import heapq
from pathlib import Path

import numpy as np

from drivers import csv_log, imu as imu_driver, scan_stops as stops_driver, wheels as wheels_driver
from simulator import params_from_dict

DOOR_CLEARANCE_M = 0.6
_TOL = 1e-9

HOLD, STRAIGHT, TURN = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class RobotParams:
    """Motion and sensor parameters of one robot (defaults: SENSORS.md's Volksbot-like platform)."""

    speed_m_s: float = 0.5
    accel_m_s2: float = 0.5
    turn_rate_deg_s: float = 45.0
    turn_accel_deg_s2: float = 90.0
    stop_s: float = 60.0  # scanning and photos
    stop_jitter_s: float = 5.0  # each stop lasts stop_s +- this (uniform): scans do not take equally long
    start_idle_s: float = 2.0  # the control program starts before the robot moves
    rate_hz: float = 100.0  # true pose and encoder samples
    wheel_diameter_m: float = 0.26
    counts_per_rev: int = 4096  # f = 1 / counts_per_rev wheel rotations per tick
    wheel_base_m: float = 0.48
    wheel_scale_sigma: float = 1e-3  # per-wheel scale error (tyre diameter, load)
    slip_correlation_s: float = 1.0  # a spinning wheel keeps its slip factor this long
    imu_rate_hz: float = 100.0
    gyro_bias_rad_s: float = 0.002  # sigma of the turn-on bias, drawn per day
    gyro_bias_walk: float = 1e-4  # rad/s/sqrt(s)
    gyro_noise: float = 0.002  # rad/s, white, per sample

    @property
    def rotations_per_tick(self) -> float:
        return 1.0 / self.counts_per_rev

    @classmethod
    def from_dict(cls, values: dict | None) -> "RobotParams":
        """Parameters from a config mapping; unknown keys are refused (ValueError naming them)."""
        return params_from_dict(cls, values, "robot")


# ---------------------------------------------------------------------------------------------- routes


def _inside(points: np.ndarray, rooms: list[dict]) -> np.ndarray:
    """(N, R) bool: point n lies in room rectangle r (boundary included)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    x0 = np.array([min(r["x"]) for r in rooms])
    x1 = np.array([max(r["x"]) for r in rooms])
    y0 = np.array([min(r["y"]) for r in rooms])
    y1 = np.array([max(r["y"]) for r in rooms])
    px, py = p[:, :1], p[:, 1:2]
    return (px >= x0 - _TOL) & (px <= x1 + _TOL) & (py >= y0 - _TOL) & (py <= y1 + _TOL)


def door_normal(door: dict, rooms: list[dict], clearance_m: float = DOOR_CLEARANCE_M) -> np.ndarray:
    """Unit normal of the wall a door is in: the axis along which its two sides lie in two rooms."""
    c = np.asarray(door["at"], dtype=float)[:2]
    candidates = []
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
        inside = _inside(np.array([c - clearance_m * axis, c + clearance_m * axis]), rooms)
        a, b = set(np.flatnonzero(inside[0])), set(np.flatnonzero(inside[1]))
        if a and b and not (a & b):
            # tie-break (a door near a corner): the wall whose edge line passes nearest the door
            k = 0 if axis[0] else 1
            edges = [v for r in sorted(a | b) for v in rooms[r][("x", "y")[k]]]
            candidates.append((min(abs(c[k] - e) for e in edges), k, axis))
    if not candidates:
        raise ValueError(
            f"door at ({c[0]:.3f}, {c[1]:.3f}) does not lie between two rooms: its sides {clearance_m} m either way "
            "are not inside two different room rectangles"
        )
    return min(candidates, key=lambda item: item[:2])[2]


def plan_route(
    rooms: list[dict], doors: list[dict], start_xy, goal_xy, clearance_m: float = DOOR_CLEARANCE_M
) -> np.ndarray:
    """Shortest polyline (K, 2) from start to goal through free space (rooms are convex rectangles).

    Graph: start, goal, and per door its centre and two points ``clearance_m`` either side of it
    (perpendicular to its wall); an edge joins two nodes in the same room rectangle (a straight line
    inside a convex room is free) or a door's side to its centre; Dijkstra. Door centres and other
    collinear points are dropped from the result: the robot drives through a doorway without stopping.
    """
    start, goal = np.asarray(start_xy, dtype=float)[:2], np.asarray(goal_xy, dtype=float)[:2]
    nodes = [start, goal]
    door_edges = []
    for door in doors:
        c = np.asarray(door["at"], dtype=float)[:2]
        n = door_normal(door, rooms, clearance_m)
        i = len(nodes)
        nodes += [c - clearance_m * n, c, c + clearance_m * n]
        door_edges += [(i, i + 1), (i + 1, i + 2)]
    nodes = np.array(nodes)
    inside = _inside(nodes, rooms)
    for name, k in (("start", 0), ("goal", 1)):
        if not inside[k].any():
            raise ValueError(f"route {name} point ({nodes[k, 0]:.3f}, {nodes[k, 1]:.3f}) is in no room")
    adjacent = (inside.astype(int) @ inside.T.astype(int)) > 0
    for i, j in door_edges:
        adjacent[i, j] = adjacent[j, i] = True
    np.fill_diagonal(adjacent, False)
    length = np.linalg.norm(nodes[:, None] - nodes[None], axis=2)

    best = np.full(len(nodes), np.inf)
    previous = np.full(len(nodes), -1)
    best[0] = 0.0
    queue = [(0.0, 0)]
    while queue:
        d, i = heapq.heappop(queue)
        if d > best[i]:
            continue
        if i == 1:
            break
        for j in np.flatnonzero(adjacent[i]):
            if d + length[i, j] < best[j]:
                best[j] = d + length[i, j]
                previous[j] = i
                heapq.heappush(queue, (best[j], int(j)))
    if not np.isfinite(best[1]):
        raise ValueError(
            f"no route from ({start[0]:.3f}, {start[1]:.3f}) to ({goal[0]:.3f}, {goal[1]:.3f}) "
            "through the rooms and doors"
        )
    path = [1]
    while path[-1] != 0:
        path.append(int(previous[path[-1]]))
    return _drop_collinear(nodes[path[::-1]])


def _drop_collinear(points: np.ndarray) -> np.ndarray:
    """Without repeated points and straight-through ones (a door centre between its two sides)."""
    pts = [points[0]]
    for q in points[1:]:
        if np.linalg.norm(q - pts[-1]) > 1e-9:
            pts.append(q)
    if len(pts) == 1:
        return np.array([pts[0], pts[0]])  # start == goal: still a (2, 2) route
    out = [pts[0]]
    for k in range(1, len(pts) - 1):
        a, b = pts[k] - out[-1], pts[k + 1] - pts[k]
        if abs(a[0] * b[1] - a[1] * b[0]) < 1e-9 * np.linalg.norm(a) * np.linalg.norm(b) and a @ b > 0:
            continue
        out.append(pts[k])
    out.append(pts[-1])
    return np.array(out)


# ---------------------------------------------------------------------------------------------- motion


def _ramp(tau, distance, vmax, accel):
    """Trapezoid (or triangle) profile: travelled amount and rate at time ``tau`` into the piece."""
    vpeak = np.minimum(vmax, np.sqrt(distance * accel))
    ta = vpeak / accel
    tc = np.divide(distance - vpeak * ta, vpeak, out=np.zeros_like(vpeak), where=vpeak > 0)
    end = 2 * ta + tc
    tau = np.clip(tau, 0.0, end)
    u = np.where(
        tau < ta,
        0.5 * accel * tau**2,
        np.where(tau < ta + tc, 0.5 * accel * ta**2 + vpeak * (tau - ta), distance - 0.5 * accel * (end - tau) ** 2),
    )
    du = np.where(tau < ta, accel * tau, np.where(tau < ta + tc, vpeak, accel * (end - tau)))
    return u, du


def _ramp_duration(distance: float, vmax: float, accel: float) -> float:
    vpeak = min(vmax, np.sqrt(distance * accel))
    return 0.0 if vpeak <= 0 else 2 * vpeak / accel + (distance - vpeak**2 / accel) / vpeak


@dataclasses.dataclass
class Trajectory:
    """True robot pose sampled at ``rate_hz`` (yaw unwrapped, continuous) and the stop of each scan.

    ``s`` is the path length driven (m); ``stops`` maps scan id -> (t_start, t_end) in seconds.
    ``evaluate`` gives the exact pose, speed and yaw rate at any time (the pieces are analytic).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    s: np.ndarray
    stops: dict[str, tuple[float, float]]
    pieces: dict[str, np.ndarray]

    def evaluate(self, t) -> dict[str, np.ndarray]:
        return _evaluate(self.pieces, t)

    def stop_poses(self) -> dict[str, tuple[float, float, float]]:
        """True (x, y, yaw) at the middle of each stop, yaw wrapped to (-pi, pi]."""
        out = {}
        for scan_id, (a, b) in self.stops.items():
            e = self.evaluate(0.5 * (a + b))
            out[scan_id] = (float(e["x"]), float(e["y"]), float(_wrap(e["yaw"])))
        return out


def _evaluate(p: dict[str, np.ndarray], t) -> dict[str, np.ndarray]:
    t = np.asarray(t, dtype=float)
    i = np.clip(np.searchsorted(p["t0"], t, side="right") - 1, 0, len(p["t0"]) - 1)
    u, du = _ramp(t - p["t0"][i], p["distance"][i], p["vmax"][i], p["accel"][i])
    straight = p["kind"][i] == STRAIGHT
    turn = p["kind"][i] == TURN
    u_lin, u_ang = np.where(straight, u, 0.0), np.where(turn, u, 0.0) * p["sign"][i]
    yaw0 = p["yaw0"][i]
    return {
        "x": p["x0"][i] + u_lin * np.cos(yaw0),
        "y": p["y0"][i] + u_lin * np.sin(yaw0),
        "yaw": yaw0 + u_ang,
        "s": p["s0"][i] + u_lin,
        "v": np.where(straight, du, 0.0),
        "omega": np.where(turn, du, 0.0) * p["sign"][i],
    }


def _wrap(angle):
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2 * np.pi)


def drive(
    waypoints_per_leg, stops, params: RobotParams | None, rng: np.random.Generator, start_yaw: float = 0.0
) -> Trajectory:
    """Drive the legs in order and stop at the end of each for a scan.

    ``waypoints_per_leg[i]`` is the (K, 2) route to scan position i (the first one starts at the day's
    start pose, each next one where the previous ended); ``stops[i]`` is ``{"id": scan id, "yaw": rad}``
    (an optional ``"xy"`` must match the leg's end). Per leg piece: turn in place to face it, drive
    straight; at the end turn to the scan's yaw and stand still ``stop_s +- stop_jitter_s``.
    ``rng`` draws the stop durations.
    """
    p = params or RobotParams()
    legs = [np.asarray(w, dtype=float).reshape(-1, 2) for w in waypoints_per_leg]
    if len(legs) != len(stops):
        raise ValueError(f"{len(legs)} legs but {len(stops)} stops")
    if not legs:
        raise ValueError("nothing to drive: no legs")
    pieces: list[tuple] = []
    state = {"t": 0.0, "x": legs[0][0, 0], "y": legs[0][0, 1], "yaw": float(start_yaw), "s": 0.0}
    rate, accel = np.radians(p.turn_rate_deg_s), np.radians(p.turn_accel_deg_s2)

    def add(kind, distance, sign, vmax, acc, duration):
        st = state
        pieces.append((st["t"], kind, st["x"], st["y"], st["yaw"], st["s"], distance, sign, vmax, acc))
        st["t"] += duration
        if kind == STRAIGHT:
            st["x"] += distance * np.cos(st["yaw"])
            st["y"] += distance * np.sin(st["yaw"])
            st["s"] += distance
        elif kind == TURN:
            st["yaw"] += sign * distance

    def turn_to(heading):
        delta = float(_wrap(heading - state["yaw"]))  # the short way round
        if abs(delta) > 1e-12:
            add(TURN, abs(delta), np.sign(delta), rate, accel, _ramp_duration(abs(delta), rate, accel))

    def hold(duration):
        add(HOLD, 0.0, 0.0, 1.0, 1.0, duration)

    hold(p.start_idle_s)
    intervals: dict[str, tuple[float, float]] = {}
    for leg, stop in zip(legs, stops):
        scan_id = str(stop["id"])
        here = np.array([state["x"], state["y"]])
        if np.linalg.norm(leg[0] - here) > 1e-6:
            raise ValueError(
                f"the leg to {scan_id} starts at {leg[0].tolist()}, not where the robot is ({here.tolist()})"
            )
        if "xy" in stop and np.linalg.norm(np.asarray(stop["xy"], dtype=float)[:2] - leg[-1]) > 1e-6:
            raise ValueError(
                f"the leg to {scan_id} ends at {leg[-1].tolist()}, not at the scan position {list(stop['xy'])}"
            )
        if scan_id in intervals:
            raise ValueError(f"scan id {scan_id} appears twice in the stops")
        for a, b in zip(leg[:-1], leg[1:]):
            d = b - np.array([state["x"], state["y"]])
            length = float(np.hypot(*d))
            if length < 1e-9:
                continue
            turn_to(np.arctan2(d[1], d[0]))
            add(STRAIGHT, length, 1.0, p.speed_m_s, p.accel_m_s2, _ramp_duration(length, p.speed_m_s, p.accel_m_s2))
        turn_to(float(stop["yaw"]))
        duration = p.stop_s + rng.uniform(-p.stop_jitter_s, p.stop_jitter_s)
        intervals[scan_id] = (state["t"], state["t"] + duration)
        hold(duration)

    names = ("t0", "kind", "x0", "y0", "yaw0", "s0", "distance", "sign", "vmax", "accel")
    table = {name: np.array(col) for name, col in zip(names, zip(*pieces))}
    table["kind"] = table["kind"].astype(int)
    n = int(np.floor(state["t"] * p.rate_hz + 1e-9)) + 1
    t = np.arange(n) / p.rate_hz
    e = _evaluate(table, t)
    return Trajectory(t, e["x"], e["y"], e["yaw"], e["s"], intervals, table)


# ---------------------------------------------------------------------------------------------- sensors


def _in_rectangles(x: np.ndarray, y: np.ndarray, rectangles: list[dict]) -> np.ndarray:
    """Largest ``slip`` of the slippery rectangles each point lies in (0 outside all)."""
    slip = np.zeros_like(x)
    for r in rectangles:
        inside = (x >= min(r["x"])) & (x <= max(r["x"])) & (y >= min(r["y"])) & (y <= max(r["y"]))
        slip = np.where(inside, np.maximum(slip, float(r.get("slip", 0.15))), slip)
    return slip


def encoder_log(
    traj: Trajectory, params: RobotParams | None, slippery: list[dict] | None, rng: np.random.Generator
) -> dict:
    """Cumulative wheel ticks at the trajectory's sample times (both 0 at t = 0).

    True wheel travel: ds_l,r = v dt -/+ omega B/2 dt, i.e. s -/+ (yaw - yaw_0) B/2 exactly. Measured:
    times a per-wheel scale (1 + N(0, wheel_scale_sigma)); inside a slippery rectangle the wheels spin,
    so each wheel's increments are stretched by 1 + slip * U(0, 1), a factor drawn per wheel and per
    ``slip_correlation_s`` (independent wheels: the heading from the wheels drifts there); then floored
    to whole ticks of pi d f metres.
    """
    p = params or RobotParams()
    half = 0.5 * p.wheel_base_m * (traj.yaw - traj.yaw[0])
    travel = np.stack([traj.s - half, traj.s + half], axis=1)  # left, right
    step = np.diff(travel, axis=0)
    scale = 1.0 + rng.normal(0.0, p.wheel_scale_sigma, 2)
    t_mid = 0.5 * (traj.t[:-1] + traj.t[1:])
    chunks = int(np.floor(traj.t[-1] / p.slip_correlation_s)) + 1
    spin = rng.uniform(0.0, 1.0, (chunks, 2))  # drawn whether or not a floor is slippery: same stream
    slip = _in_rectangles(0.5 * (traj.x[:-1] + traj.x[1:]), 0.5 * (traj.y[:-1] + traj.y[1:]), slippery or [])
    factor = 1.0 + slip[:, None] * spin[np.floor(t_mid / p.slip_correlation_s).astype(int)]
    measured = np.vstack([np.zeros((1, 2)), np.cumsum(step * scale * factor, axis=0)])
    tick_m = np.pi * p.wheel_diameter_m * p.rotations_per_tick
    ticks = np.floor(measured / tick_m + 1e-9).astype(np.int64)
    return {"t_s": traj.t.copy(), "left_ticks": ticks[:, 0], "right_ticks": ticks[:, 1]}


def imu_log(traj: Trajectory, params: RobotParams | None, rng: np.random.Generator) -> dict:
    """Gyro yaw rate at ``imu_rate_hz``: truth + bias (turn-on N(0, gyro_bias_rad_s), then a random walk
    of gyro_bias_walk rad/s/sqrt(s)) + white noise gyro_noise."""
    p = params or RobotParams()
    n = int(np.floor(traj.t[-1] * p.imu_rate_hz + 1e-9)) + 1
    t = np.arange(n) / p.imu_rate_hz
    omega = traj.evaluate(t)["omega"]
    b0 = rng.normal(0.0, p.gyro_bias_rad_s)
    walk = rng.normal(0.0, p.gyro_bias_walk * np.sqrt(1.0 / p.imu_rate_hz), n)
    walk[0] = 0.0
    noise = rng.normal(0.0, p.gyro_noise, n)
    return {"t_s": t, "yaw_rate_rad_s": omega + b0 + np.cumsum(walk) + noise}


def day_start_pose(base_xy_yaw, rng: np.random.Generator, jitter_m: float = 0.3, jitter_deg: float = 5.0) -> np.ndarray:
    """(x, y, yaw) near, not at, the base start pose: uniform in a disc of ``jitter_m`` and +-``jitter_deg``."""
    base = np.asarray(base_xy_yaw, dtype=float)
    r = jitter_m * np.sqrt(rng.uniform())
    a = rng.uniform(0.0, 2 * np.pi)
    dyaw = np.radians(rng.uniform(-jitter_deg, jitter_deg))
    return np.array([base[0] + r * np.cos(a), base[1] + r * np.sin(a), base[2] + dyaw])


# ---------------------------------------------------------------------------------------------- files


def write_logs(folder, day: str, traj: Trajectory, encoder: dict, imu: dict, stops: dict | None = None) -> dict:
    """Write ``<folder>/<day>/wheels.csv``, ``imu.csv`` and ``scans.csv``; return the true robot pose
    (x, y, yaw) at the middle of each stop, scan id -> tuple."""
    stops = traj.stops if stops is None else stops
    out = Path(folder) / day
    csv_log.write_log(out / "wheels.csv", wheels_driver.TAG, wheels_driver.FORMATS, encoder)
    csv_log.write_log(out / "imu.csv", imu_driver.TAG, imu_driver.FORMATS, imu)
    ids = list(stops)
    rows = {
        "scan_id": ids,
        "t_start_s": [stops[i][0] for i in ids],
        "t_end_s": [stops[i][1] for i in ids],
    }
    csv_log.write_log(out / "scans.csv", stops_driver.TAG, stops_driver.FORMATS, rows)
    poses = traj.stop_poses()
    return {i: poses[i] for i in ids}
