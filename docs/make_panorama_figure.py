"""Make docs/img/panoramas.png: the reflectance panoramas of one demo scan in every projection.

    .venv/bin/python docs/make_panorama_figure.py [results/demo/import/scan000.ply] [docs/img/panoramas.png]
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scanflow import projections as proj  # noqa: E402
from scanflow.scanfile import read_scan  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main(scan_path: Path, out: Path, step_deg: float = 0.5) -> None:
    s = read_scan(scan_path)
    angles = proj.spherical(s.xyz)
    dom = proj.scan_domain(angles, s.row, s.column, step=math.radians(step_deg))
    panos = []
    for name in proj.PROJECTIONS:
        p = proj.make_projection(
            name, dom["elevation_range"], pixels_per_radian=1 / dom["step"], tiles=3,
            z_range=dom["z_range"], r_ref=dom["r_ref"],
        )  # fmt: skip
        panos.append(proj.build_panorama(p, s.xyz, s.reflectance, angles=angles))
    fig, axes = plt.subplots(4, 3, figsize=(13, 11))
    for ax, pano in zip(axes.ravel(), panos):
        p = pano.projection
        img = np.where(pano.filled, pano.reflectance, np.nan)
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.set_facecolor("#d8c8a8")  # empty pixels
        for k in range(1, p.tiles):
            ax.axvline(k * p.tile_width - 0.5, color="tab:red", lw=0.6)
        ax.set_title(f"{p.name}  {p.width} x {p.height}" + (f" ({p.tiles} tiles)" if p.tiles > 1 else ""), fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes.ravel()[len(panos):]:
        ax.axis("off")
    title = f"{scan_path.stem}: reflectance panoramas at {step_deg} deg per pixel (tan: empty pixels)"
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    scan = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "results/demo/import/scan000.ply"
    main(scan, Path(sys.argv[2]) if len(sys.argv) > 2 else REPO / "docs/img/panoramas.png")
