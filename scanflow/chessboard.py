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


def detect_corners(gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """Sub-pixel inner corners (cols*rows, 2) in OpenCV pixels, or None when the board is not found.

    The sector-based detector (findChessboardCornersSB) is tried first: it is accurate to about 0.1 px
    without a refinement step; the classic detector plus cornerSubPix is the fallback.
    """
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)
    found, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
    if not found:
        found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)
