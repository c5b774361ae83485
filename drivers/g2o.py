"""Reader and writer of g2o's 3D pose-graph text format (VERTEX_SE3:QUAT, EDGE_SE3:QUAT, FIX).

    VERTEX_SE3:QUAT id x y z qx qy qz qw
    EDGE_SE3:QUAT i j x y z qx qy qz qw I11 I12 .. I16 I22 .. I66   (21 entries, the upper triangle row by row)
    FIX id [id ...]                                                 (vertices held fixed)

A vertex is the pose T_world_vertex; an edge i j is the measured pose of j in i's frame, inv(T_i) T_j; its
information matrix is ordered [x y z, rotation] (translation first), the order of scanflow.posegraph.
Anything else (an unknown tag, a wrong count, a quaternion that is not unit, an edge to a vertex that is
not in the file, an information matrix that is not positive definite) is refused with the line number.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanflow import se3
from scanflow.errors import DriverError
from scanflow.files import atomic_path
from scanflow.posegraph import PoseGraph


def _rotation():
    """SciPy's Rotation, imported on first use: scipy.spatial costs 0.4-0.9 s per job that never needs it."""
    from scipy.spatial.transform import Rotation

    return Rotation

VERTEX, EDGE, FIX = "VERTEX_SE3:QUAT", "EDGE_SE3:QUAT", "FIX"
QUATERNION_TOL = 1e-3  # files print 6-9 digits: a larger error is a mangled line, not rounding
_UPPER = np.triu_indices(6)


def read(path: str | Path) -> PoseGraph:
    """Read a g2o file as a PoseGraph whose ids are the file's integer vertex ids, in file order."""
    path = Path(path)
    try:
        text = path.read_text(encoding="latin-1")
    except FileNotFoundError:
        raise DriverError(path, None, "file not found") from None
    ids, poses, vertex_line = [], [], {}
    pairs, meas, infos, edge_lines, fixed = [], [], [], [], []
    for number, raw in enumerate(text.splitlines(), 1):
        tokens = raw.split("#", 1)[0].split()
        if not tokens:
            continue
        where, tag = f"line {number}", tokens[0]
        if tag == VERTEX:
            values = _numbers(path, where, tokens, 8, "VERTEX_SE3:QUAT id x y z qx qy qz qw")
            vid = _vertex_id(path, where, tokens[1])
            if vid in vertex_line:
                raise DriverError(path, where, f"vertex {vid} is already defined on line {vertex_line[vid]}")
            vertex_line[vid] = number
            ids.append(vid)
            poses.append(_pose(path, where, values[1:]))
        elif tag == EDGE:
            values = _numbers(path, where, tokens, 30, "EDGE_SE3:QUAT i j x y z qx qy qz qw + 21 information entries")
            pairs.append((_vertex_id(path, where, tokens[1]), _vertex_id(path, where, tokens[2])))
            meas.append(_pose(path, where, values[2:9]))
            info = np.zeros((6, 6))
            info[_UPPER] = values[9:]
            infos.append(info + np.triu(info, 1).T)
            edge_lines.append(number)
        elif tag == FIX:
            if len(tokens) < 2:
                raise DriverError(path, where, "FIX names no vertex")
            fixed.extend((_vertex_id(path, where, t), number) for t in tokens[1:])
        else:
            raise DriverError(path, where, f"unknown tag {tag!r}: expected {VERTEX}, {EDGE} or {FIX}")
    if not ids:
        raise DriverError(path, None, f"no {VERTEX} lines: the file holds no pose graph")
    for (a, b), number in zip(pairs, edge_lines):
        for v in (a, b):
            if v not in vertex_line:
                raise DriverError(path, f"line {number}",
                                  f"the edge {a} -> {b} names vertex {v}, which the file does not define")
    for v, number in fixed:
        if v not in vertex_line:
            raise DriverError(path, f"line {number}", f"FIX names vertex {v}, which the file does not define")
    infos = np.array(infos).reshape(-1, 6, 6)
    if len(infos):
        bad = np.flatnonzero(np.linalg.eigvalsh(infos)[:, 0] <= 0)
        if len(bad):
            k = bad[0]
            raise DriverError(path, f"line {edge_lines[k]}", "the information matrix is not positive definite")
    index = {v: k for k, v in enumerate(ids)}
    edges = np.array([(index[a], index[b]) for a, b in pairs], dtype=np.int64).reshape(-1, 2)
    return PoseGraph(ids, np.array(poses), edges, np.array(meas).reshape(-1, 4, 4), infos,
                     fixed=list(dict.fromkeys(v for v, _ in fixed)))


def write(path: str | Path, graph: PoseGraph, poses: np.ndarray | None = None) -> None:
    """Write ``graph`` (with ``poses`` instead of its own, if given) in the format :func:`read` takes."""
    poses = graph.poses if poses is None else np.asarray(poses, dtype=float)
    lines = [f"{VERTEX} {vid} " + " ".join(_fmt(v) for v in _pose_values(T)) for vid, T in zip(graph.ids, poses)]
    for (i, j), Z, info in zip(graph.edges, graph.measurements, graph.information):
        values = np.concatenate([_pose_values(Z), info[_UPPER]])
        lines.append(f"{EDGE} {graph.ids[i]} {graph.ids[j]} " + " ".join(_fmt(v) for v in values))
    if graph.fixed:
        lines.append(f"{FIX} " + " ".join(str(v) for v in graph.fixed))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def _numbers(path: Path, where: str, tokens: list[str], n: int, form: str) -> np.ndarray:
    if len(tokens) != n + 1:
        raise DriverError(path, where, f"expected '{form}' ({n} values), found {len(tokens) - 1}")
    try:
        values = np.array(tokens[1:], dtype=np.float64)
    except ValueError:
        raise DriverError(path, where, f"a value is not a number: {' '.join(tokens)!r}") from None
    if not np.isfinite(values).all():
        raise DriverError(path, where, "a value is not finite")
    return values


def _vertex_id(path: Path, where: str, token: str) -> int:
    try:
        value = int(token)
    except ValueError:
        raise DriverError(path, where, f"vertex id {token!r} is not a whole number") from None
    if value < 0:
        raise DriverError(path, where, f"vertex id {value} is negative")
    return value


def _pose(path: Path, where: str, values: np.ndarray) -> np.ndarray:
    t, q = values[:3], values[3:7]
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_TOL:
        raise DriverError(path, where, f"quaternion (qx qy qz qw) = {q.tolist()} is not unit (norm {norm:.6g})")
    return se3.make(_rotation().from_quat(q / norm).as_matrix(), t)  # scipy's order (x, y, z, w) is g2o's


def _pose_values(T: np.ndarray) -> np.ndarray:
    q = _rotation().from_matrix(T[:3, :3]).as_quat()
    return np.concatenate([T[:3, 3], q if q[3] >= 0 else -q])


def _fmt(v: float) -> str:
    return f"{float(v):.12g}"
