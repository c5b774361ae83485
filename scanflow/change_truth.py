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
