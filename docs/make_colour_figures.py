"""Figures of the colour stage: docs/img/colour-pjlab.png and docs/img/colour-demo-occlusion.png.

Run from anywhere: ``.venv/bin/python docs/make_colour_figures.py``. Reads results/pjlab-pair and
results/demo (import, raw photos, truth); the demo scan is coloured twice (with and without the
occlusion test) into /tmp/scanflow-colour-figures, nothing under results/ is written.
"""

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import cv2
import numpy as np
from matplotlib import pyplot as plt

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "stages")]
from colour import colour_scan, load_camera, load_extrinsic, load_photo_list  # noqa: E402

from scanflow.camera import T_scan_camera_at  # noqa: E402
from scanflow.scanfile import read_scan  # noqa: E402

RES, IMG, TMP = ROOT / "results", ROOT / "docs" / "img", Path("/tmp/scanflow-colour-figures")
BG = (18, 18, 24)


def splat(xyz_cam, rgb, K, size, shape, bg=BG):
    """Z-buffered square splats (``size`` px, one value or per point) of camera-frame points, the
    nearest winning each pixel; returns the image and which points are in the view."""
    h, w = shape
    z = xyz_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * xyz_cam[:, 0] / z + K[0, 2]
        v = K[1, 1] * xyz_cam[:, 1] / z + K[1, 2]
    inview = (z > 0) & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
    i = np.flatnonzero(inview)
    i = i[np.argsort(z[i])]  # near first: np.unique below keeps the first point of each pixel
    ui, vi = np.rint(u[i]).astype(int), np.rint(v[i]).astype(int)
    sizes = np.broadcast_to(np.asarray(size, dtype=int), z.shape)[i]
    pix, rank = [], []
    for s in np.unique(sizes):
        g = np.flatnonzero(sizes == s)
        du, dv = [a.ravel() for a in np.meshgrid(np.arange(s) - s // 2, np.arange(s) - s // 2)]
        pu, pv = (ui[g, None] + du).ravel(), (vi[g, None] + dv).ravel()
        ok = (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
        pix.append((pv * w + pu)[ok])
        rank.append(np.repeat(g, len(du))[ok])
    pix, rank = np.concatenate(pix), np.concatenate(rank)
    order = np.argsort(rank, kind="stable")
    pix, rank = pix[order], rank[order]
    first = np.unique(pix, return_index=True)[1]
    image = np.empty((h * w, 3), np.uint8)
    image[:] = bg
    image[pix[first]] = rgb[i[rank[first]]]
    return image.reshape(h, w, 3), inview


def look_at(eye, target, up=(0, 0, 1)):
    """T_camera_world of a camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    eye = np.asarray(eye, float)
    zc = np.asarray(target, float) - eye
    zc /= np.linalg.norm(zc)
    xc = np.cross(zc, up)
    xc /= np.linalg.norm(xc)
    R = np.stack([xc, np.cross(zc, xc), zc])  # rows: camera axes in the world
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ eye
    return T


def to_cam(T, xyz):
    return xyz @ T[:3, :3].T + T[:3, 3]


def figure_pjlab():
    d = RES / "pjlab-pair"
    scan = read_scan(d / "colour/sweep0.ply")
    coloured = np.load(d / "colour/sweep0.npz")["photo"] >= 0
    cam = load_camera(d / "undistort/sweep0.json")
    photo_file = Path(load_photo_list(d / "undistort/sweep0.json", d / "undistort/sweep0")[0][0])
    f = 0.5  # render at half the photo's size, so that 3 px splats read at print size
    cx, cy = f * (cam["cx"] + 0.5) - 0.5, f * (cam["cy"] + 0.5) - 0.5  # OpenCV pixel centres, scaled
    K = np.array([[f * cam["fx"], 0, cx], [0, f * cam["fy"], cy], [0, 0, 1]])
    shape = (round(f * cam["height"]), round(f * cam["width"]))
    T_cam_scan = np.linalg.inv(T_scan_camera_at(np.array(load_extrinsic(d / "camera/extrinsics/day1.json")), 0.0))
    pc = to_cam(T_cam_scan, scan.xyz)
    render = splat(pc[coloured], scan.rgb[coloured], K, 3, shape)[0]
    inview = splat(pc, scan.rgb, K, 1, shape)[1]
    photo = cv2.cvtColor(cv2.imread(str(photo_file)), cv2.COLOR_BGR2RGB)
    fig, ax = plt.subplots(1, 2, figsize=(16, 5.6), constrained_layout=True)
    ax[0].imshow(render)
    ax[0].set_title("coloured lidar points seen from the camera (pinhole of the undistorted photo)")
    ax[1].imshow(photo)
    ax[1].set_title(f"the undistorted photo ({photo_file.name})")
    for a in ax:
        a.set_axis_off()
    share = coloured.sum() / inview.sum()
    fig.suptitle(
        f"pjlab-pair sweep0: {coloured.sum():,} points coloured, "
        f"{share:.1%} of the {inview.sum():,} points in the photo's view (the rest hidden by the test)",
        fontsize=13,
    )
    fig.savefig(IMG / "colour-pjlab.png", dpi=110)
    plt.close(fig)
    return coloured.sum(), share


# Figure 2's scan and views (site frame, truth/poses.json): scan002 stands 2 m from the tripod, whose
# shadow on the south wall is the clearest smear (scan001 only smears door lintels onto the next rooms' ceilings).
SCAN = "scan002"
VIEWS = [  # (eye, target, horizontal field of view in degrees, what it shows)
    ((4.0, 5.8, 4.6), (6.4, 0.6, 0.5), 72, "the atrium from above (vault cut away): columns, chandelier, tripod"),
    ((5.6, 2.4, 1.5), (7.1, 0.0, 0.9), 45, "close-up: the tripod (left), its shadow on the wall (right)"),
]
NO_COLOUR = (120, 120, 130)  # points no photo sees


def figure_demo():
    d = RES / "demo"
    listing = d / f"import/photos/{SCAN}.json"
    photos, angles = load_photo_list(listing, d / f"raw/photos/{SCAN}")
    day = json.loads(listing.read_text())["day"]
    truth = d / "truth/cameras.json"
    cam, T0 = load_camera(truth, day), load_extrinsic(truth, day)
    TMP.mkdir(exist_ok=True)
    runs = {}
    for tag, use_test in (("with", True), ("without", False)):
        out = TMP / f"{SCAN}-{tag}-test"
        colour_scan(str(d / f"import/{SCAN}.ply"), photos, angles, cam, T0, f"{out}.ply", f"{out}.npz", f"{out}.json",
                    use_test=use_test)  # fmt: skip
        photo, scan = np.load(f"{out}.npz")["photo"].astype(int), read_scan(f"{out}.ply")
        runs[tag] = np.where((photo >= 0)[:, None], scan.rgb, NO_COLOUR).astype(np.uint8), photo
    spacing = json.loads(Path(f"{TMP / SCAN}-with-test.json").read_text())["spacing_rad"]
    xyz = scan.xyz
    T_site = np.array(json.loads((d / "truth/poses.json").read_text())[SCAN])
    site = to_cam(T_site, xyz)
    visible = np.unpackbits(np.load(d / f"truth/colour/{SCAN}.npz")["visible"], axis=1)[:, : len(photos)].astype(bool)
    wrong = {tag: (p >= 0) & ~visible[np.arange(len(p)), np.maximum(p, 0)] for tag, (_, p) in runs.items()}
    counts = {tag: (int(wrong[tag].sum()), int((runs[tag][1] >= 0).sum())) for tag in runs}
    keep = ~((site[:, 2] > 3.4) & (site[:, 0] < 8.05))  # the atrium's vault, so that one sees in from above
    rgb_bad = (0.4 * runs["without"][0]).astype(np.uint8)
    rgb_bad[wrong["without"]] = (255, 0, 255)

    h, w = 720, 1080
    fig, axes = plt.subplots(len(VIEWS), 3, figsize=(20, 4.6 * len(VIEWS)), constrained_layout=True)
    for row, (eye, target, fov, label) in zip(axes, VIEWS):
        f = w / 2 / np.tan(np.radians(fov / 2))
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
        pc = to_cam(look_at(eye, target), site)
        near = keep & (pc[:, 2] > 0.8)  # near clipping plane
        # splats as wide as the scanner's point spacing at that range, seen from this distance
        size = np.clip(np.ceil(1.3 * f * spacing * np.linalg.norm(xyz, axis=1) / np.maximum(pc[:, 2], 1e-3)), 1, 14)
        size = size.astype(int)
        images = [splat(pc[near], runs[t][0][near], K, size[near], (h, w))[0] for t in ("with", "without")]
        images.append(splat(pc[near], rgb_bad[near], K, np.where(wrong["without"], size + 3, size)[near], (h, w))[0])
        for a, img in zip(row, images):
            a.imshow(img)
            a.set_xticks([])
            a.set_yticks([])
        row[0].text(8, 12, label, color="w", fontsize=10, va="top", bbox=dict(fc="k", alpha=0.6, lw=0))
    for a, tag in zip(axes[0], ("with", "without")):
        n_bad, n_col = counts[tag]
        a.set_title(f"{tag} the occlusion test: {n_bad / n_col:.3%} wrong\n({n_bad:,} of {n_col:,} coloured points "
                    "from a photo that cannot see them)", fontsize=11)  # fmt: skip
    n_bad, n_col = counts["without"]
    axes[0, 2].set_title(f"without the test, magenta: the {n_bad:,} wrong points ({n_bad / n_col:.3%})\n"
                         "(truth: the chosen photo does not see the point)", fontsize=11)  # fmt: skip
    fig.suptitle(f"demo {SCAN} coloured from its {len(photos)} photos (truth camera), with and without the "
                 f"occlusion test; grey: no colour", fontsize=13)  # fmt: skip
    fig.savefig(IMG / "colour-demo-occlusion.png", dpi=90)
    plt.close(fig)
    return counts


if __name__ == "__main__":
    IMG.mkdir(exist_ok=True)
    print("pjlab: coloured %d, share of in-view %.4f" % figure_pjlab())
    print("demo: wrong / coloured", figure_demo())
