"""Top-view plots of a registered model with the scan positions each pose source found."""

from __future__ import annotations

import numpy as np

STYLES = {  # source -> (colour, marker)
    "truth": ("black", "o"),
    "odometry": ("tab:red", "s"),
    "odometry_wheels": ("tab:pink", "x"),
    "tracking": ("tab:orange", "D"),
    "fbr": ("tab:green", "^"),
    "icp": ("tab:purple", "v"),
    "global": ("tab:blue", "+"),
    "prior": ("tab:grey", "."),
}


def plot_topview(path: str, model_xy: np.ndarray, trajectories: dict[str, list[np.ndarray]], labels: list[str],
                 title: str, errors: dict[str, dict[str, float]] | None = None) -> None:  # fmt: skip
    """``model_xy``: (N, 2) points (reduced) of the model; ``trajectories``: source -> per scan (x, y) or
    None (not placed), in campaign order; ``labels``: scan ids (written beside the truth's positions);
    ``errors``: source -> scan -> translation error (m), drawn beside the map on a log scale (the
    millimetres and centimetres that separate the sources do not show on a floor plan)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if errors:
        fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(16, 7), dpi=120, gridspec_kw={"width_ratios": [1.6, 1]})
    else:
        fig, ax = plt.subplots(figsize=(10, 8), dpi=120)
    if len(model_xy):
        ax.scatter(model_xy[:, 0], model_xy[:, 1], s=0.05, c="0.6", lw=0, rasterized=True)
    for name, positions in trajectories.items():
        colour, marker = STYLES.get(name, ("tab:brown", "*"))
        xy = np.array([p if p is not None else (np.nan, np.nan) for p in positions], dtype=float)
        ax.plot(xy[:, 0], xy[:, 1], "-", color=colour, lw=0.8, alpha=0.7)
        ax.plot(xy[:, 0], xy[:, 1], marker, color=colour, ms=5, mfc="none" if marker not in "+x." else colour, label=name)
        if name == "truth":
            for label, (x, y) in zip(labels, xy):
                ax.annotate(label, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m), frame of the reference scan")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    if errors:
        x = np.arange(len(labels))
        for name, per_scan in errors.items():
            colour, marker = STYLES.get(name, ("tab:brown", "*"))
            y = np.array([per_scan.get(s, np.nan) for s in labels], dtype=float) * 1000
            ax_err.semilogy(x, np.maximum(y, 1e-3), marker, color=colour, label=name, mfc="none" if marker not in "+x." else colour)
        ax_err.set_xticks(x, labels, rotation=90, fontsize=6 if len(labels) > 20 else 8)
        ax_err.set_ylabel("translation error (mm) relative to the first scan")
        ax_err.set_title("error per scan and pose source")
        ax_err.grid(True, which="both", alpha=0.3)
        ax_err.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
