"""panorama: reflectance and range panoramas of one scan in several projections (docs/panoramas.md).

The maths is in ``scanflow.projections``. Per projection P the out-dir gets ``P.npz`` (``reflectance``
(H, W) float32 0..1, 0 where empty; ``range_m`` float32, 0 where empty; ``index`` int32 into the
imported scan's points, -1 where empty; ``meta``, a JSON string: ``projection_from_meta`` rebuilds the
pixel <-> angle maps), ``P_reflectance.png`` (16-bit grey, 0..1 -> 0..65535; not written when the
scan has no reflectance) and ``P_range.png`` (16-bit, millimetres, clipped at 65535). Each pixel
holds the point nearest to the scanner among those falling into it. The summary gives per
projection width, height, filled_fraction, points_per_pixel (points shown / filled pixels),
points_outside (valid points the projection cannot show), build_seconds (projection and
binning) and seconds (with writing the files).
"""

import argparse
import logging
import math
import time
from pathlib import Path

import cv2
import numpy as np

from scanflow import projections as proj
from scanflow.errors import ScanflowError
from scanflow.files import atomic_dir, write_json, write_npz
from scanflow.scanfile import read_scan
from scanflow.stage import main

SCALINGS = ("linear", "minmax", "equalize")
RANGE_PNG_SCALE_M = 0.001  # metres per unit of the 16-bit range PNG

log = logging.getLogger("scanflow.panorama")


def scale_reflectance(values: np.ndarray, filled: np.ndarray, mode: str, declared) -> np.ndarray:
    """Reflectance of the filled pixels to 0..1: ``linear`` by the declared range, ``minmax`` by the
    1st..99th percentile of the filled pixels, ``equalize`` by rank (histogram equalisation)."""
    out = np.zeros(values.shape, dtype=np.float32)
    v = values[filled].astype(np.float64)
    if v.size == 0:
        return out
    if mode == "linear":
        lo, hi = declared
    elif mode == "minmax":
        lo, hi = np.percentile(v, [1, 99])
    else:
        ranks = np.argsort(np.argsort(v, kind="stable"), kind="stable")
        out[filled] = (ranks / max(v.size - 1, 1)).astype(np.float32)
        return out
    span = hi - lo if hi > lo else 1.0
    out[filled] = np.clip((v - lo) / span, 0.0, 1.0).astype(np.float32)
    return out


def _declared_range(scan, path) -> tuple[float, float]:
    declared = scan.meta.get("reflectance_range")
    if declared and len(declared) == 2 and float(declared[1]) > float(declared[0]):
        return float(declared[0]), float(declared[1])
    lo, hi = float(np.min(scan.reflectance)), float(np.max(scan.reflectance))
    log.warning("%s: no reflectance_range in the scan's meta: scaling by the data's %g .. %g", path, lo, hi)
    return (0.0, 1.0) if 0.0 <= lo and hi <= 1.0 else (lo, hi)


CLI_FLAGS = {"width_px": "--width", "height_px": "--height"}


def field(source: str, key: str) -> str:
    """The name a user knows a setting by: ``--tiles`` on the command line, else ``<section>.tiles``."""
    if source == "command line":
        return CLI_FLAGS.get(key, "--" + key.replace("_", "-"))
    return f"{source}.{key}"


def check_params(projections, tiles, width_px, height_px, reflectance_scaling, source: str) -> None:
    """Refuse unknown or impossible settings, naming the field (``source``: the config section or CLI)."""
    if not projections:
        raise ScanflowError(None, field(source, "projections"), "no projection given")
    unknown = [p for p in projections if p not in proj.PROJECTIONS]
    if unknown:
        raise ScanflowError(
            None,
            field(source, "projections"),
            f"unknown projection {unknown[0]!r}: expected some of {', '.join(proj.PROJECTIONS)}",
        )
    if len(set(projections)) != len(projections):
        raise ScanflowError(None, field(source, "projections"), "a projection is listed twice")
    if not isinstance(tiles, int) or tiles < 2 or tiles > 36:
        raise ScanflowError(None, field(source, "tiles"), f"tiles must be a whole number 2 .. 36, got {tiles!r}")
    if "rectilinear" in projections and tiles < 3:
        raise ScanflowError(None, field(source, "tiles"), "rectilinear needs at least 3 tiles (each under 180 deg)")
    for key, value in (("width_px", width_px), ("height_px", height_px)):
        if value is not None and (not isinstance(value, int) or not 16 <= value <= 65535):
            raise ScanflowError(None, field(source, key), f"expected null or 16 .. 65535 pixels, got {value!r}")
    if reflectance_scaling not in SCALINGS:
        raise ScanflowError(
            None,
            field(source, "reflectance_scaling"),
            f"{reflectance_scaling!r}: expected one of {', '.join(SCALINGS)}",
        )


def make_panoramas(
    scan: str,
    scan_id: str,
    out_dir: str,
    out_summary: str,
    projections=tuple(proj.PROJECTIONS),
    width_px: int | None = None,
    height_px: int | None = None,
    tiles: int = proj.DEFAULT_TILES,
    resolution_deg: float | None = None,
    elevation_range_deg=None,
    pannini_d: float = 1.0,
    standard_parallel_deg: float = 0.0,
    conic_parallels_deg=None,
    reflectance_scaling: str = "linear",
    source: str = "stages.panorama",
) -> None:
    t_stage = time.monotonic()
    projections = list(projections)
    check_params(projections, tiles, width_px, height_px, reflectance_scaling, source)
    s = read_scan(scan).validated(str(scan))  # empty scan, NaN coordinates -> DriverError naming the file
    angles = proj.spherical(s.xyz)
    if not (angles[2] > 0).any():
        raise ScanflowError(scan, "points", "every point is at the scanner's origin: no direction to project")
    el_range = None
    if elevation_range_deg is not None:
        lo, hi = (float(a) for a in elevation_range_deg)
        if not -90.0 <= lo < hi <= 90.0:
            raise ScanflowError(
                None, field(source, "elevation_range_deg"), f"expected -90 <= lo < hi <= 90, got {lo, hi}"
            )
        el_range = (math.radians(lo), math.radians(hi))
    try:
        domain = proj.scan_domain(
            angles, s.row, s.column, el_range, math.radians(resolution_deg) if resolution_deg else None,
            finest_step=None if resolution_deg else math.radians(proj.FINEST_DEFAULT_STEP_DEG),
        )
    except ValueError as e:
        raise ScanflowError(scan, "points", str(e)) from None
    params = {"d": pannini_d, "standard_parallel": math.radians(standard_parallel_deg)}
    if conic_parallels_deg is not None:
        params.update(parallel1=math.radians(conic_parallels_deg[0]), parallel2=math.radians(conic_parallels_deg[1]))
    has_refl = s.reflectance is not None
    declared = _declared_range(s, scan) if has_refl else None
    if not has_refl:
        log.info("%s has no reflectance: range panoramas only (reflectance arrays all 0)", scan)
    lo, hi = domain["elevation_range"]
    log.info(
        "%s: %d points, elevation %.2f .. %.2f deg (%s), step %.4f deg (%s)",
        scan_id, len(s), math.degrees(lo), math.degrees(hi), domain["elevation_source"],
        math.degrees(domain["step"]), domain["step_source"],
    )  # fmt: skip

    per = {}
    with atomic_dir(out_dir) as tmp:
        for name in projections:
            t0 = time.monotonic()
            try:
                p = proj.make_projection(
                    name, domain["elevation_range"], width=width_px, height=height_px,
                    pixels_per_radian=1.0 / domain["step"], tiles=tiles, params=params,
                    z_range=domain["z_range"], r_ref=domain["r_ref"],
                )  # fmt: skip
            except ValueError as e:
                raise ScanflowError(None, f"{field(source, 'projections')} ({name})", str(e)) from None
            pano = proj.build_panorama(p, s.xyz, s.reflectance, angles=angles)
            build_seconds = time.monotonic() - t0
            filled = pano.filled
            refl = (
                scale_reflectance(pano.reflectance, filled, reflectance_scaling, declared)
                if has_refl
                else np.zeros_like(pano.reflectance)
            )
            meta = p.meta() | {"scan_id": scan_id, "reflectance": has_refl, "reflectance_scaling": reflectance_scaling}
            write_npz(tmp / f"{name}.npz", reflectance=refl, range_m=pano.range_m, index=pano.index,
                      meta=np.array(_json(meta)))  # fmt: skip
            files = [f"{name}.npz", f"{name}_range.png"]
            mm = np.round(pano.range_m.astype(np.float64) / RANGE_PNG_SCALE_M)
            clipped = int((mm > 65535).sum())
            _write_png(tmp / f"{name}_range.png", np.clip(mm, 0, 65535).astype(np.uint16))
            if has_refl:
                _write_png(tmp / f"{name}_reflectance.png", np.round(refl * 65535.0).astype(np.uint16))
                files.insert(1, f"{name}_reflectance.png")
            n_filled = int(filled.sum())
            per[name] = {
                "width": p.width,
                "height": p.height,
                "tiles": p.tiles,
                "filled_fraction": round(n_filled / filled.size, 6),
                "points_per_pixel": round(pano.points_in / n_filled, 4) if n_filled else 0.0,
                "points_shown": pano.points_in,
                "points_outside": pano.points_outside,
                "range_clipped_pixels": clipped,
                "files": files,
                "build_seconds": round(build_seconds, 3),
                "seconds": round(time.monotonic() - t0, 3),
            }
            log.info(
                "%s: %d x %d (%d tile%s), %.1f%% filled, %.2f points per pixel, %.2f s",
                name, p.width, p.height, p.tiles, "s" if p.tiles > 1 else "", 100 * n_filled / filled.size,
                per[name]["points_per_pixel"], per[name]["seconds"],
            )  # fmt: skip
    write_json(
        out_summary,
        {
            "scan_id": scan_id,
            "points": len(s),
            "reflectance": has_refl,
            "reflectance_note": (
                f"{reflectance_scaling} scaling to 0..1"
                + (f" from the declared range {list(declared)}" if reflectance_scaling == "linear" else "")
                if has_refl
                else "the scan has no reflectance: range panoramas only, reflectance arrays all 0"
            ),
            "reflectance_scaling": reflectance_scaling,
            "reflectance_png_scale": "0..1 -> 0..65535",
            "range_png_scale_m": RANGE_PNG_SCALE_M,
            "elevation_range_deg": [round(math.degrees(a), 6) for a in domain["elevation_range"]],
            "elevation_source": domain["elevation_source"],
            "resolution_deg": round(math.degrees(domain["step"]), 6),
            "resolution_source": domain["step_source"],
            "projections": per,
            "stage_seconds": round(time.monotonic() - t_stage, 3),
        },
    )


def _json(data) -> str:
    import json

    return json.dumps(data, sort_keys=True, allow_nan=False)


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise ScanflowError(path, None, "OpenCV could not write the PNG")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/panorama.py", description=__doc__.splitlines()[0])
    p.add_argument("scan", help="imported scan (results/<site>/import/<scan>.ply)")
    p.add_argument("--scan-id", required=True)
    p.add_argument("--projections", nargs="+", default=list(proj.PROJECTIONS), help="default: all")
    p.add_argument("--width", dest="width_px", type=int, help="image width in pixels (all tiles); default: auto")
    p.add_argument("--height", dest="height_px", type=int, help="image height in pixels; default: auto")
    p.add_argument("--tiles", type=int, default=proj.DEFAULT_TILES, help="tiles of rectilinear, pannini, stereographic")
    p.add_argument("--resolution-deg", type=float, help="angular step for the auto size (default: the scan's own)")
    p.add_argument("--elevation-range-deg", type=float, nargs=2, metavar=("LO", "HI"), help="default: the data's")
    p.add_argument("--pannini-d", type=float, default=1.0)
    p.add_argument("--standard-parallel-deg", type=float, default=0.0, help="equal_area_cylindrical (45: Gall-Peters)")
    p.add_argument("--conic-parallels-deg", type=float, nargs=2, metavar=("PHI1", "PHI2"))
    p.add_argument("--reflectance-scaling", choices=SCALINGS, default="linear")
    p.add_argument("--out-dir", required=True, help="results/<site>/panoramas/<scan>")
    p.add_argument("--out-summary", required=True, help="results/<site>/panoramas/<scan>.json")
    return p


def _from_cli(kwargs: dict) -> dict:
    return kwargs | {"source": "command line"}


def _from_snakemake(smk) -> dict:
    params = dict(smk.params.panorama)
    keys = (
        "projections", "width_px", "height_px", "tiles", "resolution_deg", "elevation_range_deg", "pannini_d",
        "standard_parallel_deg", "conic_parallels_deg", "reflectance_scaling",
    )  # fmt: skip
    return dict(
        scan=smk.input.scan,
        scan_id=smk.params.scan_id,
        out_dir=smk.output.panoramas,
        out_summary=smk.output.summary,
        **{k: params[k] for k in keys if k in params},
    )


if __name__ == "__main__":
    main(
        "panorama", make_panoramas, build_parser, _from_cli, _from_snakemake, ("out_dir", "out_summary"),
        globals().get("snakemake"),
    )  # fmt: skip
