"""Numba kernels of the quantised normals: octahedral encoding and the per-frame table.

A gradient g is encoded as the unit normal N = -g / |g| on the octahedron
|x| + |y| + |z| = 1, unfolded onto the square [-1, 1]^2 and rounded to a ``Q x Q`` grid:
``code = iu * Q + iv``, plus its length on a log scale: ``mag = 1 + round((log2 |g| -
lg_min) * MAG_STEPS / MAG_OCTAVES)`` clamped to [1, 255] (``lg_min`` = log2 of the smallest
length kept, per volume).  A vanishing gradient (|g|^2 < 1e-20, the same test as the exact
shading) gets the reserved code ``FLAT`` and length code 0.  The plain-numpy twin is
``normals_ref``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import follow_sources, span, threaded
from .shading import power

Q = 255  # grid points per axis of the unfolded octahedron
FLAT = 65535  # code of a vanishing gradient
CODES = 65536  # size of the per-frame table (codes Q*Q .. FLAT-1 are unused)
MAG_OCTAVES = 16.0  # lengths kept: [2**lg_min, 2**(lg_min + 16)]
MAG_STEPS = 254  # length codes 1..255 over those octaves (about 4.5 % apart)


@njit(inline="always")
def _sign(v):
    return 1.0 if v >= 0.0 else -1.0


@njit(inline="always")
def encode_one(gx, gy, gz):
    g2 = gx * gx + gy * gy + gz * gz
    if g2 < 1e-20:
        return FLAT
    nx, ny, nz = -gx, -gy, -gz
    s = abs(nx) + abs(ny) + abs(nz)
    u = nx / s
    v = ny / s
    if nz < 0.0:
        u, v = (1.0 - abs(v)) * _sign(u), (1.0 - abs(u)) * _sign(v)
    iu = int(math.floor((u * 0.5 + 0.5) * (Q - 1) + 0.5))
    iv = int(math.floor((v * 0.5 + 0.5) * (Q - 1) + 0.5))
    return iu * Q + iv


@njit(inline="always")
def magnitude_code(gx, gy, gz, lg_min):
    g2 = gx * gx + gy * gy + gz * gz
    if g2 < 1e-20:
        return 0
    m = 1 + int(math.floor((0.5 * math.log2(g2) - lg_min) * (MAG_STEPS / MAG_OCTAVES) + 0.5))
    return 1 if m < 1 else (255 if m > 255 else m)


@threaded
def encode(grad, lg_min, out, mag, part=0, nparts=1):
    """out[z, y, x] uint16 = direction code, mag[z, y, x] uint8 = length code of
    grad[z, y, x, :] (gx, gy, gz), for this part's share of the slices z (``span``)."""
    nz, ny, nx = out.shape
    z0, z1 = span(nz, part, nparts)
    for z in range(z0, z1):
        for y in range(ny):
            for x in range(nx):
                # float64 like the twin: integer data put exact rounding ties on the grid
                gx, gy, gz = np.float64(grad[z, y, x, 0]), np.float64(grad[z, y, x, 1]), np.float64(grad[z, y, x, 2])
                out[z, y, x] = encode_one(gx, gy, gz)
                mag[z, y, x] = magnitude_code(gx, gy, gz, lg_min)


# The per-frame table stays a parfor: as a ``threaded`` plain function it was slower per
# frame (docs/performance.md, sixth round).
@njit(parallel=True, cache=True)
def shading_table(directions, light, ka, kd, ks, shininess, out):
    """out[code] float32 (ambient + diffuse, specular) of the two-sided headlight, for the
    unit directions float64 [CODES, 3] of the codes (only |N.L| matters: two-sided)."""
    for code in prange(Q * Q):
        ndl = abs(directions[code, 0] * light[0] + directions[code, 1] * light[1] + directions[code, 2] * light[2])
        out[code, 0] = ka + kd * ndl
        out[code, 1] = ks * power(ndl, shininess) if ks > 0.0 else 0.0
    for code in range(Q * Q, FLAT):
        out[code, 0] = ka + kd
        out[code, 1] = 0.0
    out[FLAT, 0] = ka + kd
    out[FLAT, 1] = 0.0


follow_sources(encode, shading_table)
