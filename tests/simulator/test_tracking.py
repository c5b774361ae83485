"""The simulated tracking system: its conventions satisfy the contract's calibration formula, its noise
grows near reflections, and its markers tie the tracking frame to the site frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers import tracking_log
from simulator import tracking
from scanflow import se3

WINDOWS = np.array([[0.0, 4.0, 2.5], [0.0, 8.0, 2.5]])  # in the west wall
CHANDELIERS = np.array([[5.0, 5.0, 4.0]])
T_TRACK_SITE = tracking.default_T_track_site()
T_SCAN_SENSOR = tracking.default_T_scan_sensor()


def scan_poses():
    """Scans standing on the floor (scanner 1.2 m up), one beside a window, one 25 m from everything."""
    poses = {
        "near_window": se3.from_axis_angle([0, 0, 1], 0.3, t=[0.6, 4.2, 1.2]),
        "mid": se3.from_axis_angle([0.1, 0.2, 1], -1.1, t=[6.0, 9.0, 1.2]),
        "far": se3.from_axis_angle([0, 0, 1], 2.0, t=[30.0, 10.0, 1.2]),
    }
    stops = {"near_window": (10.0, 70.0), "mid": (100.0, 155.0), "far": (200.0, 262.0)}
    return poses, stops


def test_defaults_are_rigid_and_not_identity():
    for T in (T_TRACK_SITE, T_SCAN_SENSOR):
        assert se3.is_rigid(T) and not np.allclose(T, np.eye(4))
    assert T_SCAN_SENSOR[2, 3] == pytest.approx(0.25, abs=0.01)
    assert np.degrees(se3.rotation_angle(T_TRACK_SITE[:3, :3])) > 10 and np.linalg.norm(T_TRACK_SITE[:3, 3]) > 1


def test_zero_noise_satisfies_the_contract_formula(tmp_path):
    poses, stops = scan_poses()
    params = tracking.TrackingParams(noise_m=0.0, noise_deg=0.0, outlier_rate=0.0)
    log = tracking.tracking_log(
        poses, stops, T_TRACK_SITE, T_SCAN_SENSOR, WINDOWS, CHANDELIERS, params, np.random.default_rng(0)
    )
    tracking.write_tracking(tmp_path / "tracking.csv", log)
    read = tracking_log.read(tmp_path / "tracking.csv")
    assert len(read["t_s"]) == 3 * 5 * 40
    T_sensor = read["T_track_sensor"]
    for scan_id, (a, b) in stops.items():
        rows = np.flatnonzero((read["t_s"] >= a) & (read["t_s"] <= b))
        assert len(rows) == 200 and read["t_s"][rows].mean() == pytest.approx(0.5 * (a + b), abs=0.02)
        T_track_scan = T_TRACK_SITE @ poses[scan_id]
        for i in rows:
            X = se3.inverse(T_sensor[i]) @ T_track_scan  # CONTRACT.md: X = inv(T_track_sensor,i) @ T_track_scan,i
            np.testing.assert_allclose(X, se3.inverse(T_SCAN_SENSOR), atol=1e-6)
            np.testing.assert_allclose(T_sensor[i] @ X, T_track_scan, atol=1e-6)


def robust_sigma(values: np.ndarray) -> float:
    """Per-axis sigma from the median absolute deviation (outliers do not count)."""
    return float(np.median(1.4826 * np.median(np.abs(values - np.median(values, axis=0)), axis=0)))


def test_noise_grows_near_windows():
    poses, stops = scan_poses()
    params = dataclasses.replace(tracking.TrackingParams(), log_s=50.0)  # many samples for a firm sigma
    log = tracking.tracking_log(
        poses, stops, T_TRACK_SITE, T_SCAN_SENSOR, WINDOWS, CHANDELIERS, params, np.random.default_rng(5)
    )
    xyz = np.stack([log["x_m"], log["y_m"], log["z_m"]], axis=1)
    sigma = {}
    for scan_id, (a, b) in stops.items():
        sigma[scan_id] = robust_sigma(xyz[(log["t_s"] >= a) & (log["t_s"] <= b)])
    ratio = sigma["near_window"] / sigma["far"]
    assert sigma["far"] == pytest.approx(params.noise_m, rel=0.15)
    assert (
        ratio > 5
    ), f"sigma near a window {sigma['near_window'] * 1000:.2f} mm, far {sigma['far'] * 1000:.2f} mm: ratio {ratio:.1f}"
    assert sigma["far"] < sigma["mid"] < sigma["near_window"]
    # outliers only near reflections
    far = xyz[(log["t_s"] >= 200)]
    assert np.abs(far - np.median(far, axis=0)).max() < 10 * params.noise_m


def test_same_seed_same_log():
    poses, stops = scan_poses()
    p = tracking.TrackingParams()
    run = [
        tracking.tracking_log(
            poses, stops, T_TRACK_SITE, T_SCAN_SENSOR, WINDOWS, CHANDELIERS, p, np.random.default_rng(s)
        )
        for s in (1, 1, 2)
    ]
    assert all(np.array_equal(run[0][k], run[1][k]) for k in run[0])
    assert not np.array_equal(run[0]["x_m"], run[2]["x_m"])


def test_markers_map_back_to_the_site_frame(tmp_path):
    rng = np.random.default_rng(9)
    site = {f"m{k:02d}": xyz for k, xyz in enumerate(rng.uniform([0, 0, 0], [20, 16, 4], (12, 3)))}
    rows = tracking.markers_file(site, T_TRACK_SITE, 0.0002, rng)
    tracking.write_markers(tmp_path / "markers.csv", rows)
    measured = tracking_log.read_markers(tmp_path / "markers.csv")
    assert list(measured) == list(site)
    back = se3.transform_points(se3.inverse(T_TRACK_SITE), np.array(list(measured.values())))
    err = np.linalg.norm(back - np.array(list(site.values())), axis=1)
    assert err.max() < 0.001 and err.max() > 0  # measured: within 1 mm, not exact
    assert (
        np.linalg.norm(np.array(list(measured.values())) - np.array(list(site.values())), axis=1).min() > 1
    )  # another frame
