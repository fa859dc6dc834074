"""Numba device functions of the warp kernel: zero-order hold and trilinear sampling.

One sample of ``data[z, y, x, C]`` at a data index (px, py, pz) (clamp-to-edge), returned as
4 float64 channels: stored channels, integer scalars classified per corner through a
per-value table (and shaded per corner through the frame's table of normal codes), or the
scalar plus the gradient unpacked from its packed words (see :func:`sample`).  Every path
blends the 8 corners in the same order of operations (:func:`_tri`), so they agree bit for
bit where they compute the same thing and are compiled alike (in the warp kernels the
SIMD lanes' multiply-adds may be fused, the scalar helpers' never: within an ulp).  The
plain-numpy twin is ``sampling_ref``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import helper
from .lanes import blend_alpha, blend_packed, blend_rows, blend_shaded_rows, blend_voxels, lut_rgba4, tri
from .normals import PACK_EXP_SHIFT, PACK_MANT, PACK_MASK, PACK_SHIFTS

FILTER_ZOH = 0
FILTER_TRILINEAR = 1


# Indices are unsigned (np.uint64): numba adds a negative-index wrap-around (a compare and a
# select) to every signed array index it cannot prove non-negative, i.e. to every corner's
# load here; an unsigned index has none.  Unsigned and signed integers must not meet in one
# expression (numba would compute in float64), hence the explicit constants.  Floats are
# converted through int64 and the result reinterpreted (x >= 0 there): x86 has one
# instruction each way between float64 and int64, while float64 <-> uint64 takes a
# sequence of five to seven, on the critical path of every sample's weights.
_U0 = np.uint64(0)
_U1 = np.uint64(1)
# the packed gradients' layout (renderer._kernels.normals) as the uint32 / int32 constants
# the words meet
_P_EXP = np.uint32(PACK_EXP_SHIFT)
_P_X, _P_Y, _P_Z = (np.uint32(s) for s in PACK_SHIFTS)
_P_MASK = np.uint32(PACK_MASK)
_P_OFF = np.int32(PACK_MANT)


@helper
def _axis(x, n):
    """Clamp-to-edge cell lookup: (i0, i1, frac) with i0 <= x <= i1 inside [0, n-1] (uint64)."""
    if x <= 0.0:
        return _U0, _U0, 0.0
    hi = np.uint64(n - 1)
    if x >= n - 1:
        return hi, hi, 0.0
    # x > 0 here, so truncation is floor.  The fraction comes from np.floor, not from the
    # index converted back: that conversion would wait for the truncation first, and the
    # weights' latency is the sample's (docs/performance.md, eighteenth round).
    i0 = np.uint64(np.int64(x))
    return i0, i0 + _U1, x - np.floor(x)


@helper
def _nearest(x, n):
    if x <= 0.0:
        return _U0
    i = np.uint64(np.int64(x + 0.5))  # x + 0.5 > 0, so truncation is floor
    if i > np.uint64(n - 1):
        return np.uint64(n - 1)
    return i


@helper
def _row(v, vbase):
    """The value table's row (uint64) of stored integer value ``v``: v - vbase >= 0, as the
    table starts at the volume's minimum."""
    return np.uint64(np.int64(v) - vbase)


#: Trilinear blend of the 8 corners d[z y x]: :func:`renderer._kernels.lanes.tri`, compiled.
_tri = helper(tri)


@njit(inline="always")
def _rgb(vtab, k):
    return np.float64(vtab[k, 0]), np.float64(vtab[k, 1]), np.float64(vtab[k, 2])


@njit(inline="always")
def _shaded_rgb(vtab, stab, normals, k, z, y, x):
    """The shaded premultiplied colour of voxel (z, y, x) whose value row is k: each channel
    ``min(c * (ka + kd |N.L|) + a * ks |N.L|^p, a)`` from this frame's table of its code."""
    a = np.float64(vtab[k, 3])
    n = normals[z, y, x]
    f = np.float64(stab[n, 0])
    sp = a * np.float64(stab[n, 1])
    r = np.float64(vtab[k, 0]) * f + sp
    g = np.float64(vtab[k, 1]) * f + sp
    b = np.float64(vtab[k, 2]) * f + sp
    return (r if r < a else a), (g if g < a else a), (b if b < a else a)


@helper
def _corner_rgb(vtab, stab, normals, shade, k, z, y, x):
    """The premultiplied colour of voxel (z, y, x) of value row k, shaded if ``shade``."""
    if shade:
        return _shaded_rgb(vtab, stab, normals, k, z, y, x)
    return _rgb(vtab, k)


@helper
def _corner_r(vtab, stab, normals, shade, k, z, y, x):
    """The red channel of :func:`_corner_rgb` alone (grey tables: r == g == b)."""
    if shade:
        a = np.float64(vtab[k, 3])
        n = normals[z, y, x]
        r = np.float64(vtab[k, 0]) * np.float64(stab[n, 0]) + a * np.float64(stab[n, 1])
        return r if r < a else a
    return np.float64(vtab[k, 0])


@helper
def _unpack(gpack, gscale, z, y, x):
    """The gradient of voxel (z, y, x) from its packed word (``renderer._kernels.normals``):
    each 9-bit mantissa less its offset 255, times ``gscale`` of the word's exponent."""
    w = gpack[z, y, x]
    s = gscale[w >> _P_EXP]
    return (np.float64(np.int32((w >> _P_X) & _P_MASK) - _P_OFF) * s,
            np.float64(np.int32((w >> _P_Y) & _P_MASK) - _P_OFF) * s,
            np.float64(np.int32((w >> _P_Z) & _P_MASK) - _P_OFF) * s)


@helper
def _tri_ch(data, c, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11):
    return _tri(
        data[z0, y0, x0, c], data[z0, y0, x1, c], data[z0, y1, x0, c], data[z0, y1, x1, c],
        data[z1, y0, x0, c], data[z1, y0, x1, c], data[z1, y1, x0, c], data[z1, y1, x1, c],
        gx, fx, w00, w01, w10, w11,
    )


@njit(inline="always")
def sample(data, px, py, pz, filt, ch, vtab, vbase, stab, normals, gpack, gscale,
           table_mode, shade_corners, grey, lut, lut_lo, lut_scale, lazy):
    """Sample data[z, y, x, :] at data index (px, py, pz); returns 4 float64 channels.

    ``table_mode`` 0: ``ch`` (1 or 4) channels as stored; 1: the 4 premultiplied channels of
    integer scalars classified per corner through ``vtab`` (shaded per corner if
    ``shade_corners``); 2: the scalar and the interpolated gradient of the corners' packed
    gradients (``gpack`` uint32 words, ``gscale`` float64 [32] the weight per exponent).

    Trilinear samples blend the 4 channels of each corner together (table mode 2: the scalar
    and the 3 gradient components), in SIMD lanes (:mod:`renderer._kernels.lanes`), bit for
    bit the scalar ``_tri`` per channel.  ``grey``
    (zero-order hold in table mode 1, a table with r == g == b in every row): only the red
    channel is read and returned three times.

    ``lazy`` (trilinear, shaded table mode 1 and table mode 2; the caller passes whether the
    ray's previous sample was transparent): first find whether the sample is transparent,
    and if so return before the work only a visible sample needs.  Table mode 1 blends
    alpha alone and, where it is 0, reads no normal (non-negative weights make the shaded
    colours exactly 0 too); table mode 2 looks the scalar up in the post-classification
    table ``lut`` (``lut_lo``, ``lut_scale``: :func:`renderer._kernels.lanes.lut_rgba4`)
    and, where its opacity is 0, returns no gradient (the caller skips that sample).  Either
    way the visible samples are the same bits.  Testing first pays inside transparent
    stretches and costs a serial dependency inside opaque ones, hence the caller's
    per-sample choice.
    """
    nz, ny, nx = data.shape[0], data.shape[1], data.shape[2]
    if filt == FILTER_ZOH:
        ix = _nearest(px, nx)
        iy = _nearest(py, ny)
        iz = _nearest(pz, nz)
        if table_mode == 1:
            k = _row(data[iz, iy, ix, 0], vbase)
            a = np.float64(vtab[k, 3])
            if grey:
                r = _corner_r(vtab, stab, normals, shade_corners, k, iz, iy, ix)
                return r, r, r, a
            r, g, b = _corner_rgb(vtab, stab, normals, shade_corners, k, iz, iy, ix)
            return r, g, b, a
        v0 = np.float64(data[iz, iy, ix, 0])
        if table_mode == 2:
            gx_, gy_, gz_ = _unpack(gpack, gscale, iz, iy, ix)
            return v0, gx_, gy_, gz_
        if ch == 4:
            return v0, np.float64(data[iz, iy, ix, 1]), np.float64(data[iz, iy, ix, 2]), np.float64(data[iz, iy, ix, 3])
        return v0, 0.0, 0.0, 0.0
    x0, x1, fx = _axis(px, nx)
    y0, y1, fy = _axis(py, ny)
    z0, z1, fz = _axis(pz, nz)
    gx = 1.0 - fx
    w00 = (1.0 - fy) * (1.0 - fz)
    w01 = fy * (1.0 - fz)
    w10 = (1.0 - fy) * fz
    w11 = fy * fz
    if table_mode == 1:
        # the corners' stored values; the blends find their table rows (value - vbase)
        v000, v001, v010, v011 = data[z0, y0, x0, 0], data[z0, y0, x1, 0], data[z0, y1, x0, 0], data[z0, y1, x1, 0]
        v100, v101, v110, v111 = data[z1, y0, x0, 0], data[z1, y0, x1, 0], data[z1, y1, x0, 0], data[z1, y1, x1, 0]
        if not shade_corners:
            return blend_rows(vtab, vbase, v000, v001, v010, v011, v100, v101, v110, v111, gx, fx, w00, w01, w10, w11)
        if lazy:
            a = blend_alpha(vtab, vbase, v000, v001, v010, v011, v100, v101, v110, v111, gx, fx, w00, w01, w10, w11)
            if a <= 0.0:
                return 0.0, 0.0, 0.0, a
        n000, n001, n010, n011 = normals[z0, y0, x0], normals[z0, y0, x1], normals[z0, y1, x0], normals[z0, y1, x1]
        n100, n101, n110, n111 = normals[z1, y0, x0], normals[z1, y0, x1], normals[z1, y1, x0], normals[z1, y1, x1]
        return blend_shaded_rows(
            vtab, vbase, v000, v001, v010, v011, v100, v101, v110, v111,
            np.float64(stab[n000, 0]), np.float64(stab[n001, 0]), np.float64(stab[n010, 0]), np.float64(stab[n011, 0]),
            np.float64(stab[n100, 0]), np.float64(stab[n101, 0]), np.float64(stab[n110, 0]), np.float64(stab[n111, 0]),
            np.float64(stab[n000, 1]), np.float64(stab[n001, 1]), np.float64(stab[n010, 1]), np.float64(stab[n011, 1]),
            np.float64(stab[n100, 1]), np.float64(stab[n101, 1]), np.float64(stab[n110, 1]), np.float64(stab[n111, 1]),
            gx, fx, w00, w01, w10, w11)
    if table_mode == 2:
        if lazy:
            v0 = _tri_ch(data, 0, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11)
            if lut_rgba4(lut, lut_lo, lut_scale, v0)[3] <= 0.0:
                return v0, 0.0, 0.0, 0.0
        return blend_packed(data, gpack, gscale, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11)
    if ch == 1:
        return _tri_ch(data, 0, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11), 0.0, 0.0, 0.0
    return blend_voxels(data, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11)
