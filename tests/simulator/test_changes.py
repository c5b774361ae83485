"""A later epoch of a simulated site (simulator/changes.py): the changed surfaces against their formulas, the
per-point truth against truth/changes.json, the site frame, and the demo-later preset."""

from __future__ import annotations

import copy
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers import read_scan_file
from drivers.csv_log import read_log
from scanflow import se3
from scanflow.config import load_site
from scanflow.errors import ConfigError
from scanflow.simulated_layout import truth_files
from simulator import changes as epoch
from simulator import robot
from simulator.scene import MAT, build_scene, yaw_matrix
from simulator.simulate import mount_transform, robot_pose, simulate_campaign

REPO = Path(__file__).resolve().parents[2]
SITES = REPO / "config" / "sites"
PROBE = epoch.WALL_PROBE_M  # rays start this far in front of a wall

ROOM = {"id": "room", "x": [0, 6], "y": [0, 4], "height_m": 3.0, "floor": "mosaic", "walls": "fresco", "columns": [[4.5, 3.0]]}
PLASTER = {"type": "plaster_loss", "wall": "room", "side": "south", "centre": [1.8, 1.3], "size_m": [0.8, 0.6], "depth_m": 0.008}
BULGE = {"type": "bulge", "wall": "room", "side": "north", "centre": [2.6, 1.4], "size_m": [1.6, 1.2], "amplitude_m": 0.02}
DRUM = {"type": "drum_gone", "column": [4.5, 3.0], "from_z": 2.0}
SCAFFOLD = {"type": "scaffold", "at": [5.2, 1.2], "size_m": [1.2, 0.6, 2.0], "yaw_deg": 90}
CHANGES = [PLASTER, BULGE, DRUM, SCAFFOLD]
SPEC = {"rooms": [ROOM], "markers": [{"id": "M1", "at": [0.0, 2.0, 1.8], "normal": [1, 0, 0]}]}
FRAME = {"at": [0.35, -0.2, 0.05], "yaw_deg": 7}


@pytest.fixture(scope="module")
def scenes():
    earlier = build_scene(SPEC, seed=5)
    return earlier, epoch.apply_changes(earlier, copy.deepcopy(CHANGES))


def wall_grid(ch, us, vs, ahead=PROBE):
    """Ray origins ``ahead`` in front of a wall change at (u, v) from its centre, and the direction at the wall."""
    U, V = np.meshgrid(us, vs, indexing="ij")
    u, v = U.ravel(), V.ravel()
    points = ch["centre"] + u[:, None] * ch["u_axis"] + v[:, None] * ch["v_axis"]
    return points + ahead * ch["normal"], np.broadcast_to(-ch["normal"], points.shape), u, v


def by_type(scene, kind):
    return next(c for c in scene.changes if c["type"] == kind)


# ---------------------------------------------------------------------------------------------------
# the changed surfaces
def test_plaster_loss_is_recessed_by_its_depth(scenes):
    earlier, later = scenes
    ch = by_type(later, "plaster_loss")
    o, d, u, v = wall_grid(ch, np.linspace(-0.6, 0.6, 24), np.linspace(-0.45, 0.45, 18))  # no ray on the rim
    inside = (np.abs(u) < 0.4) & (np.abs(v) < 0.3)
    hits = later.cast(o, d)
    assert inside.sum() > 100 and (~inside).sum() > 100
    assert np.abs(hits.t[inside] - (PROBE + 0.008)).max() < 1e-6
    assert np.abs(hits.t[~inside] - PROBE).max() < 1e-6
    assert np.abs(earlier.cast(o, d).t - PROBE).max() < 1e-6  # the earlier epoch: the intact wall
    assert np.allclose(hits.normal, ch["normal"])
    assert (later.material[hits.prim[inside]] == MAT["mortar"]).all()
    assert (later.material[hits.prim[~inside]] == MAT["fresco"]).all()
    # bare mortar reflects otherwise than the fresco around it
    refl, _ = later.surface(hits.point, hits.prim)
    assert abs(float(refl[inside].mean()) - float(refl[~inside].mean())) > 0.01
    assert refl[inside].std() < refl[~inside].std()


def test_oblique_rays_meet_the_recess_or_its_rim(scenes):
    _, later = scenes
    ch = by_type(later, "plaster_loss")
    origin = np.array([4.5, 1.0, 1.1])  # 1 m from the wall, 2.3 m to the side: the rim's band is 18 mm wide
    o, _, u, v = wall_grid(ch, np.linspace(-0.45, 0.45, 121), np.linspace(-0.35, 0.35, 47), ahead=0.0)
    d = o - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = later.cast(origin[None], d)
    q = hits.point - ch["centre"]
    depth, qu, qv = -(q @ ch["normal"]), q @ ch["u_axis"], q @ ch["v_axis"]
    a, b = 0.4, 0.3
    bottom = np.abs(depth - 0.008) < 1e-9
    rim = ~bottom & (depth > -1e-9) & (depth < 0.008 + 1e-9) & ((np.abs(np.abs(qu) - a) < 1e-9) | (np.abs(np.abs(qv) - b) < 1e-9))
    plane = np.abs(depth) < 1e-9
    assert (bottom | rim | plane).all()
    assert rim.sum() > 20 and bottom.sum() > 1000
    assert (np.abs(qu[bottom]) <= a + 1e-9).all() and (np.abs(qv[bottom]) <= b + 1e-9).all()
    # the rays that cross the face inside the rectangle end in the recess (bottom or rim); outside on the face
    crosses = (np.abs(u) < a) & (np.abs(v) < b)
    assert (bottom | rim)[crosses].all() and plane[~crosses].all()
    change, kind = epoch.point_truth(later, hits.point, hits.prim)
    assert (kind[bottom | rim] == 1).all() and np.allclose(change[bottom], -0.008, atol=1e-7)


def test_bulge_follows_its_formula(scenes):
    earlier, later = scenes
    ch = by_type(later, "bulge")
    w, h, A = 1.6, 1.2, 0.02
    us, vs = np.array([0.0, 0.2, -0.4, 0.6, 0.79, 0.85]), np.array([0.0, -0.3, 0.45, 0.59, 0.7])
    o, d, u, v = wall_grid(ch, us, vs)
    hits = later.cast(o, d)
    inside = (np.abs(u) < w / 2) & (np.abs(v) < h / 2)
    expected = np.where(inside, A * np.cos(np.pi * u / w) ** 2 * np.cos(np.pi * v / h) ** 2, 0.0)
    assert np.abs((PROBE - hits.t) - expected).max() < 1e-9
    assert abs((PROBE - hits.t[0]) - A) < 1e-12  # the centre: the amplitude
    assert np.abs(earlier.cast(o, d).t - PROBE).max() < 1e-6
    # oblique rays from a scanner: every hit lies on the displaced surface
    origin = np.array([3.8, 1.2, 1.1])
    o2, _, _, _ = wall_grid(ch, np.linspace(-1.0, 1.0, 81), np.linspace(-0.8, 0.8, 65), ahead=0.0)
    dirs = (o2 - origin) / np.linalg.norm(o2 - origin, axis=1, keepdims=True)
    hits = later.cast(origin[None], dirs)
    q = hits.point - ch["centre"]
    residual = q @ ch["normal"] - epoch.bulge_displacement(ch, q @ ch["u_axis"], q @ ch["v_axis"])
    assert np.abs(residual).max() < 1e-9
    assert (later.material[hits.prim] == MAT["fresco"]).all()  # the fresco goes on over it
    change, kind = epoch.point_truth(later, hits.point, hits.prim)
    assert (kind == 2).sum() > 2000 and np.abs(change - (q @ ch["normal"])).max() < 1e-7


def test_the_image_grid_sees_the_changes_as_single_rays_do(scenes):
    """Scene.cast_grid solves most pixels on the wall's plane: the changes must be applied to them too."""
    _, later = scenes
    origin = np.array([2.2, 2.0, 1.2])
    h, w = 80, 120
    az = np.radians(np.linspace(-60, 60, w))
    el = np.radians(np.linspace(20, -25, h))
    for heading in (-np.pi / 2, np.pi / 2):  # the plaster loss (south), the bulge (north)
        E, Az = np.meshgrid(el, az + heading, indexing="ij")
        dirs = np.stack([np.cos(E) * np.cos(Az), np.cos(E) * np.sin(Az), np.sin(E)], -1).reshape(-1, 3)
        grid, single = later.cast_grid(origin, dirs, w), later.cast(origin[None], dirs)
        assert np.abs(grid.t - single.t).max() < 1e-9
        assert (later.material[grid.prim] == later.material[single.prim]).all()


def test_the_drum_is_gone_above_from_z(scenes):
    earlier, later = scenes
    z = np.linspace(0.3, 2.9, 27)
    o = np.column_stack([np.full_like(z, 4.5), np.full_like(z, 1.5), z])
    d = np.broadcast_to([0.0, 1.0, 0.0], o.shape)
    before, after = earlier.cast(o, d).t, later.cast(o, d).t
    assert np.allclose(before, 1.5 - 0.2, atol=2e-3)  # the column's front (0.2 m, 32 facets)
    below, above = z < 2.0 - 1e-6, z > 2.0 + 1e-6
    assert np.allclose(after[below], before[below])
    assert (after[above] > 2.4).all()  # through where the drum was, to the north wall (2.5 m)


def test_the_scaffold_is_there_and_labelled(scenes):
    earlier, later = scenes
    own = np.isin(later.owner, later.scaffold_owners)
    assert own.sum() > 500 and not np.isin(earlier.owner, later.scaffold_owners).any()
    assert set(np.unique(later.material[own])) == {MAT["metal"], MAT["wood"]}
    assert not later.is_free([[5.2, 1.2]], clearance=0.01)[0] and earlier.is_free([[5.2, 1.2]], clearance=0.01)[0]
    # a post: the footprint's corner tube at local (+-0.6, +-0.3), yaw 90 deg -> (5.2 -+ 0.3, 1.2 +- 0.6)
    o = np.array([[3.0, 1.8, 1.0]])
    hits = later.cast(o, np.array([[1.0, 0.0, 0.0]]))
    assert np.isin(later.owner[hits.prim[0]], later.scaffold_owners)
    assert abs(hits.t[0] - (5.2 - 0.3 - 3.0 - epoch.TUBE_RADIUS_M)) < 1e-3
    change, kind = epoch.point_truth(later, hits.point, hits.prim)
    assert kind[0] == 3 and np.isnan(change[0])
    # the deck: planks of wood at the second highest lift, seen from above
    hits = later.cast(np.array([[5.05, 1.2, 2.9]]), np.array([[0.0, 0.0, -1.0]]))  # (the planks part at the middle)
    assert later.material[hits.prim[0]] == MAT["wood"] and 0.9 < 2.9 - hits.t[0] < 1.7


# ---------------------------------------------------------------------------------------------------
# validation
def test_bad_changes_are_named_by_the_simulator():
    scene = build_scene(SPEC, seed=5)
    cases = [
        (dict(PLASTER, type="crack"), "simulation.changes[0].type: expected one of"),
        (dict(PLASTER, wall="hall"), "simulation.changes[0].wall: no room 'hall'; expected one of: room"),
        (dict(PLASTER, depth_m=-0.008), "simulation.changes[0].depth_m: expected a number > 0"),
        (dict(PLASTER, amplitude_m=0.02), "simulation.changes[0].amplitude_m: unknown key"),
        (dict(PLASTER, side="up"), "simulation.changes[0].side: expected one of"),
        (dict(PLASTER, centre=[0.2, 1.3]), "simulation.changes[0].centre: the rectangle leaves the south wall"),
        (dict(BULGE, centre=[0.0 + 2.0, 1.8]), "simulation.changes[0]: the north wall of 'room' is not a plain face"),
        (dict(DRUM, column=[1.0, 1.0]), "simulation.changes[0].column: no column"),
        (dict(DRUM, from_z=5.0), "simulation.changes[0].from_z: expected a height inside the column"),
        (dict(SCAFFOLD, at=[5.8, 1.2]), "simulation.changes[0].at"),
        ({k: v for k, v in PLASTER.items() if k != "depth_m"}, "simulation.changes[0].depth_m: required key missing"),
    ]
    blocked = build_scene(dict(SPEC, markers=[{"id": "M", "at": [2.3, 4.0, 2.05], "normal": [0, -1, 0]}]), seed=5)
    for change, message in cases:
        with pytest.raises(ValueError) as err:
            epoch.apply_changes(blocked if "plain face" in message else scene, [change])
        assert str(err.value).startswith(message), (change, str(err.value))
    with pytest.raises(ValueError, match=r"simulation.changes\[1\]: overlaps change 0"):
        epoch.apply_changes(scene, [PLASTER, dict(PLASTER, centre=[2.3, 1.4])])


def test_bad_changes_are_named_by_the_config_loader(tmp_path):
    base = yaml.safe_load((SITES / "tiny.yaml").read_text())

    def error(mutate) -> str:
        cfg = copy.deepcopy(base)
        mutate(cfg["simulation"])
        path = tmp_path / "tiny.yaml"
        path.write_text(yaml.safe_dump(cfg))
        with pytest.raises(ConfigError) as err:
            load_site(path)
        return str(err.value).split(": ", 1)[1]

    plaster = dict(PLASTER)
    assert error(lambda s: s.update(changes=[dict(plaster, type="crack")])).startswith("simulation.changes[0].type: expected one of plaster_loss")
    assert error(lambda s: s.update(changes=[dict(plaster, depth_m=-0.008)])).startswith("simulation.changes[0].depth_m: ")
    assert error(lambda s: s.update(changes=[dict(plaster, depth_m="deep")])) == "simulation.changes[0].depth_m: expected a number, got string 'deep'"
    assert "got 'amplitude_m'" in error(lambda s: s.update(changes=[dict(plaster, amplitude_m=0.02)]))
    assert error(lambda s: s.update(changes=[dict(SCAFFOLD, size_m=[1, 1])])).startswith("simulation.changes[0].size_m: ")
    assert error(lambda s: s.update(changes=[{k: v for k, v in plaster.items() if k != "wall"}])) == "simulation.changes[0].wall: missing required key"
    assert error(lambda s: s.update(site_frame={"at": [1, 2, 3], "yaw": 3})).startswith("simulation.site_frame.yaw: unknown key 'yaw'")
    assert error(lambda s: s.update(site_frame={"at": [1, 2]})).startswith("simulation.site_frame.at: ")


# ---------------------------------------------------------------------------------------------------
# a small campaign of the later epoch
def small_sim(**extra) -> dict:
    sim = {
        "seed": 7,
        "scene": SPEC,
        "scanner": {"step_deg": 1.0, "range_noise_m": 0.0},
        "camera": {"width_px": 64, "photos_per_scan": 1},
        "robot": {"start": [1.5, 2.0, 0], "stop_s": 20},
        "tracking": {"enabled": True},
        "calibration": {"captures_per_day": 0, "intrinsic_photos": 0},
        "days": [{"id": "day1", "scans": [{"id": "s0", "at": [2.2, 2.0, 0]}, {"id": "s1", "at": [3.6, 1.8, 30]}]}],
    }
    sim.update(copy.deepcopy(extra))
    return sim


def validated(sim: dict, tmp: Path) -> dict:
    """The simulation block through the site schema (its defaults filled in), as the workflow passes it."""
    cfg = yaml.safe_load((SITES / "tiny.yaml").read_text())
    cfg["simulation"] = sim
    path = tmp / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return load_site(path)


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """The same small campaign: with changes and a site frame (a), changes alone (b), changes and the identity
    frame (c), neither (d)."""
    out = tmp_path_factory.mktemp("later")
    runs = {
        "a": (small_sim(changes=CHANGES, site_frame=FRAME), "demo"),
        "b": (small_sim(changes=CHANGES), None),
        "c": (small_sim(changes=CHANGES, site_frame={"at": [0, 0, 0], "yaw_deg": 0}), None),
        "d": (small_sim(), None),
    }
    configs = {}
    for name, (sim, earlier) in runs.items():
        configs[name] = validated(sim, out)
        simulate_campaign(configs[name]["simulation"], out / name / "raw", out / name / "truth", earlier=earlier)
    return out, configs


def test_site_frame_moves_the_truth_not_the_raw_data(campaigns):
    out, _ = campaigns
    T_ws = yaw_matrix(0.35, -0.2, 0.05, math.radians(7))
    a, b = digest(out / "a" / "raw"), digest(out / "b" / "raw")
    assert a == b and len(a) > 5  # the scene does not move: the sensors see the same
    read = lambda run, name: json.loads((out / run / "truth" / name).read_text())  # noqa: E731
    for scan, T in read("b", "poses.json").items():
        assert np.abs(np.array(read("a", "poses.json")[scan]) - se3.inverse(T_ws) @ np.array(T)).max() < 1e-12
    tb, ta = read("b", "tracking.json"), read("a", "tracking.json")
    assert np.abs(np.array(ta["T_track_site"]) - np.array(tb["T_track_site"]) @ T_ws).max() < 1e-12
    assert ta["T_scan_sensor"] == tb["T_scan_sensor"]
    cols = {"t_s": float, "x_m": float, "y_m": float, "yaw_rad": float}
    pa, pb = (read_log(out / r / "truth" / "paths" / "day1.csv", "scanflow-true-path v1", cols) for r in ("a", "b"))
    xy = se3.transform_points(se3.inverse(T_ws), np.column_stack([pb["x_m"], pb["y_m"], np.full(len(pb["x_m"]), 0.05)]))
    assert np.abs(np.column_stack([pa["x_m"], pa["y_m"]]) - xy[:, :2]).max() < 2e-6  # the file's 6 decimals
    assert np.abs(pa["yaw_rad"] - (pb["yaw_rad"] - math.radians(7))).max() < 2e-6
    # epoch.json: this site frame into the earlier one (demo's: the scene's frame)
    ep = read("a", "epoch.json")
    assert ep["earlier"] == "demo" and np.abs(np.array(ep["T_earlier_site"]) - T_ws).max() < 1e-12
    assert read("b", "epoch.json") == {"earlier": None, "T_earlier_site": se3.to_rows(np.eye(4))}


def test_calibration_truth_moves_into_the_site_frame():
    from simulator.simulate import _calibration_in_site

    T_ws = yaw_matrix(0.35, -0.2, 0.05, math.radians(7))
    T_scan, T_board = robot_pose(1.0, 2.0, 0.3), yaw_matrix(2.0, 3.0, 1.0, 1.0)
    corners = np.array([[2.0, 3.0, 1.0], [2.1, 3.0, 1.0]])
    world = {"intrinsics": {"board_00.jpg": {"T_camera_board": se3.to_rows(T_board)}},
             "day1": {"day1-cal0": {"T_site_scan": se3.to_rows(T_scan), "T_site_board": se3.to_rows(T_board),
                                    "corners_site": corners.tolist(), "head_angle_rad": 0.5}}}  # fmt: skip
    site = _calibration_in_site(world, se3.inverse(T_ws))
    c = site["day1"]["day1-cal0"]
    assert np.allclose(T_ws @ np.array(c["T_site_scan"]), T_scan) and np.allclose(T_ws @ np.array(c["T_site_board"]), T_board)
    assert np.allclose(se3.transform_points(T_ws, np.array(c["corners_site"])), corners)
    assert c["head_angle_rad"] == 0.5 and site["intrinsics"] == world["intrinsics"]  # the camera's frame
    assert _calibration_in_site(world, None) is world


def test_identity_site_frame_changes_no_byte(campaigns):
    out, _ = campaigns
    b, c = digest(out / "b"), digest(out / "c")
    assert b == c and len(b) > 10


def test_without_changes_nothing_new_is_written(campaigns):
    out, configs = campaigns
    truth = {str(p.relative_to(out / "d" / "truth")) for p in (out / "d" / "truth").rglob("*") if p.is_file()}
    assert truth == set(truth_files(configs["d"]["days"], tracking=True))
    later = {str(p.relative_to(out / "a" / "truth")) for p in (out / "a" / "truth").rglob("*") if p.is_file()}
    assert later - truth == {"epoch.json", "changes.json", "change/s0.npz", "change/s1.npz"}


def analytic_change(changes: list[dict], frame: str, p: np.ndarray):
    """(change_m, kind) at points p recomputed from truth/changes.json in one of its frames; the scaffold
    and the rim of a recess are told apart by the labels (kind) alone."""
    change, kind = np.zeros(len(p)), np.zeros(len(p), np.uint8)
    for ch in changes:
        if ch["type"] not in ("plaster_loss", "bulge"):
            continue
        g = ch[frame]
        q = p - np.array(g["centre"])
        n, u, v = q @ np.array(g["normal"]), q @ np.array(g["u_axis"]), q @ np.array(g["v_axis"])
        w, h = ch["size_m"]
        inside = (np.abs(u) < w / 2) & (np.abs(v) < h / 2)
        if ch["type"] == "plaster_loss":
            on = inside & (np.abs(n + ch["depth_m"]) < 1e-6)  # the recess's bottom
            change[on] = -ch["depth_m"]
        else:
            on = inside & (np.abs(n) < ch["amplitude_m"] + 1e-6)
            change[on] = ch["amplitude_m"] * np.cos(np.pi * u[on] / w) ** 2 * np.cos(np.pi * v[on] / h) ** 2
        kind[on] = ch["kind"]
    return change, kind


def test_per_point_truth_matches_the_analytic_changes(campaigns):
    out, _ = campaigns
    truth = out / "a" / "truth"
    poses = json.loads((truth / "poses.json").read_text())
    described = json.loads((truth / "changes.json").read_text())
    T_earlier_site = np.array(json.loads((truth / "epoch.json").read_text())["T_earlier_site"])
    assert described["T_earlier_site"] == se3.to_rows(T_earlier_site)
    counts = np.zeros(4, int)
    for scan in ("s0", "s1"):
        points = read_scan_file(out / "a" / "raw" / "scans" / f"{scan}.e57", "e57").xyz
        p_site = se3.transform_points(np.array(poses[scan]), points)  # no range noise: the true points
        npz = np.load(truth / "change" / f"{scan}.npz")
        change, kind = npz["change_m"], npz["kind"]
        assert change.dtype == np.float32 and kind.dtype == np.uint8 and len(kind) == len(points)
        counts += np.bincount(kind, minlength=4)
        for frame, p in (("site", p_site), ("earlier", se3.transform_points(T_earlier_site, p_site))):
            want, want_kind = analytic_change(described["changes"], frame, p)
            rim = (kind == 1) & (want_kind == 0)  # the recess's 8 mm sides
            assert rim.sum() < 0.1 * (kind == 1).sum()
            steady = kind != 3
            assert (kind[steady & ~rim] == want_kind[steady & ~rim]).all(), frame
            assert np.abs(change[steady & ~rim] - want[steady & ~rim]).max() < 1e-6, frame
            assert ((change[rim] <= 0) & (change[rim] >= -0.008 - 1e-6)).all()
        assert np.isnan(change[kind == 3]).all() and not np.isnan(change[kind != 3]).any()
        # the scaffold's points are the ones inside its footprint's box (in the site frame)
        sc = next(c for c in described["changes"] if c["type"] == "scaffold")["site"]
        corners = np.array(sc["footprint"])
        e1, e2 = corners[1] - corners[0], corners[3] - corners[0]
        q = p_site - corners[0]
        box = (q @ e1 > -1e-6) & (q @ e1 < e1 @ e1 + 1e-6) & (q @ e2 > -1e-6) & (q @ e2 < e2 @ e2 + 1e-6) & (q[:, 2] < 2.1)
        assert (box[kind == 3]).all()
    assert (counts[1:] > 30).all(), counts


# ---------------------------------------------------------------------------------------------------
# the demo-later preset
@pytest.fixture(scope="module")
def demo_later():
    later = load_site(SITES / "demo-later.yaml")
    demo = load_site(SITES / "demo.yaml")
    return demo, later


def test_demo_later_is_demos_house_later(demo_later):
    demo, later = demo_later
    raw = {s: yaml.safe_load((SITES / f"{s}.yaml").read_text())["simulation"] for s in ("demo", "demo-later")}
    assert raw["demo-later"]["scene"] == raw["demo"]["scene"]
    assert later["simulation"]["scene_seed"] == demo["simulation"]["seed"]  # the same textures too
    assert later["simulation"]["seed"] != demo["simulation"]["seed"]  # its own noise
    assert later["earlier"] == "demo" and "earlier" not in demo and "site_frame" not in demo["simulation"]
    assert later["simulation"]["start_date"] >= "2029-01-01" > demo["simulation"]["start_date"]
    assert {c["type"] for c in later["simulation"]["changes"]} == set(epoch.TYPES)
    assert 6 <= sum(len(d["scans"]) for d in later["days"]) <= 7 and len(later["days"]) == 1
    demo_at = [s["at"][:2] for d in demo["simulation"]["days"] for s in d["scans"]]
    for s in later["simulation"]["days"][0]["scans"]:
        assert min(math.dist(s["at"][:2], a) for a in demo_at) > 0.2, s["id"]
    assert later["simulation"]["robot"]["start"] != demo["simulation"]["robot"]["start"]
    assert later["simulation"]["tracking"]["enabled"]


def test_demo_later_changes_are_seen_by_both_campaigns_and_the_scaffold_blocks_no_one(demo_later):
    demo, later = demo_later
    sim = later["simulation"]
    earlier_scene = build_scene(sim["scene"], seed=sim["scene_seed"])
    scene = epoch.apply_changes(earlier_scene, sim["changes"])
    areas = {c["type"]: c["size_m"][0] * c["size_m"][1] for c in scene.changes if c["type"] in ("plaster_loss", "bulge")}
    assert 0.4 <= areas["plaster_loss"] <= 0.6
    # scan positions and routes keep clear of the scaffold (and all else) in the later scene
    at = [s["at"] for s in sim["days"][0]["scans"]]
    assert scene.is_free([a[:2] for a in at], clearance=0.5).all()
    here = sim["robot"]["start"][:2]
    for a in at:
        route = robot.plan_route(scene.rooms, scene.doors, here, a[:2])
        pts = np.vstack([p + (q - p) * np.linspace(0, 1, 60)[:, None] for p, q in zip(route[:-1], route[1:])])
        in_room = np.array([any(r["x"][0] < x < r["x"][1] and r["y"][0] < y < r["y"][1] for r in scene.rooms) for x, y in pts])
        assert scene.is_free(pts[in_room], clearance=0.25).all(), a
        here = a[:2]
    # the wall changes in direct view of at least three scans of each campaign (most of their area)
    for kind in ("plaster_loss", "bulge"):
        ch = by_type(scene, kind)
        w, h = ch["size_m"]
        _, _, u, v = wall_grid(ch, np.linspace(-w / 2.5, w / 2.5, 5), np.linspace(-h / 2.5, h / 2.5, 5))
        target = ch["centre"] + u[:, None] * ch["u_axis"] + v[:, None] * ch["v_axis"]
        for config, sc_ in ((demo, earlier_scene), (later, scene)):
            mount = mount_transform(config["simulation"]["mount"])
            seen = 0
            for day in config["simulation"]["days"]:
                for s in day["scans"]:
                    o = (robot_pose(s["at"][0], s["at"][1], math.radians(s["at"][2])) @ mount)[:3, 3]
                    vec = target - o
                    dist = np.linalg.norm(vec, axis=1)
                    hits = sc_.cast(o[None], vec / dist[:, None])
                    seen += np.mean(np.abs(hits.t - dist) < 0.03) > 0.6
            assert seen >= 3, (kind, config["site"]["id"], seen)


def test_the_days_start_is_given_in_the_site_frame():
    from scanflow.simulated_layout import start_in_site
    from scanflow import se3

    frame = {"at": [0.35, -0.2, 0.0], "yaw_deg": 7.0}
    x, y, yaw = start_in_site([0.9, 1.2, 40.0], frame)
    T_world_site = se3.from_axis_angle([0, 0, 1], np.radians(7.0), [0.35, -0.2, 0.0])
    back = T_world_site @ np.array([x, y, 0.0, 1.0])
    assert np.allclose(back[:2], [0.9, 1.2], atol=1e-12) and yaw == pytest.approx(33.0)
    assert start_in_site([0.9, 1.2, 40.0], None) == [0.9, 1.2, 40.0]
