"""A picture of a simulated campaign: the scene from above with the scan positions, the robot's true
path and its odometry (wheels alone, wheels + IMU), one reflectance panorama and one photo.

    python -m simulator.overview config/sites/demo.yaml results/demo docs/img/simulation-demo.png

Reads the simulator's own truth (paths) beside the raw data; it is a documentation tool, not a stage.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drivers import imu, read_scan_file, wheels  # noqa: E402
from drivers.csv_log import read_log  # noqa: E402
from scanflow.config import load_site  # noqa: E402
from scanflow.odometry import integrate_wheels  # noqa: E402
from simulator import changes as epoch  # noqa: E402
from simulator.scene import build_scene  # noqa: E402
from simulator.simulate import planar  # noqa: E402

DAY_COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def odometry_in_site(raw: Path, day: str, robot: dict, start, use_imu: bool):
    """The day's odometry, placed at the true start pose (each day has its own odometry frame)."""
    w = wheels.read(raw / "logs" / day / "wheels.csv")
    kwargs = {}
    if use_imu:
        g = imu.read(raw / "logs" / day / "imu.csv")
        kwargs = {"yaw_rate": g["yaw_rate_rad_s"], "yaw_rate_t": g["t_s"]}
    x, y, th = integrate_wheels(w["t_s"], w["left_ticks"], w["right_ticks"], robot["wheel_diameter_m"], 1.0 / robot["counts_per_rev"], robot["wheel_base_m"], **kwargs)
    c, s = np.cos(start[2]), np.sin(start[2])
    return start[0] + c * x - s * y, start[1] + s * x + c * y


def overview(site_config: str, results: str, out: str, scan_id: str | None = None) -> None:
    config = load_site(site_config)
    sim = config["simulation"]
    results = Path(results)
    raw, truth = results / "raw", results / "truth"
    scene = build_scene(sim["scene"], seed=sim.get("scene_seed", sim["seed"]))
    if "changes" in sim:  # a later epoch: its scaffolds on the plan too
        scene = epoch.apply_changes(scene, sim["changes"])
    T_world_site = epoch.site_frame(sim.get("site_frame"))  # the true paths are in the site frame, the plan in the scene's

    fig = plt.figure(figsize=(13, 11), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, height_ratios=[3.2, 1.3, 1.6])
    ax = fig.add_subplot(grid[0, :])
    scene.plot_top_view(ax)
    for k, day in enumerate(sim["days"]):
        colour = DAY_COLOURS[k % len(DAY_COLOURS)]
        path = read_log(truth / "paths" / f"{day['id']}.csv", "scanflow-true-path v1", {"t_s": float, "x_m": float, "y_m": float, "yaw_rad": float})
        if T_world_site is not None:
            path["x_m"], path["y_m"], path["yaw_rad"] = planar(T_world_site, path["x_m"], path["y_m"], path["yaw_rad"])
        start = (path["x_m"][0], path["y_m"][0], path["yaw_rad"][0])
        ax.plot(path["x_m"], path["y_m"], "-", color=colour, lw=2, label=f"{day['id']}: true path")
        for use_imu, style in ((False, ":"), (True, "--")):
            ox, oy = odometry_in_site(raw, day["id"], sim["robot"], start, use_imu)
            ax.plot(ox, oy, style, color=colour, lw=1.2, label=f"{day['id']}: odometry ({'wheels + IMU' if use_imu else 'wheels'})")
        for scan in day["scans"]:
            x, y, yaw = scan["at"]
            ax.plot(x, y, "o", color=colour, ms=7, mec="k")
            ax.annotate(scan["id"], (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8)
        ax.plot(*start[:2], "s", color=colour, ms=8, mec="k")
    for zone in sim["robot"]["slippery"]:
        (x0, x1), (y0, y1) = zone["x"], zone["y"]
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color="tab:cyan", alpha=0.25, label="slippery floor"))
    ax.set_title(f"{config['site']['name']}: scan positions (circles), day starts (squares), true paths and odometry")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")

    scan_id = scan_id or sim["days"][0]["scans"][min(1, len(sim["days"][0]["scans"]) - 1)]["id"]
    scan = read_scan_file(raw / "scans" / f"{scan_id}.e57", "e57")
    rows, cols = scan.grid_shape()
    pano = np.full((rows, cols), np.nan, dtype=np.float32)
    pano[scan.row, scan.column] = scan.reflectance
    axp = fig.add_subplot(grid[1, :])
    cmap = plt.get_cmap("gray").copy()
    cmap.set_bad("black")
    axp.imshow(pano, cmap=cmap, vmin=0, vmax=1, interpolation="nearest")
    axp.set_title(f"{scan_id}: reflectance panorama (equirectangular, azimuth 0-360 deg, elevation +60 to -40 deg; black = no return)")
    axp.axis("off")
    for j, k in enumerate((0, 2)):
        photo = plt.imread(raw / "photos" / scan_id / f"{scan_id}_p{k}.jpg")
        axi = fig.add_subplot(grid[2, j])
        axi.imshow(photo)
        axi.set_title(f"{scan_id}_p{k}.jpg (head angle {360 * k // sim['camera']['photos_per_scan']} deg)")
        axi.axis("off")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)


if __name__ == "__main__":
    overview(*sys.argv[1:])
