"""Chessboard corners in photos and the board's own coordinates (OpenCV conventions).

Inner corners ``cols x rows``; object points ``(i * square, j * square, 0)`` with i fastest, the order
OpenCV returns image corners in for a board seen upright. Shared by the intrinsics and cocalibrate stages.
"""

from __future__ import annotations

import cv2
import numpy as np


def object_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """(cols*rows, 3) corner coordinates in the board frame, metres."""
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([i.ravel() * square_m, j.ravel() * square_m, np.zeros(cols * rows)], axis=1)


# Full size first, then smaller copies: OpenCV's detectors miss some boards at full size that they find
# in a smaller copy. The demo's board_00.jpg (100 px squares, steep, near the image's corner) is found by
# the classic detector from 0.9 of its size down and by the SB detector from 0.5 down, by neither at 1.
DETECT_SCALES = (1.0, 0.5, 0.25)
SUBPIX_WINDOW_MAX = 11  # cornerSubPix half-window (px) of the classic detector, as OpenCV's samples
SUBPIX_WINDOW_SHARE = 0.3  # ... and at most this share of a square's side, so that no other corner is in it


def detect_corners(gray: np.ndarray, cols: int, rows: int, scales=DETECT_SCALES) -> np.ndarray | None:
    """Sub-pixel inner corners (cols*rows, 2) in OpenCV pixels, or None when the board is not found.

    The sector-based detector (findChessboardCornersSB) is tried first: it is accurate to about 0.1 px
    without a refinement step; the classic detector plus cornerSubPix is the fallback. Both are tried at
    each of ``scales`` in turn (the image area-averaged down); corners found in a smaller copy are
    refined on the full image with cornerSubPix.
    """
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)
    for scale in scales:
        image = gray if scale == 1 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        corners = _detect(image, cols, rows)
        if corners is None:
            continue
        if scale != 1:  # pixel centres at integers: u_full + 0.5 = (u_small + 0.5) / scale
            corners = _refine(gray, ((corners + 0.5) / scale - 0.5).astype(np.float32), cols)
        return corners.reshape(-1, 2).astype(np.float64)
    return None


def _detect(gray, cols, rows):
    found, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
    if found:
        return corners
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    return _refine(gray, corners, cols)


def _refine(gray, corners, cols):
    """cornerSubPix with a half-window of at most SUBPIX_WINDOW_MAX px and SUBPIX_WINDOW_SHARE of the
    shortest distance between neighbouring corners."""
    grid = corners.reshape(-1, cols, 2).astype(np.float64)
    side = min(np.linalg.norm(np.diff(grid, axis=1), axis=2).min(), np.linalg.norm(np.diff(grid, axis=0), axis=2).min())
    half = int(max(2, min(SUBPIX_WINDOW_MAX, SUBPIX_WINDOW_SHARE * side)))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    return cv2.cornerSubPix(gray, np.ascontiguousarray(corners, np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), criteria)
