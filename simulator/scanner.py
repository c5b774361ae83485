"""The terrestrial laser scanner on the robot (Riegl VZ-400-like, SENSORS.md): a spherical ray grid,
range noise, a maximum range and range-corrected reflectance; one E57 file per scan position.

Grid: row 0 is the highest elevation, column 0 azimuth 0 (scanner +x), azimuth counter-clockwise
about +z. Cells without a return (sky, beyond the maximum range) are not written: the kept points
carry their row/column, so the holes are explicit (as scanners' own E57 exports do).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scanflow import se3
from scanflow.e57_export import content_guids
from scanflow.files import atomic_path


@dataclass(frozen=True)
class ScannerSpec:
    step_deg: float = 0.25
    elevation_deg: tuple[float, float] = (-40.0, 60.0)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    range_noise_m: float = 0.003
    min_range_m: float = 0.5
    max_range_m: float = 80.0
    reflectance_noise: float = 0.01
    make: str = "RIEGL"
    model: str = "VZ-400 (simulated)"
    serial: str = "S2222-SIM"

    @staticmethod
    def from_dict(d: dict) -> "ScannerSpec":
        d = dict(d)
        for key in ("elevation_deg", "azimuth_deg"):
            if key in d:
                d[key] = tuple(d[key])
        return ScannerSpec(**d)


@dataclass
class SimScan:
    xyz: np.ndarray  # (M, 3) noisy points in the scanner frame
    reflectance: np.ndarray  # (M,) in [0, 1]
    row: np.ndarray
    column: np.ndarray
    true_site: np.ndarray  # (M, 3) noise-free surface points in the site frame
    prim: np.ndarray  # (M,) triangle hit
    grid: tuple[int, int]  # (rows, columns) of the full grid
    meta: dict = field(default_factory=dict)


def ray_grid(spec: ScannerSpec):
    """Unit directions in the scanner frame and their (row, column), row-major."""
    step = np.radians(spec.step_deg)
    el_lo, el_hi = np.radians(spec.elevation_deg)
    az_lo, az_hi = np.radians(spec.azimuth_deg)
    n_rows = int(round((el_hi - el_lo) / step)) + 1
    n_cols = int(round((az_hi - az_lo) / step))
    full_circle = np.isclose(az_hi - az_lo, 2 * np.pi)
    n_cols += 0 if full_circle else 1
    elevation = el_hi - step * np.arange(n_rows)
    azimuth = az_lo + step * np.arange(n_cols)
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    row, col = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    return dirs, row.ravel().astype(np.int32), col.ravel().astype(np.int32), (n_rows, n_cols)


def simulate_scan(scene, T_site_scan: np.ndarray, spec: ScannerSpec, rng: np.random.Generator) -> SimScan:
    """Cast the scanner's grid into ``scene`` from pose ``T_site_scan`` and add the sensor's noise."""
    dirs, row, col, grid = ray_grid(spec)
    R, t = T_site_scan[:3, :3], T_site_scan[:3, 3]
    dirs_site = dirs @ R.T
    hits = scene.cast(np.broadcast_to(t, dirs_site.shape), dirs_site)
    keep = np.isfinite(hits.t) & (hits.t >= spec.min_range_m) & (hits.t <= spec.max_range_m)
    r_true = hits.t[keep]
    d_site = dirs_site[keep]
    true_site = t + d_site * r_true[:, None]
    prim = hits.prim[keep]
    albedo, _ = scene.surface(true_site, prim)
    cos_inc = np.abs(np.einsum("ij,ij->i", hits.normal[keep], d_site))
    # Range-corrected reflectance (what Riegl reports): albedo, darker at grazing incidence, with noise.
    reflectance = albedo * (0.35 + 0.65 * cos_inc) + rng.normal(0.0, spec.reflectance_noise, r_true.size)
    r_meas = r_true + rng.normal(0.0, spec.range_noise_m, r_true.size)
    xyz = dirs[keep] * r_meas[:, None]
    return SimScan(
        xyz=xyz,
        reflectance=np.clip(reflectance, 0.0, 1.0).astype(np.float32),
        row=row[keep],
        column=col[keep],
        true_site=true_site,
        prim=prim,
        grid=grid,
        meta={"rays": int(dirs.shape[0]), "returns": int(keep.sum())},
    )


def write_e57(path, sim: SimScan, name: str, *, spec: ScannerSpec, gps_time_s: float, pose: np.ndarray | None = None) -> None:
    """One scan as the scanner's own E57 export: points in its frame, pose identity unless given."""
    import pye57
    from pye57 import libe57

    pose = np.eye(4) if pose is None else pose
    data = {
        "cartesianX": sim.xyz[:, 0].astype(np.float64),
        "cartesianY": sim.xyz[:, 1].astype(np.float64),
        "cartesianZ": sim.xyz[:, 2].astype(np.float64),
        "intensity": sim.reflectance.astype(np.float64),
        "rowIndex": sim.row.astype(np.int64),
        "columnIndex": sim.column.astype(np.int64),
    }
    lo, hi = _bounds(se3.transform_points(pose, sim.xyz))
    header = type(
        "Header",
        (),
        {
            "xMinimum": lo[0], "yMinimum": lo[1], "zMinimum": lo[2],
            "xMaximum": hi[0], "yMaximum": hi[1], "zMaximum": hi[2],
            "acquisitionStart_dateTimeValue": float(gps_time_s),
            "acquisitionEnd_dateTimeValue": float(gps_time_s),
            "intensityMinimum": 0.0,
            "intensityMaximum": 1.0,
        },
    )()
    with atomic_path(path) as tmp, content_guids(name):
        e57 = pye57.E57(str(tmp), mode="w")
        try:
            e57.write_scan_raw(
                data,
                name=name,
                rotation=se3.to_quaternion_wxyz(pose),
                translation=pose[:3, 3],
                scan_header=header,
            )
            node = e57.data3d[len(e57.data3d) - 1]
            for key, value in (("sensorVendor", spec.make), ("sensorModel", spec.model), ("sensorSerialNumber", spec.serial)):
                node.set(key, libe57.StringNode(e57.image_file, value))
        finally:
            e57.close()


def _bounds(points: np.ndarray):
    return points.min(axis=0).astype(float), points.max(axis=0).astype(float)
