"""Compiled (numba) loops for the procedural textures' value noise: one pass over the points per octave.

The numpy version (``scene._vnoise_numpy``) makes a dozen full-length temporaries per octave; at 1-2 M
points a photo it is bound by memory traffic and took a sixth of a photo's render time. These loops do
the same float32 and uint32 arithmetic in the same order, so they give the same bits (tested against the
numpy version). Compiled on first use (about a second), in the parent before the simulator forks.
"""

import numba
import numpy as np

_M32 = np.uint64(0xFFFFFFFF)  # numba widens uint32 products to 64 bits: mask back to uint32 wrap-around
_P1, _P2 = np.uint64(0x9E3779B1), np.uint64(0x85EBCA77)


@numba.njit(inline="always")
def _mix(h):
    """lowbias32, as scene._mix."""
    h = h ^ (h >> np.uint64(16))
    h = (h * np.uint64(0x7FEB352D)) & _M32
    h = h ^ (h >> np.uint64(15))
    h = (h * np.uint64(0x846CA68B)) & _M32
    return h ^ (h >> np.uint64(16))


@numba.njit(inline="always")
def _corner(hx, ry):
    """The lattice value at a corner from its column hash and row term, as scene._corner."""
    h = hx ^ ry
    h = (h * np.uint64(0x2C1B3C6D)) & _M32
    h = h ^ (h >> np.uint64(15))
    h = (h * np.uint64(0x297A2D39)) & _M32
    return np.float32(h) * np.float32(2.0**-32)


@numba.njit(boundscheck=False, nogil=True)
def vnoise_add(x, y, c, s, ox, oy, salt, weight, out):
    """out += weight * value noise at (x, y) in lattice units after rotation (c, s) and shift (ox, oy);
    c, s, ox, oy have the dtype of x and y (as numpy's weak Python scalars), the rest is float32."""
    salt = np.uint64(salt)
    for i in range(x.size):
        gx = c * x[i] - s * y[i] + ox
        gy = s * x[i] + c * y[i] + oy
        fx = np.floor(gx)
        fy = np.floor(gy)
        tx = np.float32(gx - fx)
        ty = np.float32(gy - fy)
        bx = (np.uint64(np.int64(fx)) & _M32) * _P1 & _M32
        hx0 = _mix(bx ^ salt)
        hx1 = _mix(((bx + _P1) & _M32) ^ salt)
        ry0 = (np.uint64(np.int64(fy)) & _M32) * _P2 & _M32
        ry1 = (ry0 + _P2) & _M32
        v00, v10 = _corner(hx0, ry0), _corner(hx1, ry0)
        v01, v11 = _corner(hx0, ry1), _corner(hx1, ry1)
        sx = tx * tx * (np.float32(3) - np.float32(2) * tx)
        sy = ty * ty * (np.float32(3) - np.float32(2) * ty)
        a0 = v00 + sx * (v10 - v00)
        a1 = v01 + sx * (v11 - v01)
        out[i] += weight * (a0 + sy * (a1 - a0))
