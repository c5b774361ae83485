"""Synthetic rooms for the epoch and change tests: the inside of a box (walls, floor, ceiling) sampled
as a scanner at a position would see it, with objects, in two epochs."""

from __future__ import annotations

import numpy as np

from scanflow import se3

ROOM = (6.0, 4.0, 3.0)  # x, y, z extent; the floor at z = 0


def box_faces(lo, hi, inward: bool):
    """Six rectangles (origin, u, v, normal) of an axis-aligned box; normals into it or out of it."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    faces = []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        for side, at in ((0, lo[axis]), (1, hi[axis])):
            o = lo.copy()
            o[axis] = at
            u, v = np.zeros(3), np.zeros(3)
            u[a], v[b] = size[a], size[b]
            n = np.zeros(3)
            n[axis] = (1 if side == 0 else -1) * (1 if inward else -1)
            faces.append((o, u, v, n))
    return faces


def sample(faces, spacing: float, rng, noise: float, displace=None):
    """Points on the faces at about ``spacing`` (jittered), with Gaussian noise along each normal;
    ``displace(points, normals) -> offsets`` along the normals (a change)."""
    pts, nrm = [], []
    for o, u, v, n in faces:
        nu, nv = max(2, int(np.linalg.norm(u) / spacing)), max(2, int(np.linalg.norm(v) / spacing))
        s = (np.arange(nu)[:, None] + rng.uniform(0, 1, (nu, nv))) / nu
        t = (np.arange(nv)[None, :] + rng.uniform(0, 1, (nu, nv))) / nv
        p = o + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
        pts.append(p)
        nrm.append(np.tile(n, (len(p), 1)))
    p, n = np.concatenate(pts), np.concatenate(nrm)
    off = rng.normal(0, noise, len(p))
    if displace is not None:
        off = off + displace(p, n)
    return p + off[:, None] * n, n


def visible_from(points, normals, origin):
    """Points whose face looks at the scanner (a convex room: nothing else hides them)."""
    return np.einsum("ij,ij->i", normals, origin - points) > 0


def scan_of(site_points, site_normals, T_site_scan, rng, keep: float = 1.0):
    """A scan in its own frame: the site points its scanner sees (and a random share ``keep``)."""
    seen = visible_from(site_points, site_normals, T_site_scan[:3, 3])
    if keep < 1:
        seen &= rng.uniform(size=len(seen)) < keep
    return se3.transform_points(se3.inverse(T_site_scan), site_points[seen])


def pose(x, y, yaw_deg, z=1.2):
    return se3.from_axis_angle([0, 0, 1], np.radians(yaw_deg), (x, y, z))
