"""Dead reckoning of a differential-drive robot from wheel ticks, optionally with a gyro's yaw rate.

The pose is in the odometry frame: the robot's pose where the log starts (x forward, y left, theta
counter-clockwise about z up), unless ``start`` places that pose in another frame.
"""

from __future__ import annotations

import numpy as np

from scanflow import se3


def robot_pose(x: float, y: float, yaw: float, floor_z: float = 0.0) -> np.ndarray:
    """T_frame_robot of a planar pose: (x, y) on the floor, heading ``yaw`` counter-clockwise about z up."""
    return se3.from_axis_angle([0.0, 0.0, 1.0], yaw, [x, y, floor_z])


def mount_transform(mount: dict) -> np.ndarray:
    """T_robot_scan: the scanner origin ``height_m`` above the floor, tilted about the robot's y axis."""
    return se3.from_axis_angle([0.0, 1.0, 0.0], np.radians(mount.get("tilt_deg", 0.0)), [0.0, 0.0, mount.get("height_m", 0.0)])


def integrate_wheels(
    t,
    left_ticks,
    right_ticks,
    wheel_diameter_m: float,
    rotations_per_tick: float,
    wheel_base_m: float,
    yaw_rate=None,
    yaw_rate_t=None,
    *,
    start=(0.0, 0.0, 0.0),
    still_min_s: float = 1.0,
    still_margin_s: float = 0.25,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, theta) arrays at the encoder times ``t`` from cumulative ticks per wheel.

    SENSORS.md: ds = pi d f c per wheel; theta_n = theta_{n-1} + (ds_r - ds_l) / B;
    x_n = x_{n-1} + 0.5 (ds_r + ds_l) cos(-theta_n); y_n = y_{n-1} - 0.5 (ds_r + ds_l) sin(-theta_n).
    Since cos(-a) = cos(a) and -sin(-a) = sin(a), that is x += ds cos(theta_n), y += ds sin(theta_n):
    theta counter-clockwise from x about z up (the right wheel faster turns left, theta grows), the
    robot and site frames' convention, so the paper's signs and ours agree.

    With ``yaw_rate`` (rad/s, at ``yaw_rate_t``) theta comes from the gyro instead of the wheel
    difference (SENSORS.md: the IMU improves rotations; spinning wheels do not fool it): trapezoid
    integral on the gyro's times, interpolated to the encoder times. The wheels still say when the robot
    stands: over runs of at least ``still_min_s`` without a tick (shrunk by ``still_margin_s`` at each
    end, where a move may start below one tick) the heading is held and the gyro's mean there is its
    bias, interpolated in time and removed everywhere. Without that, a bias of 0.002 rad/s integrated
    over the minute-long scan stops would turn the heading more than the wheels ever err.
    ``still_min_s=float("inf")`` turns that off (the plain gyro integral).
    """
    t = np.asarray(t, dtype=float)
    c = np.stack([np.asarray(left_ticks), np.asarray(right_ticks)], axis=1).astype(np.int64)
    if t.ndim != 1 or c.shape != (len(t), 2) or len(t) < 2:
        raise ValueError(f"t, left_ticks and right_ticks must be 1-D of one length >= 2 (got {t.shape}, {c.shape})")
    ds = np.pi * wheel_diameter_m * rotations_per_tick * np.diff(c, axis=0).astype(float)  # (N-1, 2) l, r
    x0, y0, theta0 = (float(v) for v in start)
    if yaw_rate is None:
        dtheta = (ds[:, 1] - ds[:, 0]) / wheel_base_m
    else:
        dtheta = _gyro_increments(
            t, c, np.asarray(yaw_rate, float), np.asarray(yaw_rate_t, float), still_min_s, still_margin_s
        )
    theta = theta0 + np.concatenate([[0.0], np.cumsum(dtheta)])
    forward = 0.5 * (ds[:, 0] + ds[:, 1])
    x = x0 + np.concatenate([[0.0], np.cumsum(forward * np.cos(theta[1:]))])
    y = y0 + np.concatenate([[0.0], np.cumsum(forward * np.sin(theta[1:]))])
    return x, y, theta


def still_intervals(t: np.ndarray, ticks: np.ndarray, min_s: float = 1.0, margin_s: float = 0.25) -> np.ndarray:
    """(M, 2) time intervals in which neither wheel ticked for at least ``min_s``, shrunk by ``margin_s``."""
    moving = np.any(np.diff(ticks, axis=0) != 0, axis=1)
    edges = np.diff(np.concatenate([[0], (~moving).astype(int), [0]]))
    first, last = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # steps first .. last-1: t[first] .. t[last]
    a, b = t[first], t[last]
    keep = (b - a) >= min_s
    return np.stack([a[keep] + margin_s, b[keep] - margin_s], axis=1)


def _in_intervals(times: np.ndarray, intervals: np.ndarray) -> np.ndarray:
    if len(intervals) == 0:
        return np.zeros(times.shape, bool)
    k = np.searchsorted(intervals[:, 0], times, side="right") - 1
    return (k >= 0) & (times <= intervals[np.maximum(k, 0), 1])


def _gyro_increments(t, ticks, rate, rate_t, still_min_s, still_margin_s) -> np.ndarray:
    if rate.shape != rate_t.shape or rate.ndim != 1 or len(rate) < 2:
        raise ValueError("yaw_rate and yaw_rate_t must be 1-D of one length >= 2")
    step = float(np.median(np.diff(rate_t)))
    if t[0] < rate_t[0] - step or t[-1] > rate_t[-1] + step:
        raise ValueError(
            f"the yaw-rate log ({rate_t[0]:.3f} .. {rate_t[-1]:.3f} s) does not cover "
            f"the encoder log ({t[0]:.3f} .. {t[-1]:.3f} s)"
        )
    still = still_intervals(t, ticks, still_min_s, still_margin_s)
    rate_still = _in_intervals(rate_t, still)
    if rate_still.any():
        k = np.searchsorted(still[:, 0], rate_t[rate_still], side="right") - 1
        counts = np.bincount(k, minlength=len(still))
        means = np.bincount(k, weights=rate[rate_still], minlength=len(still))
        used = counts > 0
        mid = still.mean(axis=1)[used]
        rate = rate - np.interp(rate_t, mid, means[used] / counts[used])
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(rate_t))])
    dtheta = np.diff(np.interp(t, rate_t, angle))
    # the platform cannot turn while its wheels stand: hold the heading there
    dtheta[_in_intervals(t[:-1], still) & _in_intervals(t[1:], still)] = 0.0
    return dtheta


def pose_at(t_query, t, x, y, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation of an odometry track at ``t_query`` (theta unwrapped first, returned unwrapped)."""
    t, tq = np.asarray(t, dtype=float), np.asarray(t_query, dtype=float)
    if np.any(tq < t[0]) or np.any(tq > t[-1]):
        raise ValueError(f"query times outside the track ({t[0]:.3f} .. {t[-1]:.3f} s)")
    return np.interp(tq, t, x), np.interp(tq, t, y), np.interp(tq, t, np.unwrap(np.asarray(theta, dtype=float)))
