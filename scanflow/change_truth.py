"""The simulated later campaign's true changes at any point (for `evaluate` only).

``truth/changes.json`` (written by simulator/changes.py) describes each change analytically in the
earlier campaign's true site frame; here it is evaluated at the change stage's core points. Truth kinds:
0 unchanged, 1 plaster loss, 2 bulge, 3 drum gone, 4 scaffold (new).
"""

from __future__ import annotations

import numpy as np

UNCHANGED, PLASTER_LOSS, BULGE, DRUM_GONE, SCAFFOLD = 0, 1, 2, 3, 4
TRUTH_KINDS = {UNCHANGED: "unchanged", PLASTER_LOSS: "plaster_loss", BULGE: "bulge", DRUM_GONE: "drum_gone",
               SCAFFOLD: "scaffold"}  # fmt: skip


def _wall_uv(entry: dict, p: np.ndarray):
    f = entry["earlier"]
    c = np.asarray(f["centre"], float)
    d = p - c
    return d @ np.asarray(f["u_axis"], float), d @ np.asarray(f["v_axis"], float), d @ np.asarray(f["normal"], float)


def _segment_distance(p: np.ndarray, a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def true_change(doc: dict, p: np.ndarray, on_surface_m: float = 0.03, margin_m: float = 0.1):
    """At points ``p`` (N, 3) of the earlier true site frame: the true change along the earlier surface's
    normal (m; NaN where a surface is gone or new), the truth kind, and whether the point lies within
    ``margin_m`` of a change (neither changed nor clearly unchanged: M3C2's cylinders there mix both)."""
    p = np.asarray(p, float)
    change = np.zeros(len(p))
    kind = np.zeros(len(p), np.uint8)
    near = np.zeros(len(p), bool)
    for entry in doc["changes"]:
        t = entry["type"]
        if t in ("plaster_loss", "bulge"):
            w, h = entry["size_m"]
            u, v, n = _wall_uv(entry, p)
            on_wall = np.abs(n) < on_surface_m
            inside = on_wall & (np.abs(u) < w / 2) & (np.abs(v) < h / 2)
            near |= on_wall & (np.abs(u) < w / 2 + margin_m) & (np.abs(v) < h / 2 + margin_m) & ~inside
            if t == "plaster_loss":
                change[inside] = -entry["depth_m"]
                kind[inside] = PLASTER_LOSS
            else:
                change[inside] = entry["amplitude_m"] * np.cos(np.pi * u[inside] / w) ** 2 * np.cos(np.pi * v[inside] / h) ** 2
                kind[inside] = BULGE
        elif t == "drum_gone":
            a, b = (np.asarray(entry["earlier"][k], float) for k in ("axis_from", "axis_to"))
            axis = (b - a) / np.linalg.norm(b - a)
            s = (p - a) @ axis
            radial = np.linalg.norm((p - a) - s[:, None] * axis, axis=1)
            r = entry["radius_m"]
            length = np.linalg.norm(b - a)
            gone = (radial < r + on_surface_m) & (s > 0) & (s < length)
            near |= (radial < r + margin_m) & (s > -margin_m) & (s < length + margin_m) & ~gone
            change[gone] = np.nan
            kind[gone] = DRUM_GONE
        elif t == "scaffold":
            f = entry["earlier"]
            d = np.full(len(p), np.inf)
            for a, b in f["tubes"]:
                d = np.minimum(d, _segment_distance(p, a, b) - entry["tube_radius_m"])
            for plank in f["planks"]:
                axes = np.asarray(plank["axes"], float)
                local = np.abs((p - np.asarray(plank["centre"], float)) @ axes.T) - np.asarray(plank["half_size_m"], float)
                d = np.minimum(d, np.linalg.norm(np.maximum(local, 0.0), axis=1))
            new = d < on_surface_m
            near |= (d < margin_m) & ~new
            change[new] = np.nan
            kind[new] = SCAFFOLD
    near &= kind == UNCHANGED
    return change, kind, near


def patch_interior(doc: dict, p: np.ndarray, inset_m: float) -> np.ndarray:
    """Points on a plaster loss's bottom at least ``inset_m`` from its rim."""
    out = np.zeros(len(p), bool)
    for entry in doc["changes"]:
        if entry["type"] == "plaster_loss":
            w, h = entry["size_m"]
            u, v, n = _wall_uv(entry, np.asarray(p, float))
            out |= (np.abs(n) < 0.03) & (np.abs(u) < w / 2 - inset_m) & (np.abs(v) < h / 2 - inset_m)
    return out


# -- the evaluation ------------------------------------------------------------------------------------------

CHANGED_AT_LEAST_M = 0.01  # the acceptance's "surfaces that changed by 1 cm or more"
PATCH_INSET_M = 0.05  # the patch's bottom, clear of its rim (M3C2's 5 cm cylinders there see the rim)


def frame_alignment(estimated: dict, truth: dict) -> np.ndarray:
    """The transform from a campaign's estimated site frame to its true one, over all its scans: the chordal
    mean of truth_i inv(estimate_i) (rotations) and their mean translation. The reference scan's own pose
    error is then not charged to the epoch registration (it belongs to the campaign's registration)."""
    from scanflow import se3

    common = [s for s in estimated if s in truth]
    D = [truth[s] @ se3.inverse(estimated[s]) for s in common]
    return se3.make(se3.mean_rotation_chordal([d[:3, :3] for d in D]), np.mean([d[:3, 3] for d in D], axis=0))


def evaluate_change(core: dict, epoch_report: dict, truth_epoch: dict, truth_changes: dict,
                    earlier_poses: dict, earlier_truth: dict, later_poses: dict, later_truth: dict) -> dict:  # fmt: skip
    """The `evaluation.change` section (CONTRACT.md): the epoch registration against the truth, and the
    change stage's core points (``core``: xyz, distance_m, significant, kind of change.laz, in the earlier
    campaign's estimated site frame) against the true changes."""
    from scanflow import se3
    from scanflow.change import COMPARED, GONE, NEW, NOT_COMPARABLE

    A_e = frame_alignment(earlier_poses, earlier_truth)
    A_l = frame_alignment(later_poses, later_truth)
    T_true = se3.from_rows(truth_epoch["T_earlier_site"], where="T_earlier_site")
    T_expected = se3.inverse(A_e) @ T_true @ A_l  # the true epoch transform between the estimated frames

    def err(rows):
        t, r = se3.pose_error(se3.from_rows(rows, where="T_earlier_site"), T_expected)
        return float(t), float(np.degrees(r))

    t, r = err(epoch_report["T_earlier_site"])
    t_plain, r_plain = err(epoch_report["without_robust_weights"]["T_earlier_site"])
    # By the reference scans alone (each campaign's site frame as its first scan's pose puts it).
    e0, l0 = next(iter(earlier_poses)), next(iter(later_poses))
    T_ref = earlier_poses[e0] @ se3.inverse(earlier_truth[e0]) @ T_true @ later_truth[l0] @ se3.inverse(later_poses[l0])
    t_ref, r_ref = se3.pose_error(se3.from_rows(epoch_report["T_earlier_site"], where="T_earlier_site"), T_ref)

    p = se3.transform_points(A_e, core["xyz"])
    true, kind, near = true_change(truth_changes, p)
    sig = core["significant"].astype(bool)
    d = core["distance_m"]
    est = core["kind"]
    with np.errstate(invalid="ignore"):
        bulge_big = (kind == BULGE) & (true >= CHANGED_AT_LEAST_M)
        right = {
            "bulge": sig & (est == COMPARED) & (d > 0),
            "drum_gone": sig & ((est == GONE) | ((est == COMPARED) & (d < 0))),
            "scaffold": sig & ((est == NEW) | ((est == COMPARED) & (d > 0))),
        }
    changed = {"bulge": bulge_big, "drum_gone": kind == DRUM_GONE, "scaffold": kind == SCAFFOLD}
    per_change = {name: {"core_points": int(np.count_nonzero(m)),
                         "detected_fraction": float(np.mean(right[name][m])) if m.any() else None} for name, m in changed.items()}  # fmt: skip
    n_changed = sum(int(np.count_nonzero(m)) for m in changed.values())
    n_detected = sum(int(np.count_nonzero(right[name] & m)) for name, m in changed.items())
    # Unchanged: true change 0, clear of every change, and judged (compared, or found gone or new).
    stable = (kind == UNCHANGED) & ~near & (est != NOT_COMPARABLE)
    patch = patch_interior(truth_changes, p, PATCH_INSET_M) & (est == COMPARED) & np.isfinite(d)
    return {
        "epoch_trans_err_m": t,
        "epoch_rot_err_deg": r,
        "epoch_without_robust_weights": {"trans_err_m": t_plain, "rot_err_deg": r_plain},
        "epoch_by_reference_scans": {"trans_err_m": float(t_ref), "rot_err_deg": float(np.degrees(r_ref))},
        "changed_detected_fraction": n_detected / n_changed if n_changed else None,
        "changed_core_points": n_changed,
        "per_change": per_change,
        "stable_flagged_fraction": float(np.mean(sig[stable])) if stable.any() else None,
        "stable_core_points": int(np.count_nonzero(stable)),
        "stable_flagged_by_kind": {"compared": int(np.count_nonzero(sig & stable & (est == COMPARED))),
                                   "gone": int(np.count_nonzero(stable & (est == GONE))),
                                   "new": int(np.count_nonzero(stable & (est == NEW)))},  # fmt: skip
        "patch_median_m": float(np.median(d[patch])) if patch.any() else None,
        "patch_core_points": int(np.count_nonzero(patch)),
        "patch_flagged_fraction": float(np.mean(sig[patch] & (d[patch] < 0))) if patch.any() else None,
    }
