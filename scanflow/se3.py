"""SE(3) helpers. A pose ``T_a_b`` maps frame b to frame a: ``p_a = T_a_b @ p_b`` (CONTRACT.md)."""

from __future__ import annotations

import numpy as np


def _rotation():
    """SciPy's Rotation, imported on first use: scipy.spatial costs 0.4-0.9 s per job that never needs it."""
    from scipy.spatial.transform import Rotation

    return Rotation

RIGID_TOL = 1e-6


def make(R: np.ndarray, t) -> np.ndarray:
    """4x4 homogeneous matrix from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform without a general matrix inverse: (R, t) -> (R^T, -R^T t)."""
    R = T[:3, :3]
    return make(R.T, -R.T @ T[:3, 3])


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply T to an (N, 3) array."""
    return points @ T[:3, :3].T + T[:3, 3]


def is_rigid(T: np.ndarray, tol: float = RIGID_TOL) -> bool:
    """True when T is a finite 4x4 with a proper rotation (R R^T = I, det R = +1) and a last row 0 0 0 1."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R @ R.T, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0, 0, 0, 1], atol=tol)
    )


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix in radians, robust near 0 and pi."""
    return float(_rotation().from_matrix(R).magnitude())


def from_quaternion_wxyz(q, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Pose from a unit quaternion (w, x, y, z), the order E57 uses, and a translation."""
    w, x, y, z = (float(v) for v in q)
    return make(_rotation().from_quat([x, y, z, w]).as_matrix(), t)


def to_quaternion_wxyz(T: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation of T, with w >= 0."""
    x, y, z, w = _rotation().from_matrix(T[:3, :3]).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def from_axis_angle(axis, angle_rad: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Pose rotating by ``angle_rad`` about ``axis`` (right hand rule), then translating by t."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return make(_rotation().from_rotvec(axis * angle_rad).as_matrix(), t)


def relative_to(T_ref: np.ndarray, T: np.ndarray) -> np.ndarray:
    """E = inv(T_ref) T: a pose expressed relative to the reference scan (CONTRACT.md, pose errors)."""
    return inverse(T_ref) @ T


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation distance (m) and rotation angle (rad) between two poses of the same scan."""
    D = inverse(T_true) @ T_est
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), rotation_angle(D[:3, :3])


def mean_rotation_chordal(rotations) -> np.ndarray:
    """Chordal L2 mean of rotation matrices: the projection of their arithmetic mean onto SO(3)."""
    M = np.mean(np.asarray(rotations, dtype=float), axis=0)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def to_rows(T: np.ndarray) -> list[list[float]]:
    """Row-major nested list (the form of every pose file, CONTRACT.md)."""
    return [[float(v) for v in row] for row in np.asarray(T, dtype=float)]


def from_rows(rows, *, where: str = "pose") -> np.ndarray:
    """4x4 array from a row-major nested list; raises ValueError naming ``where`` when not rigid."""
    T = np.asarray(rows, dtype=float)
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1]])
    if not is_rigid(T, tol=1e-5):
        raise ValueError(f"{where} is not a rigid 4x4 transform (proper rotation, last row 0 0 0 1)")
    return T


# -- vectorised SO(3)/SE(3) helpers for the pose-graph optimiser (scanflow.posegraph) -------------------
# Perturbations act on the right: T <- T @ make(so3_exp(phi), rho), the increment ordered [rho; phi]
# (translation first, as g2o's information matrices).

_SMALL_ANGLE = 1e-4  # below this the closed forms lose digits and the Taylor series take over


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x for (3,) or (N, 3): the matrix with [v]x u = v x u; shape (3, 3) or (N, 3, 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def plane_jacobian(q: np.ndarray, normals: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rows d(n . p) / d(xi) for p = T Exp(xi) q: how a point q (frame f) moves along a normal n (T's target
    frame) when T, of rotation R, is perturbed on the right by xi = [omega, v] (rotation first, in f):
    [q x m, m] with m = R^T n. (N, 3) q and normals -> (N, 6)."""
    m = np.asarray(normals, dtype=float) @ np.asarray(R, dtype=float)
    return np.hstack([np.cross(q, m), m])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors (axis times angle, rad): (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    return _rotation().from_rotvec(phi.reshape(-1, 3)).as_matrix().reshape(phi.shape[:-1] + (3, 3))


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (angle in [0, pi]) of rotation matrices: (3, 3) -> (3,), (N, 3, 3) -> (N, 3)."""
    R = np.asarray(R, dtype=float)
    return _rotation().from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def so3_right_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """Jr^-1(phi), with Log(Exp(phi) Exp(d)) = phi + Jr^-1(phi) d + O(d^2); shapes as :func:`skew`.

    Jr^-1 = I + [phi]x / 2 + (1 / theta^2 - (1 + cos theta) / (2 theta sin theta)) [phi]x^2.
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < _SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0 + theta**2 / 720.0, 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t)))
    S = skew(phi)
    return np.eye(3) + 0.5 * S + c[..., None, None] * (S @ S)


def compose_right(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """T @ make(so3_exp(phi), rho) for poses (N, 4, 4) or (4, 4) and increments [rho; phi] (N, 6) or (6,)."""
    T = np.asarray(T, dtype=float)
    delta = np.asarray(delta, dtype=float)
    D = np.zeros(delta.shape[:-1] + (4, 4))
    D[..., :3, :3] = so3_exp(delta[..., 3:])
    D[..., :3, 3] = delta[..., :3]
    D[..., 3, 3] = 1.0
    return T @ D


def inverse_many(T: np.ndarray) -> np.ndarray:
    """Inverses of rigid transforms (N, 4, 4) without general matrix inverses."""
    T = np.asarray(T, dtype=float)
    Ri = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Ri
    out[..., :3, 3] = -(Ri @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


SNAP_STEP = 1e-10  # metres and rotation-matrix units: 1000 times Open3D's run-to-run noise, far below any scan's


def snap(T: np.ndarray, step: float = SNAP_STEP) -> np.ndarray:
    """``T`` rounded to ``step`` and made exactly rigid again (deterministic SVD of the rounded rotation).

    Open3D's ICP is not bit-reproducible: its parallel reductions give transforms that differ by ~1e-15
    between two calls on the same input, even single-threaded. Snapping its result makes two runs
    write the same bytes (unless an entry sits within 1e-15 of a rounding boundary: about one in 10^5)."""
    T = np.asarray(T, dtype=float)
    R = np.round(T[:3, :3] / step) * step
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return make(R, np.round(T[:3, 3] / step) * step)
