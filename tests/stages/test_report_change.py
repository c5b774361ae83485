"""The report's monitoring section (scanflow.report_change) from the epoch and change stages' JSON."""

import numpy as np

from scanflow.report_change import change_section

EPOCH = {
    "coarse": {"source": "fbr", "pair": ["scan006", "scan000"], "inliers": 1467},
    "points": 1263938, "stable_fraction": 0.997, "overlap_fraction": 0.971,
    "residual_m": {"weighted_sigma": 0.00192, "rms_stable": 0.00224},
    "covariance": np.diag([1e-10, 1e-10, 1e-10, 3e-8, 3e-8, 3e-8]).tolist(),
    "covariance_source": "jackknife over the later scans",
    "without_robust_weights": {"difference": {"trans_m": 0.000154, "rot_deg": 0.0009}},
}  # fmt: skip
CHANGE = {
    "earlier": "demo", "core_points": 224537, "significant_fraction": 0.0291,
    "kinds": {"compared": 215208, "gone": 1597, "new": 2009, "not comparable": 5723},
    "lod_m": {"median": 0.00169, "p5": 0.00097, "p95": 0.00479},
    "registration_sigma_from_covariances_m": 0.000238, "registration_sigma_from_stable_m": 0.000146,
    "walls": [{"index": 1, "azimuth_deg": 359.7, "offset_m": -1.5, "points": 18252, "significant_fraction": 0.0065}],
}  # fmt: skip


def test_the_section_gives_the_registration_the_change_and_the_truth():
    truth = {"change": {"epoch_trans_err_m": 0.000485, "epoch_rot_err_deg": 0.0026,
                        "epoch_without_robust_weights": {"trans_err_m": 0.000495},
                        "changed_detected_fraction": 0.979, "stable_flagged_fraction": 0.0082, "patch_median_m": -0.00799}}  # fmt: skip
    page = change_section(CHANGE, EPOCH, None, None, truth)
    assert page.startswith('<section id="change">')
    for text in ("onto <b>demo</b>", "224,537", "scan006 - scan000, 1467 inliers", "99.7%", "1.92 mm / 2.24 mm",
                 "0.300 mm", "0.154 mm", "215,208 / 1,597 / 2,009 / 5,723", "1.69 mm, 0.97-4.79 mm",
                 "<td>0</td>", "97.9%", "0.82%", "-7.99 mm"):  # fmt: skip
        assert text in page, text


def test_a_campaign_with_no_earlier_one_says_so():
    page = change_section(None, None, None, None)
    assert 'class="absent"' in page and "names no earlier campaign" in page
