"""The simulated scanner: ranges against analytic plane distances, grid, noise, E57 round trip."""

import hashlib

import numpy as np
import pytest

from drivers import read_scan_file
from simulator.scanner import ScannerSpec, ray_grid, simulate_scan, write_e57
from simulator.scene import build_scene
from scanflow import se3

ROOM = {"rooms": [{"id": "r", "x": [0, 6], "y": [0, 4], "height_m": 3.0, "ceiling": "flat", "floor": "mosaic", "walls": "fresco"}]}
ORIGIN = np.array([2.0, 1.5, 1.2])


@pytest.fixture(scope="module")
def scene():
    return build_scene(ROOM, seed=3)


def analytic_range(d: np.ndarray) -> np.ndarray:
    """Distance from ORIGIN along unit d to the first of the six planes of the box room."""
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([6.0, 4.0, 3.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi - ORIGIN) / d, np.where(d < 0, (lo - ORIGIN) / d, np.inf))
    return t.min(axis=1)


def test_grid_covers_360_by_100_degrees():
    dirs, row, col, (rows, cols) = ray_grid(ScannerSpec(step_deg=0.5))
    assert (rows, cols) == (201, 720)
    el = np.degrees(np.arcsin(dirs[:, 2]))
    assert np.isclose(el.max(), 60) and np.isclose(el.min(), -40)
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1)
    assert row.max() == 200 and col.max() == 719 and len(np.unique(row * cols + col)) == rows * cols


def test_noise_free_ranges_equal_analytic_plane_distances(scene):
    spec = ScannerSpec(step_deg=1.0, range_noise_m=0.0, reflectance_noise=0.0)
    yaw = 0.4  # the scanner turned: its frame is not the site frame
    T = se3.from_axis_angle([0, 0, 1], yaw, ORIGIN)
    sim = simulate_scan(scene, T, spec, np.random.default_rng(0))
    r = np.linalg.norm(sim.xyz, axis=1)
    d_site = sim.xyz @ T[:3, :3].T / r[:, None]
    want = analytic_range(d_site)
    assert sim.meta["returns"] == sim.meta["rays"] == 101 * 360  # a closed room: every ray returns
    assert np.abs(r - want).max() < 1e-4  # float32 in the stored points, exact planes
    assert np.abs(se3.transform_points(T, sim.xyz) - sim.true_site).max() < 1e-4


def test_range_noise_has_the_specified_sigma(scene):
    spec = ScannerSpec(step_deg=0.5, range_noise_m=0.003)
    T = se3.make(np.eye(3), ORIGIN)
    sim = simulate_scan(scene, T, spec, np.random.default_rng(1))
    true_r = np.linalg.norm(sim.true_site - ORIGIN, axis=1)
    err = np.linalg.norm(sim.xyz, axis=1) - true_r
    assert abs(err.std() - 0.003) < 2e-4 and abs(err.mean()) < 1e-4
    assert 0.0 <= sim.reflectance.min() and sim.reflectance.max() <= 1.0
    assert sim.reflectance.std() > 0.05  # textures show in the reflectance


def test_max_range_drops_far_returns(scene):
    spec = ScannerSpec(step_deg=1.0, max_range_m=3.0)
    sim = simulate_scan(scene, se3.make(np.eye(3), ORIGIN), spec, np.random.default_rng(2))
    assert 0 < sim.meta["returns"] < sim.meta["rays"]
    assert np.linalg.norm(sim.true_site - ORIGIN, axis=1).max() <= 3.0


def test_e57_round_trip_is_byte_identical(tmp_path, scene):
    spec = ScannerSpec(step_deg=1.0)
    T = se3.make(np.eye(3), ORIGIN)
    sim = simulate_scan(scene, T, spec, np.random.default_rng(4))
    a, b = tmp_path / "a.e57", tmp_path / "b.e57"
    write_e57(a, sim, "scan000", spec=spec, gps_time_s=1.4e9)
    write_e57(b, sim, "scan000", spec=spec, gps_time_s=1.4e9)
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()
    scan = read_scan_file(a, "e57")
    assert len(scan) == len(sim.xyz) and scan.grid_shape() == (101, 360)
    assert np.abs(scan.xyz - sim.xyz).max() < 1e-5
    assert np.allclose(scan.reflectance, sim.reflectance, atol=1e-6)
    assert scan.meta["sensor"]["sensorSerialNumber"] == spec.serial
