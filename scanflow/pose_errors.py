"""Pose errors against a ground truth, as CONTRACT.md defines them: relative to the campaign's first scan,
E_i = inv(T_0) T_i for the estimate and for the truth, compared by translation distance and rotation
angle. The reference scan itself (error 0 by construction) is left out of the statistics.
"""

from __future__ import annotations

import numpy as np

from scanflow import se3


def stats(values) -> dict:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return {"median": None, "p90": None, "max": None}
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def per_scan_errors(estimate: dict[str, np.ndarray], truth: dict[str, np.ndarray], reference: str) -> dict[str, tuple[float, float]]:
    """scan -> (translation error m, rotation error deg) for the scans both hold, reference excluded."""
    if reference not in estimate:
        raise KeyError(f"the estimate does not hold the reference scan {reference}")
    E0, G0 = se3.inverse(estimate[reference]), se3.inverse(truth[reference])
    out = {}
    for s, T in estimate.items():
        if s == reference or s not in truth:
            continue
        t, r = se3.pose_error(E0 @ T, G0 @ truth[s])
        out[s] = (float(t), float(np.degrees(r)))
    return out


def source_errors(estimate: dict[str, np.ndarray], truth: dict[str, np.ndarray], reference: str) -> dict:
    """The metrics.json entry of one pose source: median, p90 and max of both errors, and per scan."""
    errors = per_scan_errors(estimate, truth, reference)
    return {
        "trans_err_m": stats(e[0] for e in errors.values()),
        "rot_err_deg": stats(e[1] for e in errors.values()),
        "scans_placed": len(errors) + 1,
        "scans_total": len(truth),
        "per_scan": {s: {"trans_err_m": e[0], "rot_err_deg": e[1]} for s, e in errors.items()},
    }


def pair_errors(records: list[dict], truth: dict[str, np.ndarray]) -> dict:
    """Relative-pose error of every registered pair (T_a_b against inv(G_a) G_b)."""
    out = []
    for r in records:
        if r.get("status") != "registered" or r.get("T_a_b") is None:
            continue
        a, b = r["pair"]
        t, rot = se3.pose_error(np.asarray(r["T_a_b"], float), se3.inverse(truth[a]) @ truth[b])
        out.append({"pair": [a, b], "kind": r.get("kind"), "trans_err_m": float(t), "rot_err_deg": float(np.degrees(rot))})
    return {
        "registered": len(out),
        "trans_err_m": stats(p["trans_err_m"] for p in out),
        "rot_err_deg": stats(p["rot_err_deg"] for p in out),
        "per_pair": out,
    }
