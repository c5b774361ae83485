"""A later epoch of a simulated site: the scene with known changes, and the truth of what changed.

Heritage sites are rescanned years later to see what moved. ``simulation.changes`` lists changes applied
to the scene (the earlier epoch is the scene without them); ``simulation.site_frame`` says where this
campaign's site frame sits in the scene's frame (the scene never moves: a new campaign sets up a new site
frame). Both are in the scene's (world) frame, like the rest of the scene block; the earlier campaign's
site frame is the identity unless its own site file gives one.

Changes (heights ``z`` above the floor of the wall's room, ``u`` the scene coordinate along the wall: x on
south and north walls, y on west and east walls):
- ``plaster_loss``: a rectangle of the wall face recessed by ``depth_m`` (the plaster lost, bare mortar
  behind). Exact: the recess (bottom and its four sides) is in the mesh behind the intact face, and a ray
  that crosses the face inside the rectangle is carried on to the recess in float64 (Embree intersects in
  float32, which at the demo's ranges errs by ~1e-5 m; the patch is 8 mm deep).
- ``bulge``: the wall face pushed towards the room by d(u, v) = A cos^2(pi u / w) cos^2(pi v / h) inside the
  rectangle (u, v from its centre). Exact: every ray that passes over the rectangle within A of the wall is
  intersected with that surface in float64 (the first sign change of (height above the wall) - d along the
  ray on 32 samples, then safeguarded Newton to ~1e-15 m); the fresco continues over it.
- ``drum_gone``: a column ends at ``from_z`` (its cylinder's upper vertices moved down; its triangles and
  their order unchanged).
- ``scaffold``: steel tubes (r 24 mm) and a deck of two wooden planks, standing free in a room.

Per-point truth (``point_truth``): ``change_m`` the signed displacement along the earlier surface's normal
into the room (plaster_loss: -depth, its rim the point's depth; bulge: d(u, v); 0 elsewhere; NaN on the
scaffold) and ``kind`` (0 unchanged, 1 plaster_loss, 2 bulge, 3 scaffold).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from simulator import scene as sc

KINDS = {0: "unchanged", 1: "plaster_loss", 2: "bulge", 3: "scaffold"}
KIND = {name: k for k, name in KINDS.items()}
SIDES = ("south", "north", "west", "east")
TYPES = ("plaster_loss", "bulge", "drum_gone", "scaffold")
_KEYS = {
    "plaster_loss": ("type", "wall", "side", "centre", "size_m", "depth_m"),
    "bulge": ("type", "wall", "side", "centre", "size_m", "amplitude_m"),
    "drum_gone": ("type", "column", "from_z"),
    "scaffold": ("type", "at", "size_m", "yaw_deg"),
}
WALL_MARGIN_M = 0.05  # a wall change keeps this clear of openings, pilasters, markers and corners
WALL_PROBE_M = 0.3  # ... and nothing stands this close in front of it (checked by casting at it)
WALL_PROBE_STEP_M = 0.02
MAX_DEPTH_SHARE = 0.5  # a recess at most half the wall's thickness deep (it stays inside the slab)
BULGE_SAMPLES = 32  # samples of a ray's path over a bulge before its root is refined
TUBE_RADIUS_M = 0.024
TUBE_SEGMENTS = 12  # facets within 0.8 mm of the tube's circle
PLANK_THICKNESS_M = 0.04
SCAFFOLD_BAY_M = 2.0  # posts at most this far apart along the scaffold's length
SCAFFOLD_LIFT_M = 1.0  # ledgers at most this far apart in height
TRANSOM_RISE_M = 0.06  # transoms sit on couplers above the ledgers (no coincident tubes)
SCAFFOLD_CLEARANCE_M = 0.05  # from walls, columns and objects (a bulge stands at most its amplitude proud)
_RAY_CHUNK = 1 << 16  # rays per block of the bulge search: (chunk, samples) float64 temporaries


# ---------------------------------------------------------------------------------------------------
# the site frame
def site_frame(spec, path: str = "simulation.site_frame") -> np.ndarray | None:
    """T_world_site of ``simulation.site_frame`` ({at: [x, y, z], yaw_deg}); None when absent or the
    identity (then nothing is transformed, so the files keep their bytes)."""
    if spec is None:
        return None
    sc._mapping(spec, path, ("at", "yaw_deg"))
    x, y, z = sc._vec(spec.get("at", [0.0, 0.0, 0.0]), 3, f"{path}.at", "[x, y, z]")
    yaw = sc._num(spec.get("yaw_deg", 0.0), f"{path}.yaw_deg")
    if x == y == z == yaw == 0.0:
        return None
    return sc.yaw_matrix(x, y, z, math.radians(yaw))


def earlier_site_frame(earlier: str | None, sites_dir: str | Path | None = None) -> np.ndarray | None:
    """T_world_site of the earlier campaign: its site file's ``simulation.site_frame`` (config/sites/<id>.yaml),
    the identity (None) without an earlier site."""
    if earlier is None:
        return None
    import yaml

    folder = Path(sites_dir) if sites_dir is not None else Path(__file__).resolve().parents[1] / "config" / "sites"
    file = folder / f"{earlier}.yaml"
    if not file.is_file():
        sc._fail("earlier", f"the earlier campaign's site file {file} was not found (its site frame is needed)")
    spec = (yaml.safe_load(file.read_text()) or {}).get("simulation", {}) or {}
    return site_frame(spec.get("site_frame"), f"{file}: simulation.site_frame")


def relative_frame(T_world_earlier: np.ndarray | None, T_world_site: np.ndarray | None) -> np.ndarray:
    """T_earlier_site = inv(T_world_site_earlier) @ T_world_site_this (None: the identity)."""
    a = np.eye(4) if T_world_earlier is None else T_world_earlier
    b = np.eye(4) if T_world_site is None else T_world_site
    return np.linalg.inv(a) @ b


# ---------------------------------------------------------------------------------------------------
# validation
def _room_index(scene, name, path):
    ids = [r["id"] for r in scene.rooms]
    if not isinstance(name, str) or name not in ids:
        sc._fail(path, f"no room {name!r}; expected one of: {', '.join(ids)}")
    k = ids.index(name)
    if scene.rooms[k]["outdoor"]:
        sc._fail(path, f"room {name!r} is outdoor: it has no walls")
    return k


def _wall_frame(room, side):
    """(normal into the room, u axis, the plane's coordinate, u span) of one wall face of a room."""
    (x0, x1), (y0, y1) = room["x"], room["y"]
    return {
        "south": (np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]), y0, (x0, x1)),
        "north": (np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]), y1, (x0, x1)),
        "west": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), x0, (y0, y1)),
        "east": (np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), x1, (y0, y1)),
    }[side]


def _wall_change(scene, ch, path, k):
    kind = ch["type"]
    room = scene.rooms[_room_index(scene, ch["wall"], f"{path}.wall")]
    side = sc._enum(ch["side"], f"{path}.side", SIDES)
    cu, cz = sc._vec(ch["centre"], 2, f"{path}.centre", "[u, z] (along the wall, height above the floor)")
    w, h = sc._vec(ch["size_m"], 2, f"{path}.size_m", "[width, height]")
    if min(w, h) <= 0:
        sc._fail(f"{path}.size_m", "expected positive sizes")
    n, e_u, plane, (a0, a1) = _wall_frame(room, side)
    if not (a0 + WALL_MARGIN_M <= cu - w / 2 and cu + w / 2 <= a1 - WALL_MARGIN_M):
        sc._fail(f"{path}.centre", f"the rectangle leaves the {side} wall of {room['id']!r} "
                                   f"(along it {a0:g} to {a1:g}, {WALL_MARGIN_M} m clear of the corners)")  # fmt: skip
    if not (WALL_MARGIN_M <= cz - h / 2 and cz + h / 2 <= room["height_m"] - WALL_MARGIN_M):
        sc._fail(f"{path}.centre", f"the rectangle leaves the wall's height (0 to {room['height_m']:g} m above the floor, {WALL_MARGIN_M} m clear)")
    centre = n * 0.0
    centre[np.argmax(np.abs(n))] = plane
    centre += e_u * cu
    centre[2] = room["floor_z"] + cz
    out = {
        "type": kind,
        "index": k,
        "wall": room["id"],
        "side": side,
        "centre": centre,
        "normal": n,
        "u_axis": e_u,
        "v_axis": np.array([0.0, 0.0, 1.0]),
        "size_m": (w, h),
        "plane": float(n @ centre),
    }
    if kind == "plaster_loss":
        out["depth_m"] = sc._num(ch["depth_m"], f"{path}.depth_m", positive=True)
        if out["depth_m"] > MAX_DEPTH_SHARE * room["wall_thickness_m"]:
            sc._fail(f"{path}.depth_m", f"expected at most {MAX_DEPTH_SHARE:g} of the wall's thickness ({room['wall_thickness_m']:g} m)")
    else:
        out["amplitude_m"] = sc._num(ch["amplitude_m"], f"{path}.amplitude_m", positive=True)
        if out["amplitude_m"] >= WALL_PROBE_M / 2:
            sc._fail(f"{path}.amplitude_m", f"expected less than {WALL_PROBE_M / 2:g} m")
    # The wall face must be plain over the rectangle and a margin around it (no opening, pilaster, niche,
    # marker, nothing in front): every probe ray from WALL_PROBE_M in front meets the face itself.
    face = _face_triangles(scene, room, out)
    uu, vv = _probe_grid(w, h)
    points = centre + uu[:, None] * e_u + vv[:, None] * out["v_axis"]
    hits = scene.cast(points + WALL_PROBE_M * n, np.broadcast_to(-n, points.shape))
    good = np.isin(hits.prim, face) & (np.abs(hits.t - WALL_PROBE_M) < 1e-6)
    if not good.all():
        bad = points[np.flatnonzero(~good)[0]]
        sc._fail(path, f"the {side} wall of {room['id']!r} is not a plain face around the rectangle (an opening, pilaster, niche, "
                       f"marker or object within {WALL_MARGIN_M} m of it or {WALL_PROBE_M} m in front, e.g. at {np.round(bad, 3).tolist()})")  # fmt: skip
    out["face"] = face
    return out


def _probe_grid(w, h):
    m = WALL_MARGIN_M
    us = np.linspace(-w / 2 - m, w / 2 + m, max(2, int(math.ceil((w + 2 * m) / WALL_PROBE_STEP_M)) + 1))
    vs = np.linspace(-h / 2 - m, h / 2 + m, max(2, int(math.ceil((h + 2 * m) / WALL_PROBE_STEP_M)) + 1))
    uu, vv = np.meshgrid(us, vs, indexing="ij")
    return uu.ravel(), vv.ravel()


def _face_triangles(scene, room, ch) -> np.ndarray:
    """The triangles of one room's wall face: its plane, its normal into the room, the room as owner."""
    k = [r["id"] for r in scene.rooms].index(room["id"])
    on = (
        (scene.owner == k)
        & (np.abs(scene.normals @ ch["normal"] - 1.0) < 1e-12)
        & (np.abs(scene._plane - ch["plane"]) < 1e-9)
    )
    return np.flatnonzero(on)


def _drum(scene, ch, path, k):
    cx, cy = sc._vec(ch["column"], 2, f"{path}.column", "[x, y]")
    z = sc._num(ch["from_z"], f"{path}.from_z")
    found = [(r, c) for r in scene._facts["room_specs"] for c in r["columns"] if math.hypot(c[0] - cx, c[1] - cy) < 1e-3]
    if len(found) != 1:
        sc._fail(f"{path}.column", f"no column of the scene at {[cx, cy]} (columns: {[list(c) for r in scene.rooms for c in r['columns']]})")
    room, (x, y) = found[0]
    k_room = scene._facts["room_specs"].index(room)
    tris = np.flatnonzero((scene.material == sc.MAT["column"]) & (scene.owner == k_room))
    verts = np.unique(scene.triangles[tris])
    near = verts[np.hypot(scene.vertices[verts, 0] - x, scene.vertices[verts, 1] - y) < sc.COLUMN_RADIUS_M + 1e-6]
    z0, z1 = scene.vertices[near, 2].min(), scene.vertices[near, 2].max()
    if not z0 + 0.1 <= z <= z1 - 0.1:
        sc._fail(f"{path}.from_z", f"expected a height inside the column ({z0 + 0.1:g} to {z1 - 0.1:g} m)")
    return {"type": "drum_gone", "index": k, "column": (x, y), "from_z": z, "top_z": float(z1), "bottom_z": float(z0), "vertices": near}


def _scaffold(scene, ch, path, k):
    x, y = sc._vec(ch["at"], 2, f"{path}.at", "[x, y]")
    w, d, h = sc._vec(ch["size_m"], 3, f"{path}.size_m", "[length, depth, height]")
    if min(w, d, h) <= 0.3:
        sc._fail(f"{path}.size_m", "expected sizes above 0.3 m")
    yaw = math.radians(sc._num(ch.get("yaw_deg", 0.0), f"{path}.yaw_deg"))
    T = sc.yaw_matrix(x, y, 0.0, yaw)
    hx, hy = _scaffold_half(w, d)
    corners = sc._transform(T, np.array([[sx * hx, sy * hy, 0.0] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]))
    rooms = [i for i, rm in enumerate(scene.rooms) if all(rm["x"][0] < p[0] < rm["x"][1] and rm["y"][0] < p[1] < rm["y"][1] for p in corners)]
    if not rooms:
        sc._fail(f"{path}.at", "the scaffold's footprint is not inside one room")
    room = scene.rooms[rooms[0]]
    edge = np.vstack([a + (b - a) * np.linspace(0, 1, 12)[:, None] for a, b in zip(corners, np.roll(corners, -1, axis=0))])
    inner = sc._transform(T, np.array([[u, v, 0.0] for u in np.linspace(-w / 2, w / 2, 7) for v in np.linspace(-d / 2, d / 2, 3)]))
    if not scene.is_free(np.vstack([edge, inner])[:, :2], clearance=SCAFFOLD_CLEARANCE_M).all():
        sc._fail(f"{path}.at", "the scaffold stands on a column, wall piece or object")
    fz = room["floor_z"]
    ceiling = min(sc._ceiling_z(scene._facts["room_specs"][rooms[0]], p[0], p[1]) for p in corners) if room["ceiling"] != "none" else math.inf
    if fz + h > ceiling - 0.05:
        sc._fail(f"{path}.size_m", f"the scaffold reaches the ceiling ({ceiling - fz:.2f} m above the floor)")
    T[2, 3] = fz
    corners[:, 2] = fz
    return {"type": "scaffold", "index": k, "T": T, "size_m": (w, d, h), "room": room["id"], "footprint": corners}


def _scaffold_half(w, d):
    """Half length and depth of a scaffold's footprint: the ledgers and transoms reach 0.1 m past the posts."""
    return w / 2 + 0.1 + TUBE_RADIUS_M, d / 2 + 0.1 + TUBE_RADIUS_M


def validate(scene, changes, path: str = "simulation.changes") -> list[dict]:
    """The changes of ``simulation.changes`` checked against the (earlier) scene, with their geometry."""
    out = []
    for k, ch in enumerate(sc._list(changes, path)):
        p = f"{path}[{k}]"
        if not isinstance(ch, dict):
            sc._fail(p, "expected a mapping")
        if "type" not in ch:
            sc._fail(f"{p}.type", "required key missing")
        kind = sc._enum(ch["type"], f"{p}.type", TYPES)
        required = [key for key in _KEYS[kind] if key != "yaw_deg"]
        sc._mapping(ch, p, _KEYS[kind], required)
        if kind in ("plaster_loss", "bulge"):
            out.append(_wall_change(scene, ch, p, k))
        elif kind == "drum_gone":
            out.append(_drum(scene, ch, p, k))
        else:
            out.append(_scaffold(scene, ch, p, k))
    walls = [c for c in out if c["type"] in ("plaster_loss", "bulge")]
    for i, a in enumerate(walls):
        for b in walls[:i]:
            if a["wall"] == b["wall"] and a["side"] == b["side"] and _overlap(a, b):
                sc._fail(f"{path}[{a['index']}]", f"overlaps change {b['index']} on the same wall")
    drums = [c["column"] for c in out if c["type"] == "drum_gone"]
    if len(drums) != len(set(drums)):
        sc._fail(path, "two drum_gone changes on one column")
    return out


def _overlap(a, b) -> bool:
    du = abs((a["centre"] - b["centre"]) @ a["u_axis"])
    dv = abs(a["centre"][2] - b["centre"][2])
    return du < (a["size_m"][0] + b["size_m"][0]) / 2 + WALL_MARGIN_M and dv < (a["size_m"][1] + b["size_m"][1]) / 2 + WALL_MARGIN_M


# ---------------------------------------------------------------------------------------------------
# the changed scene
def apply_changes(scene, changes, path: str = "simulation.changes"):
    """The later epoch: a new Scene with the changes of ``simulation.changes`` (validated here) applied to
    ``scene`` (the earlier epoch, unchanged). Its triangles 0..F-1 are the earlier scene's (a gone drum moves
    vertices only); the recesses and scaffolds are appended."""
    items = validate(scene, changes, path)
    vertices = scene.vertices.copy()
    mesh = sc._Mesh()
    params = list(scene._params)
    obst = {"rects": list(scene._obstacles["rects"]), "circles": list(scene._obstacles["circles"])}
    plan = {key: list(v) for key, v in scene._plan.items()}
    n0 = len(scene.triangles)
    for ch in items:
        if ch["type"] == "drum_gone":
            v = ch["vertices"]
            vertices[v[vertices[v, 2] > ch["from_z"]], 2] = ch["from_z"]  # the cut face: the old top cap, lowered
        elif ch["type"] == "plaster_loss":
            ch["recess"] = _add_recess(mesh, ch, n0, scene)
        elif ch["type"] == "scaffold":
            params.append({"kind": "scaffold"})
            ch["owner"] = len(params) - 1
            ch["tubes"], ch["planks"] = _add_scaffold(mesh, ch, ch["owner"])
            T = ch["T"]
            obst["rects"].append((T[0, 3], T[1, 3], *_scaffold_half(*ch["size_m"][:2]), T[0, 0], T[1, 0]))  # for is_free
            plan["objects"].append(ch["footprint"][:, :2].tolist())
    prepare_face_uv(scene, items)
    v, f, mat, own = mesh.arrays()
    facts = dict(scene._facts)
    hook = WallChanges([c for c in items if c["type"] in ("plaster_loss", "bulge")], n0 + len(f))
    later = scene.appended((v, f, mat, own), params, facts, obst, plan, hook, vertices=vertices)
    later.changes = items
    later.scaffold_owners = np.array([c["owner"] for c in items if c["type"] == "scaffold"], np.int64)
    return later


def _add_recess(mesh, ch, first, scene) -> dict:
    """The recess behind the face: its bottom at -depth and its four sides (u = -w/2, +w/2, v = -h/2, +h/2),
    mortar, owned by the wall's room, normals facing into the recess. Inside the wall slab, so Embree
    meets them only through the face (WallChanges carries those rays on)."""
    n, e_u, e_v, c = ch["normal"], ch["u_axis"], ch["v_axis"], ch["centre"]
    a, b = ch["size_m"][0] / 2, ch["size_m"][1] / 2
    depth = ch["depth_m"]
    own = int(scene.owner[ch["face"][0]])

    def quad(p00, p10, p11, p01, inward):
        v = np.array([p00, p10, p11, p01])
        f = np.array([[0, 1, 2], [0, 2, 3]])
        if np.cross(v[1] - v[0], v[2] - v[0]) @ inward < 0:
            f = f[:, [0, 2, 1]]
        start = first + sum(len(x) for x in mesh.f)
        mesh.add(v, f, sc.MAT["mortar"], own)
        return start

    P = lambda u, v, e: c + u * e_u + v * e_v - e * n  # noqa: E731  (e: depth behind the face)
    bottom = quad(P(-a, -b, depth), P(a, -b, depth), P(a, b, depth), P(-a, b, depth), n)
    sides = [
        quad(P(-a, -b, 0), P(-a, b, 0), P(-a, b, depth), P(-a, -b, depth), e_u),  # u = -a, facing +u
        quad(P(a, -b, 0), P(a, b, 0), P(a, b, depth), P(a, -b, depth), -e_u),
        quad(P(-a, -b, 0), P(a, -b, 0), P(a, -b, depth), P(-a, -b, depth), e_v),
        quad(P(-a, b, 0), P(a, b, 0), P(a, b, depth), P(-a, b, depth), -e_v),
    ]
    return {"bottom": bottom, "sides": sides}


def _add_scaffold(mesh, ch, own):
    """Posts at the corners (and every SCAFFOLD_BAY_M along), ledgers along both long faces and transoms
    across at each lift, a diagonal brace on each long face, and a deck of two planks on the transoms of the
    second highest lift. Local frame: x along the length, y across, z up from the floor."""
    w, d, h = ch["size_m"]
    T = ch["T"]
    r = TUBE_RADIUS_M
    xs = np.linspace(-w / 2, w / 2, int(math.ceil(w / SCAFFOLD_BAY_M)) + 1)
    levels = np.linspace(0.15, h - 0.05, max(2, int(math.ceil((h - 0.2) / SCAFFOLD_LIFT_M)) + 1))
    tubes = []
    for x in xs:
        for y in (-d / 2, d / 2):
            tubes.append(([x, y, 0.002], [x, y, h]))  # 2 mm above the floor: no face coincident with it
    for z in levels:
        for y in (-d / 2, d / 2):
            tubes.append(([xs[0] - 0.1, y, z], [xs[-1] + 0.1, y, z]))  # ledgers past the posts, as clamped
        for x in xs:
            tubes.append(([x, -d / 2 - 0.1, z + TRANSOM_RISE_M], [x, d / 2 + 0.1, z + TRANSOM_RISE_M]))
    for y in (-d / 2 - 2 * r, d / 2 + 2 * r):  # braces outside the posts
        tubes.append(([xs[0], y, levels[0]], [xs[1], y, levels[-1]]))
    tubes = [(sc._transform(T, np.array([p0]))[0], sc._transform(T, np.array([p1]))[0]) for p0, p1 in tubes]
    for p0, p1 in tubes:
        v, f = sc._cylinder(p0, p1, r, TUBE_SEGMENTS)
        mesh.add(v, f, sc.MAT["metal"], own)
    deck = levels[-2] + TRANSOM_RISE_M + r  # the planks lie on the transoms
    half_w = d / 2 - r - 0.03
    planks = []
    for y0, y1 in ((-half_w, -0.01), (0.01, half_w)):
        lo, hi = np.array([xs[0] + r + 0.01, y0, deck]), np.array([xs[-1] - r - 0.01, y1, deck + PLANK_THICKNESS_M])
        mesh.oriented_box(T, lo, hi, sc.MAT["wood"], own)
        planks.append({"centre": sc._transform(T, ((lo + hi) / 2)[None])[0], "axes": T[:3, :3].T.copy(), "half_size_m": ((hi - lo) / 2).tolist()})
    return tubes, planks


class WallChanges:
    """The scene's hook for the wall changes: Scene.cast and Scene.cast_grid pass their hits through
    ``correct`` (in place). Idempotent (a hit is recomputed from its ray alone), so a ray cast twice, or
    cast and then decided again in cast_grid, gets the same bits."""

    def __init__(self, walls: list[dict], n_triangles: int):
        self.walls = walls
        # per triangle: which wall change's face it is (-1 none); one entry more for prim -1
        self.face_of = np.full(n_triangles + 1, -1, np.int64)
        for j, ch in enumerate(walls):
            self.face_of[ch["face"]] = j

    def _face(self, prim):
        # triangles added later (calibration boards: Scene.with_objects) are no wall face
        return np.where(prim < len(self.face_of) - 1, self.face_of[np.minimum(prim, len(self.face_of) - 1)], -1)

    def correct(self, o, d, t, prim, normal) -> None:
        if not len(t):
            return
        face = self._face(prim)
        for j, ch in enumerate(self.walls):
            if ch["type"] == "plaster_loss":
                sel = np.flatnonzero(face == j)
                if len(sel):
                    _recess_hits(ch, o, d, t, prim, normal, sel)
            else:
                _bulge_hits(ch, o, d, t, prim, normal, face == j)


def _rows(a, sel):
    return a[0] if a.strides[0] == 0 else a[sel]  # one origin for every ray: a broadcast view


def _recess_hits(ch, o, d, t, prim, normal, sel) -> None:
    """Rays whose first hit is the face: those crossing it inside the rectangle go on to the recess."""
    n, e_u, e_v, c = ch["normal"], ch["u_axis"], ch["v_axis"], ch["centre"]
    a, b = ch["size_m"][0] / 2, ch["size_m"][1] / 2
    O, D = _rows(o, sel), d[sel]
    nd = D @ n
    h0 = (O - c) @ n if O.ndim == 2 else np.full(len(sel), (O - c) @ n)
    ok = nd < -1e-7  # grazing rays keep Embree's range (as Scene._refine does)
    with np.errstate(divide="ignore", invalid="ignore"):
        tp = -h0 / nd
        q = (O - c) + tp[:, None] * D
        pu, pv = q @ e_u, q @ e_v
        inside = ok & (np.abs(pu) < a) & (np.abs(pv) < b)
        tb = (-ch["depth_m"] - h0) / nd
        qb = (O - c) + tb[:, None] * D
        bu, bv = qb @ e_u, qb @ e_v
    sel, tp, tb, pu, pv, bu, bv = (x[inside] for x in (sel, tp, tb, pu, pv, bu, bv))
    if not len(sel):
        return
    floor = (np.abs(bu) <= a) & (np.abs(bv) <= b)
    # the bottom, or the first side the ray reaches on its way down (where it leaves the rectangle)
    s = np.ones(len(sel))
    side = np.full(len(sel), -1)
    for k, (p, q_, lim) in enumerate(((pu, bu, -a), (pu, bu, a), (pv, bv, -b), (pv, bv, b))):
        with np.errstate(divide="ignore", invalid="ignore"):
            sk = (lim - p) / (q_ - p)
        crosses = ~floor & ((q_ < lim) if lim < 0 else (q_ > lim)) & (sk < s)
        s = np.where(crosses, sk, s)
        side = np.where(crosses, k, side)
    t[sel] = np.where(floor, tb, tp + s * (tb - tp))
    rec = ch["recess"]
    # the bottom quad's two triangles split along its (-a, -b)-(a, b) diagonal: which one holds the point
    lower = (bv + b) * (2 * a) <= (bu + a) * (2 * b)
    prim[sel] = np.where(floor, rec["bottom"] + np.where(lower, 0, 1), np.take(rec["sides"], np.maximum(side, 0)))
    inward = np.array([e_u, -e_u, e_v, -e_v])
    normal[sel] = np.where(floor[:, None], n, inward[np.maximum(side, 0)])


def _bulge_f(ch, u, v):
    """d(u, v) / A and its partial derivatives (zero outside the rectangle)."""
    w, h = ch["size_m"]
    inside = (np.abs(u) < w / 2) & (np.abs(v) < h / 2)
    cu, su = np.cos(np.pi * u / w), np.sin(np.pi * u / w)
    cv, sv = np.cos(np.pi * v / h), np.sin(np.pi * v / h)
    f = np.where(inside, cu * cu * cv * cv, 0.0)
    fu = np.where(inside, -2 * np.pi / w * cu * su * cv * cv, 0.0)
    fv = np.where(inside, -2 * np.pi / h * cv * sv * cu * cu, 0.0)
    return f, fu, fv


def bulge_displacement(ch, u, v) -> np.ndarray:
    """d(u, v) of a bulge (metres), u and v from its centre along its axes."""
    return ch["amplitude_m"] * _bulge_f(ch, np.asarray(u, float), np.asarray(v, float))[0]


def _bulge_hits(ch, o, d, t, prim, normal, on_face) -> None:
    """Every ray that passes over the rectangle within A of the wall, before its current hit, is
    intersected with the displaced surface: g(t) = height above the wall - d(u, v) changes sign."""
    n, e_u, e_v, c = ch["normal"], ch["u_axis"], ch["v_axis"], ch["centre"]
    A = ch["amplitude_m"]
    a, b = ch["size_m"][0] / 2, ch["size_m"][1] / 2
    nd = d @ n
    one = o.strides[0] == 0
    oc = (o[0] - c) if one else (o - c)
    h0 = oc @ n
    u0, v0 = oc @ e_u, oc @ e_v
    du, dv = d @ e_u, d @ e_v
    cand = nd < -1e-7
    with np.errstate(divide="ignore", invalid="ignore"):
        t_in = (A - h0) / nd  # where the ray comes within A of the wall
        t_plane = -h0 / nd
        lo, hi = np.maximum(t_in, 0.0), t_plane
        for p0, dp, lim in ((u0, du, a), (v0, dv, b)):
            ta, tb = (-lim - p0) / dp, (lim - p0) / dp
            par = np.abs(dp) < 1e-15
            inside_par = np.abs(p0) < lim
            lo = np.maximum(lo, np.where(par, np.where(inside_par, -np.inf, np.inf), np.minimum(ta, tb)))
            hi = np.minimum(hi, np.where(par, np.where(inside_par, np.inf, -np.inf), np.maximum(ta, tb)))
    # the wall face's own hits may move; any other hit only when the bulge is before it
    cand &= (lo < hi) & (lo < np.where(on_face, np.inf, t))
    idx = np.flatnonzero(cand)
    for s in range(0, len(idx), _RAY_CHUNK):
        sel = idx[s : s + _RAY_CHUNK]
        _bulge_roots(ch, sel, lo[sel], hi[sel], h0 if one else h0[sel], nd[sel], u0 if one else u0[sel], v0 if one else v0[sel],
                     du[sel], dv[sel], d[sel], t, prim, normal, on_face[sel])  # fmt: skip


def _bulge_roots(ch, sel, lo, hi, h0, nd, u0, v0, du, dv, D, t, prim, normal, on_face) -> None:
    A = ch["amplitude_m"]

    def g(tt):
        f, fu, fv = _bulge_f(ch, u0 + tt * du, v0 + tt * dv)
        return h0 + tt * nd - A * f, nd - A * (fu * du + fv * dv)

    k = np.arange(BULGE_SAMPLES + 1) / BULGE_SAMPLES
    ts = lo[:, None] + (hi - lo)[:, None] * k[None, :]
    u0_, v0_, h0_ = (np.reshape(x, (-1, 1)) if np.ndim(x) else x for x in (u0, v0, h0))
    f, _, _ = _bulge_f(ch, u0_ + ts * du[:, None], v0_ + ts * dv[:, None])
    gs = h0_ + ts * nd[:, None] - A * f
    below = gs[:, 1:] <= 0
    first = np.argmax(below, axis=1)
    found = below[np.arange(len(sel)), first]
    if not found.any():
        return
    rows = np.flatnonzero(found)
    a_ = ts[rows, first[rows]]
    b_ = ts[rows, first[rows] + 1]
    sub = lambda x: x[rows] if np.ndim(x) else x  # noqa: E731
    h0, nd, u0, v0, du, dv = (sub(x) for x in (h0, nd, u0, v0, du, dv))
    # safeguarded Newton in the bracket [a_, b_] (g(a_) > 0 >= g(b_))
    x = 0.5 * (a_ + b_)
    for _ in range(60):
        f, fu, fv = _bulge_f(ch, u0 + x * du, v0 + x * dv)
        gx = h0 + x * nd - A * f
        dg = nd - A * (fu * du + fv * dv)
        a_ = np.where(gx > 0, x, a_)
        b_ = np.where(gx > 0, b_, x)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = x - gx / dg
        bad = ~((step > a_) & (step < b_))
        new = np.where(bad, 0.5 * (a_ + b_), step)
        done = np.abs(new - x) <= 1e-15 * np.maximum(np.abs(x), 1.0)
        x = new
        if done.all():
            break
    sel = sel[rows]
    t[sel] = x
    u, v = u0 + x * du, v0 + x * dv
    f, fu, fv = _bulge_f(ch, u, v)
    nrm = ch["normal"][None, :] - A * (fu[:, None] * ch["u_axis"] + fv[:, None] * ch["v_axis"])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    normal[sel] = nrm
    # a hit that was not on the face (a grazing ray that went on to a pilaster, say) gets the face triangle
    # under its point, as a hit on the intact wall there would
    other = ~on_face[rows]
    if other.any():
        prim[sel[other]] = _face_under(ch, u[other], v[other])


def _face_under(ch, u, v) -> np.ndarray:
    """The face triangle under points of the rectangle, given by (u, v) from its centre."""
    tri = ch["face_uv"]
    out = np.full(len(u), ch["face"][0], np.int64)
    for j, (p0, p1, p2) in enumerate(tri):
        e = [(p1, p0), (p2, p1), (p0, p2)]
        s = [(q0[0] - r0[0]) * (v - r0[1]) - (q0[1] - r0[1]) * (u - r0[0]) for q0, r0 in e]
        inside = ((s[0] >= 0) & (s[1] >= 0) & (s[2] >= 0)) | ((s[0] <= 0) & (s[1] <= 0) & (s[2] <= 0))
        out = np.where(inside, ch["face"][j], out)
    return out


def prepare_face_uv(scene, items) -> None:
    """Each bulge's face triangles in its (u, v) coordinates (for _face_under)."""
    for ch in items:
        if ch["type"] == "bulge":
            tri = scene.vertices[scene.triangles[ch["face"]]] - ch["centre"]
            ch["face_uv"] = np.stack([tri @ ch["u_axis"], tri @ ch["v_axis"]], axis=-1)


# ---------------------------------------------------------------------------------------------------
# truth
def point_truth(scene, points, prim) -> tuple[np.ndarray, np.ndarray]:
    """(change_m float32, kind uint8) at surface points of ``scene`` (a changed scene) hit on ``prim``."""
    p = np.asarray(points, float).reshape(-1, 3)
    prim = np.asarray(prim, np.int64)
    change = np.zeros(len(p), np.float64)
    kind = np.zeros(len(p), np.uint8)
    valid = prim >= 0
    for ch in scene.changes:
        if ch["type"] == "plaster_loss":
            rec = ch["recess"]
            ids = np.concatenate([[rec["bottom"], rec["bottom"] + 1], np.ravel([[s, s + 1] for s in rec["sides"]])])
            on = valid & np.isin(prim, ids)
            change[on] = (p[on] - ch["centre"]) @ ch["normal"]
            kind[on] = KIND["plaster_loss"]
        elif ch["type"] == "bulge":
            q = p - ch["centre"]
            u, v = q @ ch["u_axis"], q @ ch["v_axis"]
            w, h = ch["size_m"]
            on = valid & np.isin(prim, ch["face"]) & (np.abs(u) < w / 2) & (np.abs(v) < h / 2)
            change[on] = bulge_displacement(ch, u[on], v[on])
            kind[on] = KIND["bulge"]
    if len(scene.scaffold_owners):
        on = valid & np.isin(scene.owner[np.maximum(prim, 0)], scene.scaffold_owners)
        change[on] = np.nan
        kind[on] = KIND["scaffold"]
    return change.astype(np.float32), kind


FORMULAS = {
    "plaster_loss": "change_m = -depth_m where |u| < w/2 and |v| < h/2 (the recess's bottom; on its rim, the 4 sides "
                    "depth_m deep, the point's depth (p - centre) . normal), else 0; u = (p - centre) . u_axis, "
                    "v = (p - centre) . v_axis",
    "bulge": "change_m = amplitude_m * cos(pi u / w)^2 * cos(pi v / h)^2 where |u| < w/2 and |v| < h/2, else 0; "
             "u = (p - centre) . u_axis, v = (p - centre) . v_axis (p on the earlier surface)",
    "drum_gone": "the column's cylinder (radius_m, facets) between axis_from and axis_to is gone; points there in the "
                 "earlier epoch have no counterpart",
    "scaffold": "new: tubes (segments p0-p1, tube_radius_m) and planks (boxes: centre, axes as rows, half_size_m); "
                "change_m NaN on them",
}  # fmt: skip


def describe(items, frames: dict[str, np.ndarray]) -> list[dict]:
    """Every change analytically, its geometry in each of ``frames`` (name -> T_frame_world)."""
    out = []
    for ch in items:
        kind = ch["type"]
        entry = {"index": ch["index"], "type": kind, "formula": FORMULAS[kind]}
        if kind in ("plaster_loss", "bulge"):
            entry.update(kind=KIND[kind], wall=ch["wall"], side=ch["side"], size_m=list(ch["size_m"]))
            entry.update({"depth_m": ch["depth_m"]} if kind == "plaster_loss" else {"amplitude_m": ch["amplitude_m"]})
            points = {"centre": ch["centre"]}
            vectors = {"normal": ch["normal"], "u_axis": ch["u_axis"], "v_axis": ch["v_axis"]}
        elif kind == "drum_gone":
            x, y = ch["column"]
            entry.update(radius_m=sc.COLUMN_RADIUS_M, facets=sc.CYLINDER_SEGMENTS, z_gone_m=[ch["from_z"], ch["top_z"]])
            points = {"axis_from": np.array([x, y, ch["from_z"]]), "axis_to": np.array([x, y, ch["top_z"]])}
            vectors = {}
        else:
            entry.update(kind=KIND["scaffold"], room=ch["room"], size_m=list(ch["size_m"]), tube_radius_m=TUBE_RADIUS_M)
            points, vectors = {}, {}
        for name, T in frames.items():
            R, tr = T[:3, :3], T[:3, 3]
            geo = {k: (R @ v + tr).tolist() for k, v in points.items()} | {k: (R @ v).tolist() for k, v in vectors.items()}
            if kind == "scaffold":
                geo["tubes"] = [[(R @ p0 + tr).tolist(), (R @ p1 + tr).tolist()] for p0, p1 in ch["tubes"]]
                geo["planks"] = [{"centre": (R @ pl["centre"] + tr).tolist(), "axes": (pl["axes"] @ R.T).tolist(), "half_size_m": pl["half_size_m"]}
                                 for pl in ch["planks"]]  # fmt: skip
                geo["footprint"] = (ch["footprint"] @ R.T + tr).tolist()
            entry[name] = geo
        out.append(entry)
    return out
