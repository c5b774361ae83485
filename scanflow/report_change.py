"""The report's monitoring section: what changed since the earlier campaign (stages epoch and change)."""

from __future__ import annotations

import numpy as np

from scanflow.report import _absent, _facts, _section, esc, fmt, image, pct, table

TITLE = "Change since the earlier campaign"


def _mm(value_m, digits: int = 2) -> str:
    return fmt(value_m, digits, 1000.0)


def _sd(covariance) -> tuple[float, float] | None:
    """Position and rotation 1-sigma (m, deg) of a 6x6 covariance (rotation first)."""
    if covariance is None:
        return None
    C = np.asarray(covariance, float)
    return float(np.sqrt(np.trace(C[3:, 3:]))), float(np.degrees(np.sqrt(np.trace(C[:3, :3]))))


def change_section(change: dict | None, epoch: dict | None, map_png: bytes | None, stable_png: bytes | None,
                   evaluation: dict | None = None) -> str:  # fmt: skip
    if not change or not epoch:
        return _absent("change", TITLE, "This campaign names no earlier campaign of the site (`earlier` in the "
                       "site file): there is nothing to compare it with.")  # fmt: skip
    earlier = change.get("earlier", "")
    coarse = epoch.get("coarse") or {}
    plain = (epoch.get("without_robust_weights") or {}).get("difference") or {}
    sd = _sd(epoch.get("covariance"))
    residual = epoch.get("residual_m") or {}
    kinds = change.get("kinds") or {}
    lod = change.get("lod_m") or {}
    parts = [
        f"<p>This campaign registered onto <b>{esc(earlier)}</b> and compared with it by M3C2 (py4dgeo) at "
        f"{fmt(change.get('core_points'))} core points of the earlier model, all in {esc(earlier)}'s site frame. "
        "docs/change.md explains how to read the map.</p>",
        "<h3>Epoch registration</h3>",
        _facts([
            ("coarse", f"{coarse.get('source', '-')}" + (f": pair {esc(' - '.join(coarse['pair']))}, "
                                                            f"{coarse.get('inliers')} inliers" if coarse.get("pair") else "")),
            ("points of the later model", fmt(epoch.get("points"))),
            ("stable (kept by Tukey's biweight)", pct(epoch.get("stable_fraction"))),
            ("within reach of the earlier model", pct(epoch.get("overlap_fraction"))),
            ("residual sigma / RMS of the stable", f"{_mm(residual.get('weighted_sigma'))} mm / {_mm(residual.get('rms_stable'))} mm"),
            ("transform 1-sigma (" + esc(epoch.get("covariance_source", "")) + ")",
             f"{_mm(sd[0], 3)} mm, {fmt(sd[1], 4)} deg" if sd else "-"),
            ("without robust weights", f"{_mm(plain.get('trans_m'), 3)} mm, {fmt(plain.get('rot_deg'), 4)} deg away"),
        ]),  # fmt: skip
    ]
    if stable_png:
        parts.append(image(stable_png, "The later model from above: which parts the epoch registration kept as stable"))
    parts += [
        "<h3>Change detection</h3>",
        _facts([
            ("core points", fmt(change.get("core_points"))),
            ("significant", pct(change.get("significant_fraction"))),
            ("compared / gone / new / not comparable", " / ".join(fmt(kinds.get(k)) for k in
                                                                  ("compared", "gone", "new", "not comparable"))),
            ("level of detection (95 %): median, 5-95 %", f"{_mm(lod.get('median'))} mm, {_mm(lod.get('p5'))}-{_mm(lod.get('p95'))} mm"),
            ("registration sigma along the normals", f"{_mm(change.get('registration_sigma_from_covariances_m'), 3)} mm "
             f"from the covariances, {_mm(change.get('registration_sigma_from_stable_m'), 3)} mm from the stable surfaces"),
        ]),  # fmt: skip
        "<p>The smallest change this comparison can tell from noise and registration error is its level of "
        f"detection: {_mm(lod.get('median'))} mm at the median core point.</p>",
    ]
    if map_png:
        parts.append(image(map_png, "Change map: top view and each wall unrolled", "wide"))
    walls = change.get("walls") or []
    if walls:
        rows = [[w["index"], f"{round(w['azimuth_deg']) % 360}", fmt(w["offset_m"], 2), fmt(w["points"]), pct(w["significant_fraction"])]
                for w in walls]  # fmt: skip
        parts.append(table(["wall", "faces (azimuth, deg)", "plane offset (m)", "core points", "significant"], rows, "numbers"))
    truth = (evaluation or {}).get("change")
    if truth:
        parts += [
            "<h3>Against the simulated truth</h3>",
            _facts([
                ("epoch registration", f"{_mm(truth['epoch_trans_err_m'], 3)} mm, {fmt(truth['epoch_rot_err_deg'], 4)} deg "
                 f"(without robust weights {_mm(truth['epoch_without_robust_weights']['trans_err_m'], 3)} mm)"),
                ("surfaces changed by 1 cm or more, flagged with the right sign", pct(truth["changed_detected_fraction"])),
                ("unchanged surfaces flagged", pct(truth["stable_flagged_fraction"])),
                ("the plaster loss's median distance", f"{_mm(truth['patch_median_m'])} mm"),
            ]),  # fmt: skip
        ]
    return _section("change", TITLE, "\n".join(parts))
