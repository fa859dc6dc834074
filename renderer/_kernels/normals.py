"""Numba kernels of the quantised gradients: octahedral direction codes with the per-frame
table, and packed gradients.

Direction codes (pre-classified shading, through the per-frame table of the codes): a
gradient g is encoded as the unit normal N = -g / |g| on the octahedron |x| + |y| + |z| = 1,
unfolded onto the square [-1, 1]^2 and rounded to a ``Q x Q`` grid: ``code = iu * Q + iv``.
A vanishing gradient (|g|^2 < 1e-20, the same test as the exact shading) gets the reserved
code ``FLAT``.

Packed gradients (post-classified shading, which interpolates the gradient itself): one
uint32 per voxel, a shared exponent and three mantissas, as RGB9E5 packs colours.  Bits
27-31 hold ``e``, bits 18-26, 9-17 and 0-8 the mantissas ``m + 255`` of gx, gy, gz, and the
gradient is ``m * 2**(k0 + e)`` per component (``k0`` per volume: :func:`pack_one`).  It
decodes with a shift, a mask and one multiply per component, where the direction codes
took a load from a 1.5 MB table (docs/performance.md, sixteenth round).  :func:`encode`
writes either, by the dtype of its output.  A vanishing
gradient is ``PACK_FLAT`` (e = 0, every mantissa 0).  The plain-numpy twin is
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
PACK_EXPONENTS = 32  # e in [0, 32): 5 bits ...
PACK_EXP_SHIFT = 27  # ... at bits 27-31
PACK_MANT = 255  # |m| <= 255: 9 bits with the offset ...
PACK_MASK = 511  # ... one field
PACK_SHIFTS = (18, 9, 0)  # the fields of gx, gy, gz
PACK_FLAT = (PACK_MANT << PACK_SHIFTS[0]) | (PACK_MANT << PACK_SHIFTS[1]) | PACK_MANT  # e = 0, mantissas 0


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
def _mantissa(c, scale):
    return np.int64(np.rint(c * scale))


@njit(inline="always")
def _clamp(m):
    return -PACK_MANT if m < -PACK_MANT else (PACK_MANT if m > PACK_MANT else m)


@njit(inline="always")
def pack_one(gx, gy, gz, k0):
    """The packed word of the gradient (gx, gy, gz) (float64) for the volume's lowest
    exponent ``k0``: the smallest k >= k0 with every |g_c| / 2**k rounding to at most 255,
    which leaves the largest component 8 bits (128 <= |m| <= 255) unless k is held at k0."""
    g2 = gx * gx + gy * gy + gz * gz
    if g2 < 1e-20:
        return PACK_FLAT
    m = max(abs(gx), abs(gy), abs(gz))
    k = math.frexp(m)[1] - 8  # m / 2**k in [128, 256)
    if k < k0:
        k = k0
    if k > k0 + PACK_EXPONENTS - 1:
        k = k0 + PACK_EXPONENTS - 1
    s = math.ldexp(1.0, -k)
    mx, my, mz = _mantissa(gx, s), _mantissa(gy, s), _mantissa(gz, s)
    if max(abs(mx), abs(my), abs(mz)) > PACK_MANT and k < k0 + PACK_EXPONENTS - 1:
        k += 1  # 255.5 <= m / 2**k rounded up to 256
        s = math.ldexp(1.0, -k)
        mx, my, mz = _mantissa(gx, s), _mantissa(gy, s), _mantissa(gz, s)
    mx, my, mz = _clamp(mx), _clamp(my), _clamp(mz)
    if mx == 0 and my == 0 and mz == 0:
        return PACK_FLAT
    return (((k - k0) << PACK_EXP_SHIFT) | ((mx + PACK_MANT) << PACK_SHIFTS[0]) | ((my + PACK_MANT) << PACK_SHIFTS[1])
            | ((mz + PACK_MANT) << PACK_SHIFTS[2]))


@threaded
def encode(grad, k0, out, part=0, nparts=1):
    """out[z, y, x] = the quantised gradient of grad[z, y, x, :] (gx, gy, gz), for this part's
    share of the slices z (``span``): the direction code (``out`` uint16) or the packed word
    for the volume's lowest exponent ``k0`` (``out`` uint32; ``k0`` is unused for codes)."""
    packed = out.itemsize == 4
    nz, ny, nx = out.shape
    z0, z1 = span(nz, part, nparts)
    for z in range(z0, z1):
        for y in range(ny):
            for x in range(nx):
                # float64 like the twin: integer data put exact rounding ties on the grid
                gx, gy, gz = np.float64(grad[z, y, x, 0]), np.float64(grad[z, y, x, 1]), np.float64(grad[z, y, x, 2])
                out[z, y, x] = pack_one(gx, gy, gz, k0) if packed else encode_one(gx, gy, gz)


@njit(inline="always")
def _diff(a, b, sp):
    """The central difference (a - b) / 2 over the spacing ``sp``, in float32 as
    ``renderer.gradient`` computes it (so the two agree bit for bit)."""
    return (np.float32(a) - np.float32(b)) * np.float32(0.5) / sp


@threaded
def gradient_encode(data, sp_zyx, off_zyx, k0, out, part=0, nparts=1):
    """The quantised central-difference gradient of ``data[z, y, x]`` (any real dtype), for
    this part's share of the slices of ``out``: out[z, y, x] is the voxel data[off + (z, y,
    x)] (``off_zyx`` int64 [3]), encoded as :func:`encode` does (``out`` uint16: direction
    codes; uint32: packed words for the lowest exponent ``k0``).

    The gradient is ``renderer.gradient.gradient``'s "central" operator (float32, one-sided
    at the data's edges, over the spacing ``sp_zyx`` float32 [3]) computed per voxel here
    instead of as a float32 [.., 3] array first: one pass over the volume, threaded, and
    no 12 bytes per voxel of scratch."""
    packed = out.itemsize == 4
    nzd, nyd, nxd = data.shape
    nz, ny, nx = out.shape
    sz, sy, sx = sp_zyx[0], sp_zyx[1], sp_zyx[2]
    z0, z1 = span(nz, part, nparts)
    for z in range(z0, z1):
        zz = off_zyx[0] + z
        zm = zz - 1 if zz > 0 else 0
        zp = zz + 1 if zz < nzd - 1 else nzd - 1
        for y in range(ny):
            yy = off_zyx[1] + y
            ym = yy - 1 if yy > 0 else 0
            yp = yy + 1 if yy < nyd - 1 else nyd - 1
            for x in range(nx):
                xx = off_zyx[2] + x
                xm = xx - 1 if xx > 0 else 0
                xp = xx + 1 if xx < nxd - 1 else nxd - 1
                gx = np.float64(_diff(data[zz, yy, xp], data[zz, yy, xm], sx))
                gy = np.float64(_diff(data[zz, yp, xx], data[zz, ym, xx], sy))
                gz = np.float64(_diff(data[zp, yy, xx], data[zm, yy, xx], sz))
                out[z, y, x] = pack_one(gx, gy, gz, k0) if packed else encode_one(gx, gy, gz)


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


follow_sources(encode, gradient_encode, shading_table)
