"""export: the registered, coloured model in open formats (docs/export.md).

Writes, from the scans (coloured where the camera chain ran), their poses (``global`` where the
site was registered) and the undistorted photos:
  <site>.laz           every placed scan in the site frame, LAS 1.4 point format 7, CRS as WKT
  <site>.copc.laz      the same points as COPC (an octree of LAZ chunks: streamed by region and level)
  scans/<scan>.laz     the same per scan
  <site>.ply           binary PLY of the merged model (xyz, rgb, reflectance, scan index)
  <site>.e57           every scan in its own frame with its pose, grid, intensity, colour, plus the
                       photos as pinhole images with their poses
  matrices/<scan>.txt  T_site_scan as text; frames/<scan>.frames, .pose: the same for 3DTK
  export.json          counts, the scans left out (no pose) and why, the CRS
Scans are read one at a time; a scan the pose source could not place is left out of every
registered product and listed in export.json (its raw file is still in the deposit).
"""

import argparse
import logging
import shutil
from pathlib import Path

import numpy as np

from drivers.threedtk import write_frames, write_pose
from scanflow import export as ex
from scanflow import se3
from scanflow.copc import CopcWriter
from scanflow.camera import T_scan_camera_at
from scanflow.e57_export import E57Image, E57Scan, write_e57
from scanflow.errors import ScanflowError
from scanflow.files import atomic_path, read_json, read_poses, write_json
from scanflow.scanfile import read_scan
from scanflow.stage import main

log = logging.getLogger("scanflow.export")


def _folder(path: Path, parts: list) -> Path:
    """A fresh temporary folder beside ``path``; renamed onto it when complete (removed if not)."""
    tmp = path.with_name(f".{path.name}.part")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    parts.append(tmp)
    return tmp


def _publish(tmp: Path, path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
    tmp.rename(path)


def _photos(scan_id: str, cameras: dict, extrinsics: dict, day: str, T_site_scan: np.ndarray, sensor: dict):
    """The undistorted photos of one scan as E57 images (site-frame camera poses, pinhole intrinsics)."""
    if scan_id not in cameras:
        return []
    summary_path, folder = cameras[scan_id]
    summary = read_json(summary_path)
    cam = summary.get("camera") or {}
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        if not isinstance(cam.get(key), (int, float)):
            raise ScanflowError(summary_path, f"camera.{key}", "missing or not a number")
    if day not in extrinsics:
        raise ScanflowError(summary_path, "day", f"no camera-scanner extrinsic for day {day}")
    T0 = np.asarray(read_json(extrinsics[day])["T_scan_camera"], dtype=float)
    images = []
    for k, photo in enumerate(summary.get("photos", [])):
        path = Path(folder) / photo["file"]
        if not path.is_file():
            raise ScanflowError(summary_path, f"photos[{k}].file", f"{path} not found")
        images.append(E57Image(
            name=Path(photo["file"]).stem, scan_name=scan_id,
            pose=T_site_scan @ T_scan_camera_at(T0, float(photo["head_angle_rad"])),
            jpeg=path.read_bytes(), width=int(cam["width"]), height=int(cam["height"]),
            fx=float(cam["fx"]), fy=float(cam["fy"]), cx=float(cam["cx"]), cy=float(cam["cy"]), sensor=sensor,
        ))  # fmt: skip
    return images


def export_model(**kwargs) -> None:
    """See the module docstring; a failure leaves no temporary folder behind."""
    parts: list[Path] = []
    try:
        _export(parts=parts, **kwargs)
    except BaseException:
        for tmp in parts:
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def _export(parts: list, scans: list[str], summaries: list[str], poses: str, pose_source: str, site: dict, days: list[dict],
                 instruments: dict, scan_days: dict, cameras: dict, extrinsics: dict,
                 out_e57: str, out_laz: str, out_copc: str, out_ply: str, out_scans: str, out_matrices: str, out_frames: str,
                 out_summary: str, chunk_points: int = ex.CHUNK_POINTS) -> None:  # fmt: skip
    import laspy

    if not isinstance(chunk_points, int) or chunk_points < 1:
        raise ScanflowError(None, "--chunk-points", f"expected a whole number of points >= 1, got {chunk_points!r}")
    imports = [read_json(p) for p in summaries]
    ids = [s["scan_id"] for s in imports]
    placed = read_poses(poses)
    kept = [k for k, s in enumerate(ids) if s in placed]
    left_out = [s for s in ids if s not in placed]
    if not kept:
        raise ScanflowError(poses, None, f"the {pose_source} poses place none of the {len(ids)} scans")
    for s in left_out:
        log.warning("%s: no %s pose, left out of the registered model (its raw scan stays in the deposit)",
                    s, pose_source)  # fmt: skip
    crs = ex.site_crs(site, ids[0])
    acquired = [s.get("driver_meta", {}).get("acquired") for s in imports]
    # Offsets from the data (a projected CRS puts sites millions of metres from the origin): the placed
    # scans' bounding boxes from their import summaries, no point read twice.
    low, high = ex.site_bounds([(imports[k]["bbox"]["min"], imports[k]["bbox"]["max"]) for k in kept],
                               [placed[ids[k]] for k in kept])  # fmt: skip
    offset = ex.las_offset(low, high, where=summaries[kept[0]])
    # Reflectance as each source gives it, with the range it declared (LAS 0..65535, PCD 0..255, E57
    # intensityLimits, ...): the E57 keeps values and range, LAS scales the range onto its 16 bits.
    ranges = {ids[k]: ex.reflectance_range(imports[k], summaries[k]) for k in kept}
    header = ex.las_header(crs, ids, ex.creation_date(days, acquired), offset=offset, reflectance_ranges=ranges)
    total = sum(int(imports[k]["points"]) for k in kept)
    sensors = {s: dict(instruments.get("scanner", {})) for s in ids}
    camera_sensor = dict(instruments.get("camera", {}))
    log.info("exporting %d scans, %d points, poses from %s", len(kept), total, pose_source)

    tmp_scans, tmp_matrices, tmp_frames = (_folder(Path(p), parts) for p in (out_scans, out_matrices, out_frames))
    counts = {}
    spill = _folder(Path(out_copc).with_name(f"{Path(out_copc).name}.buckets"), parts)
    with atomic_path(out_laz) as tmp_laz, atomic_path(out_ply) as tmp_ply, atomic_path(out_copc) as tmp_copc:
        copc = CopcWriter(tmp_copc, header, low, high, total, spill)
        with laspy.open(str(tmp_laz), mode="w", header=header, do_compress=True) as merged, open(tmp_ply, "wb") as ply:
            stream = ex.PlyStream(ply, total, [f"scanflow export of {site['id']}: site frame, metres",
                                               f"scan_index k is scan {{k}} of: {' '.join(ids)}"]
                                  + [f"reflectance of {s}: {lo:g} .. {hi:g} ({how})" for s, (lo, hi, how) in ranges.items()])  # fmt: skip
            for n, k in enumerate(kept, start=1):
                scan_id, path = ids[k], scans[k]
                T = np.asarray(placed[scan_id], dtype=float)
                scan = read_scan(path)
                if len(scan.xyz) != int(imports[k]["points"]):
                    raise ScanflowError(path, "vertex", f"{len(scan.xyz)} points, the import summary says "
                                        f"{imports[k]['points']}")  # fmt: skip
                coloured = ex.coloured_mask(scan, scan.meta.get("colour"), path)
                gps = ex.gps_standard_seconds(acquired[k])
                with laspy.open(str(tmp_scans / f"{scan_id}.laz"), mode="w", header=header, do_compress=True) as one:
                    for start in range(0, len(scan.xyz), chunk_points):  # a chunk's records, not a scan's
                        part = scan.part(start, start + chunk_points)
                        mask = None if coloured is None else coloured[start : start + chunk_points]
                        points = ex.registered_points(header, part, T, k + 1, gps, mask, path,
                                                      reflectance_range=ranges[scan_id][:2], first=start)  # fmt: skip
                        merged.write_points(points)
                        one.write_points(points)
                        copc.add(points)
                        stream.write(se3.transform_points(T, part.xyz), part.rgb, part.reflectance, k + 1,
                                     mask if mask is not None else 0)  # fmt: skip
                        del points, part
                (tmp_matrices / f"{scan_id}.txt").write_text(ex.matrix_text(scan_id, T))
                write_frames(tmp_frames / f"{scan_id}.frames", [(T, 3 if pose_source == "global" else 1)])
                write_pose(tmp_frames / f"{scan_id}.pose", T)
                counts[scan_id] = {"points": len(scan.xyz),
                                   "coloured": int(coloured.sum()) if coloured is not None else 0}  # fmt: skip
                log.info("[%d/%d] %s: %d points", n, len(kept), scan_id, len(scan.xyz))
            stream.close()
            del scan, coloured  # the last scan's arrays: not held through the octree and the E57
        log.info("COPC: building the octree of %d points (%d buckets)", total, len(copc.buckets))
        copc_summary = copc.close()
        shutil.rmtree(spill)
        log.info("COPC: %d nodes on levels %d..%d", copc_summary["nodes"], *copc_summary["levels"])

        def e57_scans():  # read again, one at a time: the E57 writer consumes them lazily
            for k in kept:
                scan = read_scan(scans[k])
                coloured = ex.coloured_mask(scan, scan.meta.get("colour"), scans[k])
                yield E57Scan(
                    name=ids[k], pose=np.asarray(placed[ids[k]], dtype=float), xyz=scan.xyz,
                    intensity=(scan.reflectance if scan.reflectance is not None
                               else np.zeros(len(scan.xyz), np.float32)),
                    row=scan.row, column=scan.column, rgb=scan.rgb,  # the photos' colour, else the source's
                    rgb_valid=coloured, sensor=sensors[ids[k]], acquired_iso=acquired[k],
                    description=f"{ids[k]} of {site['id']}, day {scan_days.get(ids[k], '')}",
                    intensity_limits=ranges[ids[k]][:2],
                )  # fmt: skip
                del scan, coloured  # one scan in memory: not this one while the next is read

        def e57_images():
            for k in kept:
                T = np.asarray(placed[ids[k]], dtype=float)
                yield from _photos(ids[k], cameras, extrinsics, scan_days.get(ids[k], ""), T, camera_sensor)

        e57_counts = write_e57(out_e57, e57_scans(), e57_images(), guid_seed=f"scanflow:{site['id']}",
                               coordinate_metadata=crs.to_wkt(), xyz_resolution_m=ex.SCALE_M)
    for tmp, out in ((tmp_scans, out_scans), (tmp_matrices, out_matrices), (tmp_frames, out_frames)):
        _publish(tmp, Path(out))
    log.info("E57: %d scans, %d images", e57_counts["scans"], e57_counts["images"])
    write_json(out_summary, {
        "points": total, "scans": len(kept), "images": int(e57_counts["images"]),
        "pose_source": pose_source, "left_out": [[s, f"no {pose_source} pose"] for s in left_out],
        "per_scan": counts, "crs_wkt": crs.to_wkt(), "crs_from_config": bool(site.get("crs")),
        "las": {"version": "1.4", "point_format": ex.LAS_POINT_FORMAT, "scale_m": ex.SCALE_M,
                "offset_m": offset.tolist(), "site_bbox_m": {"min": low.tolist(), "max": high.tolist()},
                "intensity_from_reflectance": {s: {"range": list(r[:2]), "how": r[2]} for s, r in ranges.items()},
                "extra_bytes": [n for n, _, _ in ex.EXTRA_DIMS]},
        "copc": copc_summary,
    })  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/export.py", description=__doc__.splitlines()[0])
    p.add_argument("--site-config", required=True, help="the site's YAML (site section, days, instruments)")
    p.add_argument("--poses", required=True, help="results/<site>/poses/<source>.json")
    p.add_argument("--scans", nargs="+", required=True, help="scan PLYs in campaign order (coloured where available)")
    p.add_argument("--summaries", nargs="+", required=True, help="results/<site>/import/<scan>.json, same order")
    p.add_argument("--photos", nargs="*", default=[], metavar="SCAN=SUMMARY",
                   help="undistort summaries (results/<site>/undistort/<scan>.json; photos in the folder beside)")
    p.add_argument("--extrinsic", nargs="*", default=[], metavar="DAY=FILE", help="results/<site>/camera/extrinsics/<day>.json")
    p.add_argument("--out", required=True, help="the export folder (results/<site>/export)")
    p.add_argument("--chunk-points", type=int, default=ex.CHUNK_POINTS,
                   help=f"points converted and written at a time (default {ex.CHUNK_POINTS:,})")
    return p


def _from_cli(a: dict) -> dict:
    from scanflow.config import load_site, scans
    from scanflow.stage import day_files

    config = load_site(a["site_config"])
    site_id, out = config["site"]["id"], Path(a["out"])
    cameras = {s: (f, str(Path(f).with_suffix(""))) for s, f in day_files(a["photos"]).items()}
    return dict(
        scans=a["scans"], summaries=a["summaries"], poses=a["poses"], pose_source=Path(a["poses"]).stem,
        site=config["site"], days=config["days"], instruments=config["site"].get("instruments", {}),
        scan_days={s["id"]: s["day"] for s in scans(config)}, cameras=cameras, extrinsics=day_files(a["extrinsic"]),
        out_e57=str(out / f"{site_id}.e57"), out_laz=str(out / f"{site_id}.laz"),
        out_copc=str(out / f"{site_id}.copc.laz"), out_ply=str(out / f"{site_id}.ply"),
        out_scans=str(out / "scans"), out_matrices=str(out / "matrices"), out_frames=str(out / "frames"),
        out_summary=str(out / "export.json"), chunk_points=a["chunk_points"],
    )


def _from_snakemake(smk) -> dict:
    o = smk.output
    return dict(
        scans=list(smk.input.scans), summaries=list(smk.input.summaries), poses=smk.input.poses,
        pose_source=smk.params.pose_source, site=smk.config["site"], days=smk.config["days"],
        instruments=smk.config["site"].get("instruments", {}), scan_days=dict(smk.params.scan_days),
        cameras={s: (f, str(Path(f).with_suffix(""))) for s, f in zip(smk.params.photo_scans, smk.input.photos)},
        extrinsics=dict(zip(smk.params.extrinsic_days, smk.input.extrinsics)),
        out_e57=o.e57, out_laz=o.laz, out_copc=o.copc, out_ply=o.ply, out_scans=o.scans, out_matrices=o.matrices,
        out_frames=o.frames, out_summary=o.summary,
    )


OUTPUTS = ("out_e57", "out_laz", "out_copc", "out_ply", "out_scans", "out_matrices", "out_frames", "out_summary")

if __name__ == "__main__":
    main("export", export_model, build_parser, _from_cli, _from_snakemake, OUTPUTS, globals().get("snakemake"))
