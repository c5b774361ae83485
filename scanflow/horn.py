"""Closed-form absolute orientation: Horn's quaternion method (Horn 1987, JOSA A 4(4) 629-642).

``horn(P, Q, weights)`` returns the rigid T minimising sum_i w_i |T p_i - q_i|^2, so that T @ P ~= Q:
with P in frame b and Q in frame a it is ``T_a_b`` (CONTRACT.md). The rotation is the unit quaternion
that maximises q^T N q, the eigenvector of the largest eigenvalue of Horn's symmetric 4x4 matrix N
(his eq. 35) built from the weighted cross-covariance of the centred points; the translation then
maps the weighted centroid of P onto that of Q (his section 2.C). :func:`horn_batch` does the same for
many point sets at once (one ``np.linalg.eigh`` over a stack of N matrices), which is what the
FBR RANSAC runs over thousands of triangles.
"""

from __future__ import annotations

import numpy as np


def horn(P, Q, weights=None) -> np.ndarray:
    """Rigid 4x4 T with T @ p_i ~= q_i in the weighted least-squares sense.

    ``P``, ``Q``: (n, 3) corresponding points, n >= 3 not all collinear for a unique rotation.
    ``weights``: (n,) non-negative, not all zero (None: all 1).
    """
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise ValueError(f"horn: expected two (n, 3) arrays of the same shape, got {P.shape} and {Q.shape}")
    if P.shape[0] < 3:
        raise ValueError(f"horn: needs at least 3 point pairs, got {P.shape[0]}")
    if weights is not None:
        weights = np.asarray(weights, dtype=float)
        if weights.shape != (P.shape[0],) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError(f"horn: weights must be {P.shape[0]} finite non-negative numbers")
        if weights.sum() <= 0:
            raise ValueError("horn: the weights sum to zero")
        weights = weights[None]
    return horn_batch(P[None], Q[None], weights)[0]


def horn_batch(P, Q, weights=None) -> np.ndarray:
    """(B, 4, 4) transforms for B point sets: ``P``, ``Q`` (B, n, 3); ``weights`` (B, n), (n,) or None.

    No input checks (the caller filters degenerate sets, e.g. collinear triangles): a set without a
    unique rotation still gets a proper rigid transform, just not a meaningful one.
    """
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    B, n, _ = P.shape
    if weights is None:
        w = np.full((B, n), 1.0 / n)
    else:
        w = np.broadcast_to(np.asarray(weights, dtype=float), (B, n))
        w = w / w.sum(axis=1, keepdims=True)
    cp = np.einsum("bn,bnk->bk", w, P)
    cq = np.einsum("bn,bnk->bk", w, Q)
    # S[b, i, j] = sum_n w (p_i - cp_i)(q_j - cq_j): Horn's S_xx, S_xy, ... (eq. 33)
    S = np.einsum("bn,bni,bnj->bij", w, P - cp[:, None], Q - cq[:, None])
    Sxx, Sxy, Sxz = S[:, 0, 0], S[:, 0, 1], S[:, 0, 2]
    Syx, Syy, Syz = S[:, 1, 0], S[:, 1, 1], S[:, 1, 2]
    Szx, Szy, Szz = S[:, 2, 0], S[:, 2, 1], S[:, 2, 2]
    N = np.empty((B, 4, 4))
    N[:, 0, 0] = Sxx + Syy + Szz
    N[:, 0, 1] = N[:, 1, 0] = Syz - Szy
    N[:, 0, 2] = N[:, 2, 0] = Szx - Sxz
    N[:, 0, 3] = N[:, 3, 0] = Sxy - Syx
    N[:, 1, 1] = Sxx - Syy - Szz
    N[:, 1, 2] = N[:, 2, 1] = Sxy + Syx
    N[:, 1, 3] = N[:, 3, 1] = Szx + Sxz
    N[:, 2, 2] = -Sxx + Syy - Szz
    N[:, 2, 3] = N[:, 3, 2] = Syz + Szy
    N[:, 3, 3] = -Sxx - Syy + Szz
    _, vectors = np.linalg.eigh(N)  # eigenvalues ascending: the last column maximises q^T N q
    q = vectors[:, :, 3]
    T = np.zeros((B, 4, 4))
    T[:, :3, :3] = quaternion_matrix(q)
    T[:, :3, 3] = cq - np.einsum("bij,bj->bi", T[:, :3, :3], cp)
    T[:, 3, 3] = 1.0
    return T


def quaternion_matrix(q) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) quaternions (w, x, y, z), normalised here."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = w * w + x * x - y * y - z * z
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (y * x + w * z)
    R[..., 1, 1] = w * w - x * x + y * y - z * z
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (z * x - w * y)
    R[..., 2, 1] = 2 * (z * y + w * x)
    R[..., 2, 2] = w * w - x * x - y * y + z * z
    return R
