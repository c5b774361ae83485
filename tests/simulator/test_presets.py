"""The simulated-campaign presets: every site config in config/sites/ with a `simulation` block.

Fast (scenes and route plans only, no simulation): each preset validates, puts every scan on free
floor, has a route from the robot's start to each day's first scan and between consecutive scans,
leaves room for the morning's calibration board, and chains its scans so that consecutive ones
overlap (the fraction of a coarse spherical grid of scan B's returns that scan A also sees); the
pairs a preset declares unregistrable must not overlap. Then each preset's own figures (scan counts,
tilt, tracking markers, chandeliers). ``pytest -s`` prints the overlap table and the marker counts.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from simulator import robot
from simulator.scanner import ScannerSpec, ray_grid
from simulator.scene import MAT, build_scene
from simulator.simulate import mount_transform, robot_pose
from scanflow.config import load_site

REPO = Path(__file__).resolve().parents[2]
SITES_DIR = REPO / "config" / "sites"
SIMULATED = sorted(p.stem for p in SITES_DIR.glob("*.yaml") if "simulation" in (yaml.safe_load(p.read_text()) or {}))
NEW = ["garden-house", "imperial-hall", "white-hall"]  # written for the simulator, held to its brief
EXPECTED = {"tiny", "demo", *NEW}

GRID_STEP_DEG = 2.0  # the coarse grid of the overlap measure
VISIBLE_TOL_M = 0.05  # a point counts as seen from A when A's ray to it stops within this of it
ANGLE_TOL = 1e-9  # rad: the grid's first and last rows lie exactly on the field of view's limits
MIN_OVERLAP = 0.3  # consecutive scans of a day
MAX_UNREGISTRABLE_OVERLAP = 0.1
MAX_INDOOR_STEP_M = 8.0  # consecutive indoor scans at most this far apart
SCAN_CLEARANCE_M = 0.5
ROBOT_HALF_WIDTH_M = 0.25  # routes keep this far from columns, jambs and furniture
BOARD_FREE_M = 3.2 + 0.6  # the farthest board distance plus the free space the simulator wants behind it

# Defects of presets this file does not own, kept visible (strict: they fail once fixed, so the
# mark gets removed).
KNOWN: dict = {}


def sites_for(check: str):
    return [
        pytest.param(s, marks=pytest.mark.xfail(strict=True, reason=KNOWN[(s, check)])) if (s, check) in KNOWN else s
        for s in SIMULATED
    ]


# ---------------------------------------------------------------------------------------------------
# helpers
@functools.lru_cache(maxsize=None)
def preset(site: str):
    """(config, simulation block, scene) of one preset, built once per test session."""
    config = load_site(SITES_DIR / f"{site}.yaml")
    sim = config["simulation"]
    return config, sim, build_scene(sim["scene"], seed=sim["seed"])


def scans_of(sim) -> list[dict]:
    return [dict(s, day=d["id"]) for d in sim["days"] for s in d["scans"]]


def scanner_pose(sim, at) -> np.ndarray:
    """T_site_scan at a scan position, as the simulator builds it (robot on the floor, then the mount)."""
    return robot_pose(at[0], at[1], math.radians(at[2])) @ mount_transform(sim["mount"])


def overlap(scene, sim, a, b) -> float:
    """Fraction of scan B's returns on a coarse spherical grid (its own field of view and range limits)
    that scan A also sees: A's ray towards the point is within A's field of view and range limits and
    stops within VISIBLE_TOL_M of it."""
    sc = sim["scanner"]
    lo, hi = sc["min_range_m"], sc["max_range_m"]
    el_lo, el_hi = np.radians(sc["elevation_deg"])
    T_a, T_b = scanner_pose(sim, a), scanner_pose(sim, b)
    dirs, *_ = ray_grid(ScannerSpec(step_deg=GRID_STEP_DEG, elevation_deg=tuple(sc["elevation_deg"])))
    hits = scene.cast(T_b[:3, 3][None], dirs @ T_b[:3, :3].T)
    keep = np.isfinite(hits.t) & (hits.t >= lo) & (hits.t <= hi)
    if not keep.any():
        return 0.0
    v = hits.point[keep] - T_a[:3, 3]
    t = np.linalg.norm(v, axis=1)
    u = v / t[:, None]
    elevation = np.arcsin(np.clip((u @ T_a[:3, :3])[:, 2], -1.0, 1.0))
    in_view = (elevation >= el_lo - ANGLE_TOL) & (elevation <= el_hi + ANGLE_TOL) & (t >= lo) & (t <= hi)
    back = scene.cast(T_a[:3, 3][None], u)
    return float(np.mean(in_view & (np.abs(back.t - t) < VISIBLE_TOL_M)))


@functools.lru_cache(maxsize=None)
def consecutive(site: str) -> list[tuple]:
    """(day, scan A, scan B, distance m, overlap of B seen from A, of A seen from B) per consecutive pair."""
    _, sim, scene = preset(site)
    rows = []
    for day in sim["days"]:
        for a, b in zip(day["scans"][:-1], day["scans"][1:]):
            d = math.dist(a["at"][:2], b["at"][:2])
            rows.append(
                (
                    day["id"],
                    a["id"],
                    b["id"],
                    d,
                    overlap(scene, sim, a["at"], b["at"]),
                    overlap(scene, sim, b["at"], a["at"]),
                )
            )
    return rows


def unregistrable(sim) -> set[frozenset]:
    return {frozenset(p) for p in sim["unregistrable_pairs"]}


def room_of(scene, xy):
    for r in scene.rooms:
        if r["x"][0] < xy[0] < r["x"][1] and r["y"][0] < xy[1] < r["y"][1]:
            return r
    return None


def visible_markers(scene, sim, at) -> list[str]:
    """Markers in direct line of sight of the scanner centre, inside its field of view, at most 75 deg
    off their normal (a reflective target further round is no longer a bright blob)."""
    T = scanner_pose(sim, at)
    o = T[:3, 3]
    centres = np.array([m["centre"] for m in scene.markers])
    normals = np.array([m["normal"] for m in scene.markers])
    v = centres - o
    t = np.linalg.norm(v, axis=1)
    u = v / t[:, None]
    hits = scene.cast(o[None], u)
    elevation = np.degrees(np.arcsin(np.clip((u @ T[:3, :3])[:, 2], -1.0, 1.0)))
    lo, hi = sim["scanner"]["elevation_deg"]
    seen = (
        (np.abs(hits.t - t) < 0.01)
        & (np.take(scene.material, np.maximum(hits.prim, 0)) == MAT["marker"])
        & (elevation >= lo)
        & (elevation <= hi)
        & (np.einsum("ij,ij->i", -u, normals) > math.cos(math.radians(75)))
    )
    return [m["id"] for m, s in zip(scene.markers, seen) if s]


def drop_below_ceiling(scene, chandelier) -> float:
    """How far a chandelier's ring hangs below the ceiling above it (cast up beside its rod)."""
    x, y, z = chandelier
    up = scene.cast(np.array([[x + 0.25, y, z + 0.2]]), np.array([[0.0, 0.0, 1.0]]))
    return float(up.t[0] + 0.2)


def route_points(route: np.ndarray, step: float = 0.05) -> np.ndarray:
    pts = [
        a + (b - a) * np.linspace(0, 1, max(2, int(np.linalg.norm(b - a) / step)))[:, None]
        for a, b in zip(route[:-1], route[1:])
    ]
    return np.vstack(pts)


# ---------------------------------------------------------------------------------------------------
# the overlap measure itself
def test_overlap_measure_separates_seen_from_unseen():
    """Same room: most of the returns are shared; two rooms without a door: none."""
    spec = {
        "rooms": [
            {"id": "a", "x": [0, 6], "y": [0, 4], "height_m": 3.0},
            {"id": "b", "x": [6.3, 12], "y": [0, 4], "height_m": 3.0},
        ]
    }
    scene = build_scene(spec, seed=1)
    sim = {
        "scanner": {"elevation_deg": [-40, 60], "min_range_m": 0.5, "max_range_m": 80},
        "mount": {"height_m": 1.1, "tilt_deg": 0},
    }
    assert overlap(scene, sim, (2, 2, 0), (2, 2, 0)) > 0.99
    assert overlap(scene, sim, (1.5, 2, 0), (4.5, 2, 90)) > 0.8
    assert overlap(scene, sim, (3, 2, 0), (9, 2, 0)) == 0.0


# ---------------------------------------------------------------------------------------------------
# every preset
def test_the_presets_are_there():
    assert EXPECTED <= set(SIMULATED), f"missing simulated presets: {sorted(EXPECTED - set(SIMULATED))}"


@pytest.mark.parametrize("site", SIMULATED)
def test_preset_validates_with_fixed_run_time_settings(site):
    config, sim, scene = preset(site)
    raw = yaml.safe_load((SITES_DIR / f"{site}.yaml").read_text())["simulation"]
    assert config["site"]["id"] == site
    assert config["raw_dir"] == f"results/{site}/raw"
    assert isinstance(raw["seed"], int)
    # the run time is known from the file alone: angular step and photo size are not left to defaults
    assert "step_deg" in raw.get("scanner", {}) and "width_px" in raw.get("camera", {})
    ids = [s["id"] for s in scans_of(sim)]
    assert len(ids) == len(set(ids))
    assert [d["id"] for d in config["days"]] == [d["id"] for d in sim["days"]]
    for a, b in sim["unregistrable_pairs"]:
        assert a in ids and b in ids and a != b


@pytest.mark.parametrize("site", SIMULATED)
def test_scans_stand_on_free_floor(site):
    _, sim, scene = preset(site)
    scans = scans_of(sim)
    free = scene.is_free([s["at"][:2] for s in scans], clearance=SCAN_CLEARANCE_M)
    assert free.all(), f"not free: {[s['id'] for s, f in zip(scans, free) if not f]}"


@pytest.mark.parametrize("site", SIMULATED)
def test_routes_exist_from_the_start_and_between_scans(site):
    _, sim, scene = preset(site)
    start = sim["robot"].get("start", sim["days"][0]["scans"][0]["at"])
    # the day's real start is jittered around the nominal one: it must stay on free floor
    assert scene.is_free([start[:2]], clearance=max(SCAN_CLEARANCE_M, sim["robot"]["start_jitter_m"]))[0]
    for day in sim["days"]:
        here = start[:2]
        for s in day["scans"]:
            route = robot.plan_route(scene.rooms, scene.doors, here, s["at"][:2])
            assert np.allclose(route[0], here) and np.allclose(route[-1], s["at"][:2])
            here = s["at"][:2]


@pytest.mark.parametrize("site", sites_for("route_clearance"))
def test_routes_keep_clear_of_obstacles(site):
    """plan_route joins points of a room by straight lines: they must miss columns and furniture."""
    _, sim, scene = preset(site)
    start = sim["robot"].get("start", sim["days"][0]["scans"][0]["at"])
    bad = []
    for day in sim["days"]:
        here = start[:2]
        for s in day["scans"]:
            pts = route_points(robot.plan_route(scene.rooms, scene.doors, here, s["at"][:2]))
            in_room = np.array([room_of(scene, p) is not None for p in pts])  # door openings are in no room
            free = scene.is_free(pts[in_room], clearance=ROBOT_HALF_WIDTH_M)
            if not free.all():
                bad.append((day["id"], s["id"], pts[in_room][~free][0].round(2).tolist()))
            here = s["at"][:2]
    assert not bad, f"routes through obstacles (day, to scan, first point): {bad}"


@pytest.mark.parametrize("site", SIMULATED)
def test_calibration_board_has_room_in_front_of_the_start(site):
    """The simulator puts each morning's boards 2-3.2 m in front of the day's (jittered) start pose, in
    the capture's slot of scanner azimuths -50..50 deg, with free space behind: every slot must have
    an open direction, from the nominal start and from the corners of its jitter."""
    _, sim, scene = preset(site)
    x, y, yaw = sim["robot"].get("start", sim["days"][0]["scans"][0]["at"])
    j_m, j_deg = sim["robot"]["start_jitter_m"], sim["robot"]["start_jitter_deg"]
    n = max(sim["calibration"]["captures_per_day"], 1)
    az = np.radians(np.arange(-50.0, 50.5, 1.0))
    slot = np.minimum(((az + np.radians(50)) / np.radians(100) * n).astype(int), n - 1)
    dirs = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], 1)
    for dx, dy, dyaw in [(0, 0, 0), (j_m, 0, j_deg), (-j_m, 0, -j_deg), (0, j_m, -j_deg), (0, -j_m, j_deg)]:
        T = scanner_pose(sim, (x + dx, y + dy, yaw + dyaw))
        hits = scene.cast(T[:3, 3][None], dirs @ T[:3, :3].T)
        open_slots = set(slot[hits.t > BOARD_FREE_M].tolist())
        assert open_slots == set(range(n)), f"start offset {(dx, dy, dyaw)}: slots without room for the board"


@pytest.mark.parametrize("site", NEW)
def test_start_has_clear_floor_ahead(site):
    """The presets written for the simulator start facing 4 m of free floor (the board's tripod)."""
    _, sim, scene = preset(site)
    x, y, yaw = sim["robot"]["start"]
    heading = np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw))])
    ahead = np.array([x, y]) + np.linspace(0.3, 4.0, 38)[:, None] * heading
    assert scene.is_free(ahead, clearance=0.5).all(), "the floor 4 m ahead of the start is not free"
    T = scanner_pose(sim, (x, y, yaw))
    az = np.radians(np.arange(-50.0, 50.5, 5.0))
    hits = scene.cast(T[:3, 3][None], np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], 1) @ T[:3, :3].T)
    assert (hits.t > BOARD_FREE_M).all(), f"blocked directions: {np.degrees(az[hits.t <= BOARD_FREE_M])}"


@pytest.mark.parametrize("site", sites_for("overlap"))
def test_consecutive_scans_overlap(site):
    _, sim, scene = preset(site)
    pairs = unregistrable(sim)
    rows = consecutive(site)
    print(f"\n{site}: overlap of consecutive scans (B seen from A; A seen from B), {GRID_STEP_DEG:g} deg grid")
    print(f"  {'day':8s} {'A':10s} {'B':10s} {'dist m':>7s} {'B|A':>6s} {'A|B':>6s}")
    for day, a, b, d, fwd, rev in rows:
        note = "  declared unregistrable" if frozenset((a, b)) in pairs else ""
        print(f"  {day:8s} {a:10s} {b:10s} {d:7.1f} {fwd:6.3f} {rev:6.3f}{note}")
    normal = [r for r in rows if frozenset(r[1:3]) not in pairs]
    if normal:
        print(f"  min B|A over {len(normal)} registrable pairs: {min(r[4] for r in normal):.3f}")
    low = [r[:3] + (round(r[4], 3),) for r in normal if r[4] <= MIN_OVERLAP]
    assert not low, f"consecutive scans overlapping {MIN_OVERLAP} or less: {low}"
    high = [
        r[:3] + (round(r[4], 3), round(r[5], 3))
        for r in rows
        if frozenset(r[1:3]) in pairs and max(r[4], r[5]) >= MAX_UNREGISTRABLE_OVERLAP
    ]
    assert not high, f"declared unregistrable pairs that overlap: {high}"
    far = []
    for day, a, b, d, *_ in normal:
        pa, pb = (next(s["at"] for s in scans_of(sim) if s["id"] == i) for i in (a, b))
        if not room_of(scene, pa)["outdoor"] and not room_of(scene, pb)["outdoor"] and d > MAX_INDOOR_STEP_M:
            far.append((a, b, round(d, 1)))
    assert not far, f"consecutive indoor scans more than {MAX_INDOOR_STEP_M} m apart: {far}"


@pytest.mark.parametrize("site", SIMULATED)
def test_each_day_starts_where_an_earlier_day_has_been(site):
    _, sim, scene = preset(site)
    earlier = []
    for day in sim["days"]:
        first = day["scans"][0]
        if earlier:
            best = max(overlap(scene, sim, e["at"], first["at"]) for e in earlier)
            assert best > MIN_OVERLAP, f"{day['id']}'s first scan {first['id']} overlaps no earlier scan ({best:.3f})"
        earlier += day["scans"]


@pytest.mark.parametrize("site", SIMULATED)
def test_declared_unregistrable_pairs_do_not_overlap(site):
    _, sim, scene = preset(site)
    at = {s["id"]: s["at"] for s in scans_of(sim)}
    for a, b in sim["unregistrable_pairs"]:
        both = overlap(scene, sim, at[a], at[b]), overlap(scene, sim, at[b], at[a])
        assert max(both) < MAX_UNREGISTRABLE_OVERLAP, f"{a}-{b} overlap {both}"


# ---------------------------------------------------------------------------------------------------
# the presets' own figures
def test_garden_house():
    config, sim, scene = preset("garden-house")
    assert [len(d["scans"]) for d in sim["days"]] == [6, 16, 16, 15, 6]
    assert len(config["days"]) == 5 and sum(len(d["scans"]) for d in config["days"]) == 59
    assert sim["scanner"]["step_deg"] == 0.25 and sim["camera"]["width_px"] == 1280
    assert sim["camera"]["photos_per_scan"] == 6 and sim["calibration"]["captures_per_day"] == 3
    assert not sim["tracking"]["enabled"] and "start" in sim["robot"]
    indoor = [r for r in scene.rooms if not r["outdoor"]]
    area = {r["id"]: (r["x"][1] - r["x"][0]) * (r["y"][1] - r["y"][0]) for r in indoor}
    width = {r["id"]: min(r["x"][1] - r["x"][0], r["y"][1] - r["y"][0]) for r in indoor}
    halls = [i for i in width if width[i] <= 1.3]
    small = [i for i in area if area[i] <= 40 and i not in halls]
    court = [r for r in indoor if area[r["id"]] > 150]
    assert len(court) == 1 and len(court[0]["columns"]) >= 8
    assert len(small) >= 10, small
    assert len(halls) >= 2, halls
    assert scene.thinnest_wall_m <= 0.2
    assert sum(r["floor"] == "mosaic" for r in indoor) > len(indoor) / 2
    assert any(r["walls"] == "fresco" for r in indoor)
    # slippery stretches lie in hallways
    hall_rooms = [r for r in indoor if r["id"] in halls]
    for s in sim["robot"]["slippery"]:
        cx, cy = np.mean(s["x"]), np.mean(s["y"])
        assert any(r["x"][0] <= cx <= r["x"][1] and r["y"][0] <= cy <= r["y"][1] for r in hall_rooms), s
    # two unregistrable pairs: the two outdoor scans, 45-55 m apart, and the night between days 4 and 5
    # (day 5 starts in the court, day 4 ended in the north hallway: the sequential pair does not overlap)
    pair, night = sim["unregistrable_pairs"]
    at = {s["id"]: s["at"] for s in scans_of(sim)}
    assert 45 <= math.dist(at[pair[0]][:2], at[pair[1]][:2]) <= 55
    assert all(room_of(scene, at[i])["outdoor"] for i in pair)
    assert sum(room_of(scene, a)["outdoor"] for a in at.values()) == 2
    day4, day5 = sim["days"][3]["scans"], sim["days"][4]["scans"]
    assert night == [day4[-1]["id"], day5[0]["id"]]
    assert room_of(scene, at[night[0]])["id"] == "hall-north" and room_of(scene, at[night[1]])["id"] == "court"


def test_imperial_hall():
    config, sim, scene = preset("imperial-hall")
    assert sum(len(d["scans"]) for d in sim["days"]) == 11 and len(sim["days"]) in (1, 2)
    assert abs(abs(sim["mount"]["tilt_deg"]) - 25) <= 3
    assert sim["tracking"]["enabled"] and "tracking" in config["days"][0]["logs"]
    (hall,) = [r for r in scene.rooms if not r["outdoor"]]
    lx, ly = hall["x"][1] - hall["x"][0], hall["y"][1] - hall["y"][0]
    assert 25 <= lx <= 35 and 15 <= ly <= 21 and hall["top_m"] >= 12 and hall["ceiling"] == "vault"
    assert 4 <= len(scene.chandeliers) <= 6
    assert all(3.0 <= drop_below_ceiling(scene, c) <= 5.0 for c in scene.chandeliers)
    tall = [w for w in scene.window_openings if w["z"][1] - w["z"][0] >= 3.0]
    assert len(tall) >= 6
    assert len(scene.markers) >= 10
    assert all(2.0 <= m["centre"][2] <= 4.0 for m in scene.markers)
    for m in scene.markers:  # on a wall or a pilaster's face (pilasters stand 0.12 m proud)
        x, y = m["centre"][:2]
        assert min(x - hall["x"][0], hall["x"][1] - x, y - hall["y"][0], hall["y"][1] - y) <= 0.15, m["id"]
    print("\nimperial-hall: markers in direct line of sight per scan")
    counts = {}
    for s in scans_of(sim):
        counts[s["id"]] = len(visible_markers(scene, sim, s["at"]))
        print(f"  {s['id']}: {counts[s['id']]} of {len(scene.markers)}")
    assert min(counts.values()) >= 4, counts


def test_white_hall():
    config, sim, scene = preset("white-hall")
    assert [len(d["scans"]) for d in sim["days"]] == [9]
    (hall,) = [r for r in scene.rooms if not r["outdoor"]]
    lx, ly = hall["x"][1] - hall["x"][0], hall["y"][1] - hall["y"][0]
    assert 17 <= lx <= 23 and 10 <= ly <= 14 and 8 <= hall["top_m"] <= 10
    assert hall["walls"] == "plaster"
    assert len(scene.chandeliers) >= 2 and len(scene.window_openings) >= 4
    assert all(3.0 <= drop_below_ceiling(scene, c) <= 5.0 for c in scene.chandeliers)
