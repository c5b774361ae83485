"""scanflow.chessboard: corner detection at full size and in smaller copies (synthetic board, known corners)."""

import cv2
import numpy as np
import pytest

from scanflow.chessboard import detect_corners

COLS, ROWS = 9, 6


def board_photo(square_px=90.0, size=(1600, 1067), supersample=4):
    """A board of (COLS+1) x (ROWS+1) squares with a white margin on a grey wall, seen in perspective:
    drawn `supersample` times larger and area-averaged down (an anti-aliased photo). Returns the image
    and the true inner corners (OpenCV pixels, pixel centres at integers)."""
    s = supersample
    sq = square_px * s
    tex = np.full((int((ROWS + 2) * sq), int((COLS + 2) * sq)), 235, np.uint8)
    for a in range(COLS + 1):
        for b in range(ROWS + 1):
            if (a + b) % 2 == 0:
                tex[int((b + 0.5) * sq) : int((b + 1.5) * sq), int((a + 0.5) * sq) : int((a + 1.5) * sq)] = 20
    # texture corner (i, j) at ((i + 1.5) sq, (j + 1.5) sq) in texture pixel *edges*; a perspective view
    w, h = tex.shape[1], tex.shape[0]
    W, H = size[0] * s, size[1] * s
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[0.18 * W, 0.12 * H], [0.80 * W, 0.20 * H], [0.74 * W, 0.86 * H], [0.22 * W, 0.78 * H]])
    Hm = cv2.getPerspectiveTransform(src, dst)
    big = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR, borderValue=110)
    image = cv2.resize(big, size, interpolation=cv2.INTER_AREA)
    j, i = np.mgrid[0:ROWS, 0:COLS]
    edges = np.stack([(i.ravel() + 1.5) * sq, (j.ravel() + 1.5) * sq], 1)  # continuous coordinates (edges at 0)
    mapped = cv2.perspectiveTransform(edges[None].astype(np.float64), Hm)[0]
    return image, mapped / s - 0.5  # big-image continuous -> photo pixel centres at integers


def rms_to_truth(found, truth):
    """RMS distance to the true corners; a 9 x 6 board may come back in reverse order (its 180-degree
    symmetry), which names the same corners."""
    return min(float(np.sqrt(np.mean(np.sum((f - truth) ** 2, axis=1)))) for f in (found, found[::-1]))


@pytest.fixture(scope="module")
def photo():
    return board_photo()


def test_full_size_detection_is_sub_pixel(photo):
    image, truth = photo
    found = detect_corners(image, COLS, ROWS, scales=(1.0,))
    assert found is not None and found.shape == (COLS * ROWS, 2)
    assert rms_to_truth(found, truth) < 0.1


def test_a_smaller_copy_finds_the_board_and_full_size_refines_it(photo):
    """Corners found in a half-size copy, mapped back (pixel centres at integers) and refined with
    cornerSubPix on the full image, are as close to the truth as full-size detection."""
    image, truth = photo
    errors = {}
    for scale in (0.5, 0.25):
        found = detect_corners(image, COLS, ROWS, scales=(scale,))
        assert found is not None
        errors[scale] = rms_to_truth(found, truth)
        assert errors[scale] < 0.1, f"scale {scale}: {errors[scale]:.3f} px RMS"
    # the mapping back alone (no refinement) keeps the half-size detector's error, doubled (0.15 px here)
    small = cv2.resize(image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    ok, raw = cv2.findChessboardCornersSB(small, (COLS, ROWS), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    assert ok and rms_to_truth((raw.reshape(-1, 2) + 0.5) / 0.5 - 0.5, truth) > 1.5 * errors[0.5]


def test_no_board_at_any_scale():
    wall = np.random.default_rng(3).integers(80, 140, (600, 800), dtype=np.uint8)
    assert detect_corners(wall, COLS, ROWS) is None
