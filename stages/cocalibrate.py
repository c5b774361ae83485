"""cocalibrate: the camera's pose on the scanner head (T_scan_camera at head angle 0) from board captures.

For each calibration capture the board's inner corners are found twice, in the same canonical order
(:mod:`scanflow.board_fit`): in 3D in the fine scan (RANSAC plane, ICP outline, corners from the
reflectance pattern, refined by fitting the pattern to the points; scanner frame) and in 2D in the
photo (:func:`scanflow.chessboard.detect_corners` on the distorted photo, then the board's pose fitted
to the photo's pixels, :func:`scanflow.board_fit.refine_photo_board`). PnP with RANSAC (OpenCV, with
the distortion) gives each photo's ``T_camera_scan``, hence ``T_scan_camera0 = Rz(-angle) @
inv(T_camera_scan)``. Each capture's transform is scored by its reprojection error over all captures
(the paper's way to spot a bad capture: its transform explains the others badly); starting from the
best one, the 6 degrees of freedom of ``T_scan_camera0`` are refined over every usable capture's
corners (scipy least_squares, Huber loss). A capture whose corners stay more than ``reject_px``
(and 3x the best capture's score) off under the best start is left out of the refinement.

The camera is remounted each morning, so the workflow runs this once per day (``day``); run on all
days' captures at once (``day = "all"``) it gives the "single calibration" to compare against.
"""

import argparse
import logging
import time
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from scanflow import se3
from scanflow.board_fit import BoardFit, BoardNotFound, canonical_order, fit_board_file, refine_photo_board
from scanflow.camera import Camera, T_scan_camera_at
from scanflow.chessboard import detect_corners, object_points
from scanflow.errors import ScanflowError
from scanflow.files import read_json, write_json
from scanflow.stage import main

METHOD = (
    "Board corners from each capture's scan (RANSAC plane, ICP outline, reflectance pattern) and photo "
    "(corner detection, then the board's pose fitted to the pixels), PnP-RANSAC per photo, each capture's "
    "T_scan_camera0 scored by its reprojection error over all captures, the best one refined over all "
    "usable captures (least squares, Huber loss)."
)

log = logging.getLogger("scanflow.cocalibrate")
MAX_PHOTO_FIT_SHIFT_PX = 1.5  # the pixel fit's corners may move this far (RMS) from the detector's


@dataclass
class Capture:
    """One capture measured: ``entry`` is its record in the output JSON; the arrays are set when usable."""

    entry: dict
    corners: np.ndarray | None = None  # (cols*rows, 3) board corners, scanner frame
    uv: np.ndarray | None = None  # (cols*rows, 2) the same corners in the photo, distorted OpenCV pixels
    angle: float = 0.0  # head angle of the photo, rad
    T0: np.ndarray | None = None  # this capture's own T_scan_camera at head angle 0
    fit: BoardFit | None = None  # the board in the scan

    @property
    def usable(self) -> bool:
        return self.T0 is not None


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
    square_m (inner corners; optional margin_m, the white border). ``photo_fit``: refine the photo's
    corners by fitting the board to the pixels (False: the detector's corners as they are).
    """
    n = len(captures)
    if not (len(photos) == len(head_angles) == len(capture_ids) == n):
        raise ScanflowError(
            None,
            day,
            f"{n} captures, {len(photos)} photos, {len(head_angles)} head angles and {len(capture_ids)} ids: one each per capture",
        )
    if n == 0:
        raise ScanflowError(None, day, "no calibration captures")
    camera = _camera(intrinsics)
    measured = [
        measure_capture(
            scan, photo, angle, cid, camera, board, pnp_threshold_px=pnp_threshold_px, photo_fit=photo_fit, seed=seed
        )
        for scan, photo, angle, cid in zip(captures, photos, head_angles, capture_ids)
    ]
    T0, stats, used = solve(measured, camera, day, reject_px=reject_px)
    cols, rows, square = _board(board)
    write_json(
        out_extrinsic,
        {
            "day": day,
            "T_scan_camera": se3.to_rows(T0),
            "reprojection_px": stats,
            "captures_used": len(used),
            "start_capture": min(used, key=lambda c: c.entry["reprojection_px"]["mean"]).entry["id"],
            "captures": [c.entry for c in measured],
            "board": {"cols": cols, "rows": rows, "square_m": square},
            "method": METHOD,
        },
    )


def measure_capture(
    scan_path: str,
    photo_path: str,
    angle: float,
    capture_id: str,
    camera: Camera,
    board: dict,
    *,
    pnp_threshold_px: float = 3.0,
    photo_fit: bool = True,
    seed: int = 0,
    board_fit: BoardFit | None = None,
) -> Capture:
    """The board in one capture's scan and photo, and the capture's own T_scan_camera0 (when both found).

    ``board_fit``: the board already found in this scan (the scan is then not read again)."""
    cols, rows, square = _board(board)
    started = time.monotonic()
    entry = {"id": capture_id, "head_angle_rad": float(angle), "found_in_scan": False, "found_in_photo": False,
             "pnp_inliers": 0, "reprojection_px": None, "used": False}  # fmt: skip
    cap = Capture(entry=entry, angle=float(angle))
    try:
        fit = board_fit or fit_board_file(scan_path, cols, rows, square, margin_m=board.get("margin_m"), seed=seed)
    except BoardNotFound as e:
        log.warning("%s: %s", capture_id, e.one_line())
        entry["why_skipped"] = e.what
        fit = None
    else:
        entry["found_in_scan"] = True
        entry["scan"] = fit.diagnostics()
        cap.fit = fit
    gray, uv = _photo_corners(photo_path, camera, cols, rows)
    entry["found_in_photo"] = uv is not None
    if uv is None:
        log.warning("%s: no %d x %d chessboard in the photo %s", capture_id, cols, rows, photo_path)
        entry.setdefault("why_skipped", f"no {cols} x {rows} chessboard in the photo")
    if fit is None or uv is None:
        return cap
    cv2.setRNGSeed(int(seed))
    T_cam_board, inliers = _pnp(
        uv, camera.K, np.asarray(camera.dist, dtype=float), cols, rows, square, pnp_threshold_px
    )
    entry["pnp_inliers"] = int(inliers)
    if T_cam_board is None:
        entry["why_skipped"] = f"PnP found {inliers} inliers"
        log.warning("%s: PnP failed (%d inliers)", capture_id, inliers)
        return cap
    if photo_fit:
        try:
            pf = refine_photo_board(gray, camera, T_cam_board, cols, rows, square)
        except ValueError as e:
            log.warning("%s: photo fit not done (%s): the detected corners are used", capture_id, e)
        else:
            entry["photo_fit"] = {
                "pixels": pf.pixels,
                "rms_grey": pf.rms_grey,
                "corner_shift_px": pf.shift_px,
                "used": pf.shift_px <= MAX_PHOTO_FIT_SHIFT_PX,
            }
            if pf.shift_px <= MAX_PHOTO_FIT_SHIFT_PX:
                uv, T_cam_board = pf.corners_px, pf.T_camera_board
            else:  # a detector is good to a fraction of a pixel: a fit that moved further went astray
                log.warning(
                    "%s: photo fit moved the corners %.2f px: the detected corners are used", capture_id, pf.shift_px
                )
    T_cam_scan = T_cam_board @ se3.inverse(fit.T_scan_board)
    cap.T0 = se3.from_axis_angle([0, 0, 1], -float(angle)) @ se3.inverse(T_cam_scan)
    cap.corners, cap.uv = fit.corners, uv
    log.info("%s: board %d points, plane RMS %.1f mm, pattern fit moved the corners %.2f mm; photo: PnP %d inliers, "
             "pixel fit moved the corners %.3f px (%.1f s)", capture_id, fit.inliers, fit.plane_rms_m * 1e3,
             fit.pattern_shift_m * 1e3, inliers, entry.get("photo_fit", {}).get("corner_shift_px", 0.0),
             time.monotonic() - started)  # fmt: skip
    return cap


def solve(measured: list[Capture], camera: Camera, day: str, reject_px: float = 5.0):
    """(T_scan_camera0, {mean, max} reprojection px over the used captures, the used captures).

    Sets each usable capture's ``entry["reprojection_px"]`` (its own transform over all usable
    captures) and ``entry["used"]``. ScanflowError naming ``day`` when no capture is usable.
    """
    for c in measured:
        c.entry["used"] = False
        c.entry["reprojection_px"] = None
    usable = [c for c in measured if c.usable]
    if not usable:
        raise ScanflowError(
            None,
            day,
            f"no usable calibration capture (board found in both scan and photo) among {', '.join(c.entry['id'] for c in measured)}",
        )
    for c in usable:
        c.entry["reprojection_px"] = _stats(np.concatenate([_residuals(c.T0, o, camera) for o in usable]))
    best = min(usable, key=lambda c: c.entry["reprojection_px"]["mean"])
    limit = max(reject_px, 3 * best.entry["reprojection_px"]["mean"])
    used = [c for c in usable if c is best or _residuals(best.T0, c, camera).mean() <= limit]
    for c in used:
        c.entry["used"] = True
    for c in usable:
        if not c.entry["used"]:
            c.entry["why_skipped"] = (
                f"corners {_residuals(best.T0, c, camera).mean():.1f} px off under the best capture's transform (limit {limit:.1f} px)"
            )
            log.warning("%s: %s", c.entry["id"], c.entry["why_skipped"])
    T0 = _refine(best.T0, used, camera)
    stats = _stats(np.concatenate([_residuals(T0, c, camera) for c in used]))
    log.info("%s: %d of %d captures used (start: %s), reprojection mean %.3f px, max %.3f px",
             day, len(used), len(measured), best.entry["id"], stats["mean"], stats["max"])  # fmt: skip
    return T0, stats, used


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
        raise ScanflowError(
            path,
            None,
            f"photo is {gray.shape[1]} x {gray.shape[0]} px, the intrinsics are for {camera.width} x {camera.height}",
        )
    uv = detect_corners(gray, cols, rows)
    if uv is None:
        return gray, None
    return gray, uv[canonical_order(uv, cols, rows, gray, handed_sign=-1.0)]


def _pnp(uv, K, dist, cols, rows, square, threshold_px):
    """T_camera_board from the photo's corners and the inlier count.

    RANSAC on minimal 4-point samples (AP3P: OpenCV's 5-point EPnP samples are unstable on a planar
    target and leave half of good corners out); then on its inliers both planar solutions (IPPE) and
    RANSAC's own, each refined with Levenberg-Marquardt, the lowest error kept (a planar target far
    away has two poses that fit about equally), and the inliers re-counted over all corners with it.
    """
    obj = object_points(cols, rows, square)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj,
        uv,
        K,
        dist,
        iterationsCount=1000,
        reprojectionError=threshold_px,
        confidence=0.9999,
        flags=cv2.SOLVEPNP_AP3P,
    )
    if not ok or inl is None or len(inl) < 6:
        return None, 0 if inl is None else len(inl)
    inl = inl.ravel()
    for _ in range(3):
        candidates = [(rvec, tvec)]
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj[inl], uv[inl], K, dist, flags=cv2.SOLVEPNP_IPPE)
        candidates += list(zip(rvecs, tvecs))[:n]
        best_err = np.inf
        for r, t in candidates:
            r, t = cv2.solvePnPRefineLM(obj[inl], uv[inl], K, dist, r.copy(), t.copy())
            proj, _ = cv2.projectPoints(obj[inl], r, t, K, dist)
            err = float(np.mean(np.linalg.norm(proj.reshape(-1, 2) - uv[inl], axis=1)))
            if err < best_err:
                (rvec, tvec), best_err = (r, t), err
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
        new = np.flatnonzero(np.linalg.norm(proj.reshape(-1, 2) - uv, axis=1) < threshold_px)
        if len(new) < 6 or np.array_equal(new, inl):
            break
        inl = new
    return se3.make(cv2.Rodrigues(rvec)[0], tvec.ravel()), len(inl)


def _project(T_scan_camera0, c: Capture, camera: Camera) -> np.ndarray:
    T_cam_scan = se3.inverse(T_scan_camera_at(T_scan_camera0, c.angle))
    uv, _ = camera.project(se3.transform_points(T_cam_scan, c.corners))
    return uv


def _residuals(T_scan_camera0, c: Capture, camera) -> np.ndarray:
    return np.linalg.norm(_project(T_scan_camera0, c, camera) - c.uv, axis=1)


def _stats(res: np.ndarray) -> dict:
    return {"mean": float(np.mean(res)), "max": float(np.max(res))}


def _refine(T_start: np.ndarray, used: list[Capture], camera: Camera) -> np.ndarray:
    """Least squares over the 6 DoF of T_scan_camera0 (rotation vector and translation relative to the start)."""

    def pose(x):
        return se3.make(Rotation.from_rotvec(x[:3]).as_matrix() @ T_start[:3, :3], T_start[:3, 3] + x[3:])

    def fun(x):
        T = pose(x)
        return np.concatenate([(_project(T, c, camera) - c.uv).ravel() for c in used])

    sol = least_squares(
        fun, np.zeros(6), loss="huber", f_scale=1.0, x_scale=np.array([1e-3] * 3 + [1e-3] * 3), xtol=1e-12, ftol=1e-12
    )
    return pose(sol.x)


# -- command line and Snakemake ---------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/cocalibrate.py", description=__doc__.splitlines()[0])
    p.add_argument(
        "--captures", nargs="+", required=True, help="imported calibration scans (import/calibration/<id>.ply)"
    )
    p.add_argument("--photos", nargs="+", required=True, help="one photo per capture, in the same order")
    p.add_argument("--head-angles", nargs="+", type=float, required=True, help="head angle of each photo, radians")
    p.add_argument("--ids", dest="capture_ids", nargs="+", required=True, help="capture ids")
    p.add_argument("--intrinsics", required=True, help="camera intrinsics JSON (Camera.to_dict form)")
    p.add_argument(
        "--board", nargs=3, metavar=("COLS", "ROWS", "SQUARE_M"), required=True, help="inner corners and square size"
    )
    p.add_argument("--day", required=True, help="the day (or 'all')")
    p.add_argument("--out-extrinsic", required=True)
    p.add_argument(
        "--no-photo-fit", dest="photo_fit", action="store_false", help="use the detector's photo corners as they are"
    )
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
        head_angles=(
            [float(a) for a in smk.params.head_angles]
            if hasattr(smk.params, "head_angles")
            else _head_angles(list(smk.input.photo_summaries))
        ),
        capture_ids=list(smk.params.capture_ids),
        intrinsics=smk.input.intrinsics,
        board=dict(smk.params.board),
        day=smk.params.day,
        out_extrinsic=smk.output.extrinsic,
    )


if __name__ == "__main__":
    main(
        "cocalibrate",
        cocalibrate,
        build_parser,
        _from_cli,
        _from_snakemake,
        ("out_extrinsic",),
        globals().get("snakemake"),
    )
