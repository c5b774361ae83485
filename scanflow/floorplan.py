"""Floor plan: an orthographic top view of the registered model with the scan positions and the
registration graph drawn on it (docs/export.md).

The top view is a z-buffer seen from above: each cell shows the highest point below the height cut
(the cut takes the roof off, so walls, columns and floor mosaics show), coloured from the photos where
a photo coloured it and grey from its reflectance elsewhere. Built scan by scan in fixed memory.
"""

from __future__ import annotations

import numpy as np

MAX_PIXELS = 2000  # on the longer side
MIN_CELL_M = 0.02  # finer shows the gaps between a far scan line and the next

EDGE_STYLES = {  # category -> (colour, line style, width, legend)
    "registered": ("tab:green", "-", 1.6, "registered"),
    "helped": ("tab:orange", "-", 2.0, "registered with help (fallback start or per-pair override)"),
    "failed": ("tab:red", "--", 2.0, "failed"),
    "loop": ("tab:blue", ":", 1.1, "loop closure (global optimisation)"),
}


class TopView:
    """Accumulates points (site frame) into a top-view raster, keeping the highest per cell."""

    def __init__(self, lo_xy, hi_xy, z_cut: float | None):
        lo, hi = np.asarray(lo_xy, float), np.asarray(hi_xy, float)
        span = np.maximum(hi - lo, 1e-6)
        self.cell = max(MIN_CELL_M, float(span.max()) / MAX_PIXELS)
        self.lo = lo
        self.shape = (int(np.ceil(span[1] / self.cell)) + 1, int(np.ceil(span[0] / self.cell)) + 1)  # rows = y
        self.z = np.full(self.shape, -np.inf)
        self.rgb = np.full(self.shape + (3,), 255, dtype=np.uint8)
        self.z_cut = z_cut

    def add(self, xyz: np.ndarray, rgb: np.ndarray) -> None:
        keep = np.isfinite(xyz).all(axis=1)
        if self.z_cut is not None:
            keep &= xyz[:, 2] <= self.z_cut
        xyz, rgb = xyz[keep], rgb[keep]
        col = np.floor((xyz[:, 0] - self.lo[0]) / self.cell).astype(np.int64)
        row = np.floor((xyz[:, 1] - self.lo[1]) / self.cell).astype(np.int64)
        inside = (col >= 0) & (col < self.shape[1]) & (row >= 0) & (row < self.shape[0])
        col, row, z, rgb = col[inside], row[inside], xyz[inside, 2], rgb[inside]
        cell = row * self.shape[1] + col
        # Each cell's highest point (of equal heights the last), by two scatter-maximums instead of a
        # lexsort of every point: the same cells and colours, 10 M points in about a second, not four.
        top = np.full(self.z.size, -np.inf)
        np.maximum.at(top, cell, z)
        tops = np.flatnonzero(z == top[cell])
        pick = np.full(self.z.size, -1, dtype=np.int64)
        np.maximum.at(pick, cell[tops], tops)
        chosen = pick[pick >= 0]
        cell, z, rgb = cell[chosen], z[chosen], rgb[chosen]
        flat_z, flat_rgb = self.z.reshape(-1), self.rgb.reshape(-1, 3)
        higher = z > flat_z[cell]
        flat_z[cell[higher]] = z[higher]
        flat_rgb[cell[higher]] = rgb[higher]

    @property
    def extent(self):
        """(left, right, bottom, top) in metres, for matplotlib's imshow with origin="lower"."""
        h, w = self.shape
        return (self.lo[0], self.lo[0] + w * self.cell, self.lo[1], self.lo[1] + h * self.cell)

    def covered(self) -> int:
        return int(np.isfinite(self.z).sum())


def point_colours(rgb, coloured, reflectance, n: int) -> np.ndarray:
    """Photo colour where a photo gave one, reflectance grey elsewhere (uncoloured is not black)."""
    grey = np.full(n, 160, np.uint8) if reflectance is None else (
        np.clip(40 + 200 * np.asarray(reflectance, float), 0, 255).astype(np.uint8))  # fmt: skip
    out = np.repeat(grey[:, None], 3, axis=1)
    if rgb is not None and coloured is not None:
        out[coloured] = np.asarray(rgb)[coloured]
    return out


def draw(png: str, svg: str, view: TopView, positions: dict[str, np.ndarray], edges: list[tuple[str, str, str]],
         title: str, subtitle: str, unplaced: dict[str, tuple[str, np.ndarray]] | None = None) -> dict:  # fmt: skip
    """Write the floor plan as PNG and SVG; returns what was drawn (counts per edge category).

    ``unplaced``: scans the pose source left out, by id -> (the source that did place them, position):
    drawn as red crosses at that (unregistered) position, so that no scan silently disappears."""
    unplaced = unplaced or {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.hashsalt"] = "scanflow-floorplan"  # stable ids: the same plan gives the same SVG
    left, right, bottom, top = view.extent
    aspect = (top - bottom) / max(right - left, 1e-9)
    width = 12.0 if len(positions) <= 20 else 20.0  # room for the labels of a large campaign
    fig, ax = plt.subplots(figsize=(width, min(max(width * aspect, 4.0), 16.0) + 1.2), dpi=150)
    ax.imshow(view.rgb, origin="lower", extent=view.extent, interpolation="nearest")
    counts = {k: 0 for k in EDGE_STYLES}
    drawn = set()
    where = {**{s: p for s, (_, p) in unplaced.items()}, **positions}
    for a, b, category in sorted(edges, key=lambda e: list(EDGE_STYLES).index(e[2]), reverse=True):
        if a not in where or b not in where:
            continue  # a failed pair whose scan no source placed: listed in the report, not drawable
        colour, style, lw, legend = EDGE_STYLES[category]
        (xa, ya), (xb, yb) = where[a][:2], where[b][:2]
        ax.plot([xa, xb], [ya, yb], style, color=colour, lw=lw, label=legend if category not in drawn else None,
                zorder=3 if category != "loop" else 2)  # fmt: skip
        drawn.add(category)
        counts[category] += 1
    xy = np.array([positions[s][:2] for s in positions]) if positions else np.zeros((0, 2))
    ax.plot(xy[:, 0], xy[:, 1], "o", ms=6, mfc="white", mec="black", mew=1.2, zorder=4, label="scan position")
    for n, (scan_id, (source, p)) in enumerate(sorted(unplaced.items())):
        ax.plot([p[0]], [p[1]], "x", ms=9, mew=2.2, color="tab:red", zorder=4,
                label="not registered (position from another source)" if n == 0 else None)
        ax.annotate(f"{scan_id} ({source}, not registered)", (p[0], p[1]), textcoords="offset points",
                    xytext=(5, -10), fontsize=7, color="tab:red", zorder=5)
    for scan_id, p in positions.items():
        ax.annotate(scan_id, (p[0], p[1]), textcoords="offset points", xytext=(5, 5), fontsize=7, zorder=5,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))  # fmt: skip
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m), site frame")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{title}\n{subtitle}", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    _scale_bar(ax, left, right, bottom, top)
    fig.tight_layout()
    fig.savefig(png, format="png", metadata={"Software": None}, bbox_inches="tight")
    fig.savefig(svg, format="svg", metadata={"Date": None, "Creator": None}, bbox_inches="tight")
    plt.close(fig)
    counts["unplaced"] = len(unplaced)
    return counts


def _scale_bar(ax, left, right, bottom, top) -> None:
    span = right - left
    length = float(10 ** np.floor(np.log10(span / 4)))
    for k in (5, 2):
        if k * length <= span / 4:
            length *= k
            break
    x0, y0 = left + 0.03 * span, bottom + 0.04 * (top - bottom)
    ax.plot([x0, x0 + length], [y0, y0], "-", color="black", lw=3, solid_capstyle="butt", zorder=6)
    ax.annotate(f"{length:g} m", (x0 + length / 2, y0), textcoords="offset points", xytext=(0, 4), ha="center",
                fontsize=8, zorder=6)  # fmt: skip


def edge_categories(graph: dict | None, icp: dict | None, initial_source: str | None,
                    overrides: list[list[str]]) -> list[tuple[str, str, str]]:  # fmt: skip
    """The registration graph's edges by category: ICP pairs registered, registered with help (a
    fallback start source, or a per-pair override in the config), failed; loop closures the global
    optimisation added."""
    helped_pairs = {tuple(sorted(p)) for p in overrides}
    out: dict[tuple[str, str], str] = {}
    for p in (icp or {}).get("pairs", []):
        key = tuple(sorted(p["pair"]))
        if p.get("status") == "registered":
            helped = (initial_source and p.get("start") not in (None, initial_source)) or key in helped_pairs
            out[key] = "helped" if helped else "registered"
        else:
            out[key] = "failed"
    for entry in (icp or {}).get("failed", []) + (graph or {}).get("failed", []):
        out[tuple(sorted(entry[:2]))] = "failed"
    for e in (graph or {}).get("edges", []):
        key = tuple(sorted(e["pair"]))
        out.setdefault(key, "loop")
    return [(a, b, c) for (a, b), c in sorted(out.items())]
