"""cocalibrate: the camera's pose on the scanner head (T_scan_camera at head angle 0) from board captures.

For each calibration capture the board's inner corners are found twice: in 3D in the fine scan
(:mod:`scanflow.board_fit`: plane, outline, reflectance pattern; scanner frame) and in 2D in the photo
(:func:`scanflow.chessboard.detect_corners` on the distorted photo), both in the same canonical order.
PnP with RANSAC (OpenCV, with the distortion) gives each photo's ``T_camera_scan``, hence
``T_scan_camera0 = Rz(-angle) @ inv(T_camera_scan)``. Each capture's transform is scored by its
reprojection error over all captures (a bad capture shows as a transform that explains the others
badly); starting from the best one, the 6 degrees of freedom of ``T_scan_camera0`` are refined over
every usable capture's corners (scipy least_squares, Huber loss). Captures whose corners stay far
off (``reject_px``) are dropped from the refinement.

The camera is remounted each morning, so the workflow runs this once per day (``day``); run on all
days' captures at once (``day = "all"``) it gives the "single calibration" to compare against.
"""

import argparse
import logging
import time

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from scanflow import se3
from scanflow.board_fit import BoardNotFound, canonical_order, fit_board_file, refine_photo_board
from scanflow.camera import Camera, T_scan_camera_at
from scanflow.chessboard import detect_corners, object_points
from scanflow.errors import ScanflowError
from scanflow.files import read_json, write_json
from scanflow.stage import main

METHOD = (
    "Board corners found in each capture's scan (RANSAC plane, ICP outline, corners from the reflectance "
    "pattern) and photo, PnP-RANSAC per photo, each capture's T_scan_camera0 scored by its reprojection "
    "error over all captures, the best one refined over all usable captures (least squares, Huber loss)."
)


def cocalibrate(
    captures: list[str],
    photos: list[str],
    head_angles: list[float],
    capture_ids: list[str],
    intrinsics: str,
    board: dict,
    day: str,
    out_extrinsic: str,
    pnp_threshold_px: float = 3.0,
    reject_px: float = 5.0,
    photo_fit: bool = True,
    seed: int = 0,
) -> None:
    """Write ``out_extrinsic`` (JSON): T_scan_camera at head angle 0 for ``day`` and per-capture figures.

    ``captures``: imported calibration scans (.ply); ``photos``: one raw photo per capture; ``head_angles``:
    the head angle of each photo (rad); ``intrinsics``: Camera.to_dict() JSON; ``board``: cols, rows,
    square_m (inner corners; optional margin_m).
    """
    log = logging.getLogger("scanflow.cocalibrate")
    n = len(captures)
    if not (len(photos) == len(head_angles) == len(capture_ids) == n):
        raise ScanflowError(None, day, f"{n} captures, {len(photos)} photos, {len(head_angles)} head angles and {len(capture_ids)} ids: one each per capture")
    if n == 0:
        raise ScanflowError(None, day, "no calibration captures")
    cols, rows, square = _board(board)
    margin = board.get("margin_m")
    camera = _camera(intrinsics)
    K, dist = camera.K, np.asarray(camera.dist, dtype=float)
    cv2.setRNGSeed(int(seed))

    entries, usable = [], []
    for scan_path, photo_path, angle, cid in zip(captures, photos, head_angles, capture_ids):
        started = time.monotonic()
        entry = {"id": cid, "head_angle_rad": float(angle), "found_in_scan": False, "found_in_photo": False, "pnp_inliers": 0, "reprojection_px": None}
        entries.append(entry)
        try:
            fit = fit_board_file(scan_path, cols, rows, square, margin_m=margin, seed=seed)
        except BoardNotFound as e:
            log.warning("%s: %s", cid, e.one_line())
            entry["why_skipped"] = e.what
        else:
            entry["found_in_scan"] = True
            entry["scan"] = fit.diagnostics()
        gray, uv = _photo_corners(photo_path, camera, cols, rows)
        entry["found_in_photo"] = uv is not None
        if uv is None:
            log.warning("%s: no %d x %d chessboard in the photo %s", cid, cols, rows, photo_path)
            entry.setdefault("why_skipped", f"no {cols} x {rows} chessboard in the photo")
        if not (entry["found_in_scan"] and entry["found_in_photo"]):
            continue
        T_cam_board, inliers = _pnp(uv, K, dist, cols, rows, square, pnp_threshold_px)
        entry["pnp_inliers"] = int(inliers)
        if T_cam_board is None or inliers < 6:
            entry["why_skipped"] = f"PnP found {inliers} inliers"
            log.warning("%s: PnP failed (%d inliers)", cid, inliers)
            continue
        if photo_fit:
            try:
                pf = refine_photo_board(gray, camera, T_cam_board, cols, rows, square)
            except ValueError as e:
                log.warning("%s: photo fit not done (%s): the detected corners are used", cid, e)
            else:
                entry["photo_fit"] = {"pixels": pf.pixels, "rms_grey": pf.rms_grey, "corner_shift_px": pf.shift_px}
                uv, T_cam_board = pf.corners_px, pf.T_camera_board
        T_cam_scan = T_cam_board @ se3.inverse(fit.T_scan_board)
        T0 = se3.from_axis_angle([0, 0, 1], -float(angle)) @ se3.inverse(T_cam_scan)
        usable.append({"entry": entry, "corners": fit.corners, "uv": uv, "angle": float(angle), "T0": T0})
        log.info("%s: board %d points, plane RMS %.1f mm, corners %.2f mm off the grid; photo corners found, PnP %d inliers (%.1f s)",
                 cid, fit.inliers, fit.plane_rms_m * 1e3, fit.corner_fit_rms_m * 1e3, inliers, time.monotonic() - started)  # fmt: skip
    if not usable:
        raise ScanflowError(None, day, f"no usable calibration capture (board found in scan and photo): {', '.join(e['id'] for e in entries)}")

    # Each capture's own transform, scored over all captures.
    for u in usable:
        u["entry"]["reprojection_px"] = _stats(np.concatenate([_residuals(u["T0"], v, camera) for v in usable]))
    best = min(usable, key=lambda u: u["entry"]["reprojection_px"]["mean"])
    used = [u for u in usable if _stats(_residuals(best["T0"], u, camera))["mean"] <= max(reject_px, 3 * best["entry"]["reprojection_px"]["mean"])]
    if best not in used:  # cannot happen unless the best explains itself worse than the others
        used.append(best)
    for u in usable:
        u["entry"]["used"] = u in used
    T0 = _refine(best["T0"], used, camera)
    res = np.concatenate([_residuals(T0, u, camera) for u in used])
    stats = _stats(res)
    log.info("%s: %d of %d captures used (best start %s), reprojection mean %.3f px, max %.3f px",
             day, len(used), n, best["entry"]["id"], stats["mean"], stats["max"])  # fmt: skip
    write_json(
        out_extrinsic,
        {
            "day": day,
            "T_scan_camera": se3.to_rows(T0),
            "reprojection_px": stats,
            "captures_used": len(used),
            "start_capture": best["entry"]["id"],
            "captures": entries,
            "board": {"cols": cols, "rows": rows, "square_m": square},
            "method": METHOD,
        },
    )


# -- pieces -----------------------------------------------------------------------------------------


def _board(board: dict):
    try:
        cols, rows, square = int(board["cols"]), int(board["rows"]), float(board["square_m"])
    except (KeyError, TypeError, ValueError) as e:
        raise ScanflowError(None, "board", f"expected cols, rows, square_m: {e}") from None
    if cols < 3 or rows < 3 or not square > 0:
        raise ScanflowError(None, "board", f"cols={cols}, rows={rows} must be >= 3 and square_m={square} > 0")
    return cols, rows, square


def _camera(path: str) -> Camera:
    d = read_json(path)
    try:
        return Camera.from_dict(d)
    except (KeyError, TypeError, ValueError) as e:
        raise ScanflowError(path, None, f"not a camera: {e}") from None


def _photo_corners(path: str, camera: Camera, cols: int, rows: int):
    """The grey photo and its inner corners (distorted OpenCV pixels) in the canonical order (or None)."""
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise ScanflowError(path, None, "cannot read the photo")
    if gray.shape != (camera.height, camera.width):
        raise ScanflowError(path, None, f"photo is {gray.shape[1]} x {gray.shape[0]} px, the intrinsics are for {camera.width} x {camera.height}")
    uv = detect_corners(gray, cols, rows)
    if uv is None:
        return gray, None
    return gray, uv[canonical_order(uv, cols, rows, gray, handed_sign=-1.0)]


def _pnp(uv, K, dist, cols, rows, square, threshold_px):
    """T_camera_board from the photo's corners: RANSAC for the inliers, then on them both planar
    solutions (IPPE) refined with Levenberg-Marquardt, the one with the lower error kept (a planar
    target has two poses that fit about equally from far; RANSAC's own answer may be the wrong one)."""
    obj = object_points(cols, rows, square)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj, uv, K, dist, iterationsCount=500, reprojectionError=threshold_px, confidence=0.9999, flags=cv2.SOLVEPNP_ITERATIVE
    )
    if not ok or inl is None or len(inl) < 6:
        return None, 0 if inl is None else len(inl)
    inl = inl.ravel()
    candidates = [(rvec, tvec)]
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj[inl], uv[inl], K, dist, flags=cv2.SOLVEPNP_IPPE)
    candidates += list(zip(rvecs, tvecs))[:n]
    best, best_err = None, np.inf
    for r, t in candidates:
        r, t = cv2.solvePnPRefineLM(obj[inl], uv[inl], K, dist, r.copy(), t.copy())
        proj, _ = cv2.projectPoints(obj[inl], r, t, K, dist)
        err = float(np.mean(np.linalg.norm(proj.reshape(-1, 2) - uv[inl], axis=1)))
        if err < best_err:
            best, best_err = (r, t), err
    return se3.make(cv2.Rodrigues(best[0])[0], best[1].ravel()), len(inl)


def _project(T_scan_camera0, u, camera: Camera) -> np.ndarray:
    T_cam_scan = se3.inverse(T_scan_camera_at(T_scan_camera0, u["angle"]))
    uv, _ = camera.project(se3.transform_points(T_cam_scan, u["corners"]))
    return uv


def _residuals(T_scan_camera0, u, camera) -> np.ndarray:
    return np.linalg.norm(_project(T_scan_camera0, u, camera) - u["uv"], axis=1)


def _stats(res: np.ndarray) -> dict:
    return {"mean": float(np.mean(res)), "max": float(np.max(res))}


def _refine(T_start: np.ndarray, used: list[dict], camera: Camera) -> np.ndarray:
    """Least squares over the 6 DoF of T_scan_camera0 (rotation vector and translation relative to the start)."""

    def pose(x):
        return se3.make(Rotation.from_rotvec(x[:3]).as_matrix() @ T_start[:3, :3], T_start[:3, 3] + x[3:])

    def fun(x):
        T = pose(x)
        return np.concatenate([(_project(T, u, camera) - u["uv"]).ravel() for u in used])

    sol = least_squares(fun, np.zeros(6), loss="huber", f_scale=1.0, x_scale=np.array([1e-3] * 3 + [1e-3] * 3), xtol=1e-12, ftol=1e-12)
    return pose(sol.x)


# -- command line and Snakemake ---------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/cocalibrate.py", description=__doc__.splitlines()[0])
    p.add_argument("--captures", nargs="+", required=True, help="imported calibration scans (import/calibration/<id>.ply)")
    p.add_argument("--photos", nargs="+", required=True, help="one photo per capture, in the same order")
    p.add_argument("--head-angles", nargs="+", type=float, required=True, help="head angle of each photo, radians")
    p.add_argument("--ids", dest="capture_ids", nargs="+", required=True, help="capture ids")
    p.add_argument("--intrinsics", required=True, help="camera intrinsics JSON (Camera.to_dict form)")
    p.add_argument("--board", nargs=3, metavar=("COLS", "ROWS", "SQUARE_M"), required=True, help="inner corners and square size")
    p.add_argument("--day", required=True, help="the day (or 'all')")
    p.add_argument("--out-extrinsic", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    cols, rows, sq = kwargs["board"]
    return dict(kwargs, board={"cols": int(cols), "rows": int(rows), "square_m": float(sq)})


def _head_angles(photo_summaries: list[str]) -> list[float]:
    """Each capture's head angle, from its import_photos summary (angles are data, not config)."""
    from scanflow.files import read_json

    return [float(read_json(p)["photos"][0]["head_angle_rad"]) for p in photo_summaries]


def _from_snakemake(smk) -> dict:
    return dict(
        captures=list(smk.input.captures),
        photos=list(smk.input.photos),
        head_angles=_head_angles(list(smk.input.photo_summaries)),
        capture_ids=list(smk.params.capture_ids),
        intrinsics=smk.input.intrinsics,
        board=dict(smk.params.board),
        day=smk.params.day,
        out_extrinsic=smk.output.extrinsic,
    )


if __name__ == "__main__":
    main("cocalibrate", cocalibrate, build_parser, _from_cli, _from_snakemake, ("out_extrinsic",), globals().get("snakemake"))
