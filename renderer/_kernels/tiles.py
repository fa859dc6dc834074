"""The warp's per-frame screen tiles: where along z the rays of a tile can meet a leaf that
is not empty (the numba kernel ``z_ranges``, and ``frame``, its per-warp setup in plain
Python).

The screen window of a warp is cut into tiles of ``1 << tile_shift`` x ``1 << tile_shift``
rays.  A ray enters and leaves the leaves that are not empty through the faces of the ones
on the region's surface (``Octree.shell``), and each of those is projected as a box: its
data-space box (the first and last leaves of an axis reach out to where the warp's samples
can lie, ``pmin`` / ``pmax``, as clamping maps those points into them) goes to the screen
through the inverse of the warp's affine, and the screen-space bounding box of that parallelepiped widens the z
range of every tile it overlaps.  A composite ray then starts and ends inside its tile's
range: every sample outside it lies in an empty leaf, which the ray would leap over anyway.
So the images do not change; what goes is the leading and trailing leaps through the empty
space in front of and behind the object (within the box of busy leaves, which the kernel
clips to first).

The numpy twin is :mod:`renderer._kernels.tiles_ref`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from . import follow_sources

#: The z bounds of a tile that no busy leaf overlaps (an empty range).
NONE_LO = 2**30
NONE_HI = -(2**30)
#: Screen-space slack (pixels) against rounding at a box's x / y bounds.
SLACK = 1e-6


def _inverse3(m):
    """The inverse of the 3 x 3 matrix ``m`` (nested lists; cofactors: m is a rotation with a
    per-axis scale here, far from singular)."""
    (a, b, c), (d, e, f), (g, h, i) = m
    co = [[e * i - f * h, c * h - b * i, b * f - c * e],
          [f * g - d * i, a * i - c * g, c * d - a * f],
          [d * h - e * g, b * g - a * h, a * e - b * d]]
    det = a * co[0][0] + b * co[1][0] + c * co[2][0]
    return [[x / det for x in row] for row in co]


def frame(inv_affine, virt_affine, o_s, data_off, lo, hi, margin):
    """(fwd, pmin, pmax) of one warp: ``fwd`` float64 [3, 4] maps a data index (x, y, z) of
    the data starting at ``data_off`` to the absolute screen point; ``pmin``, ``pmax``
    float64 [3] bound the data points its rays sample: they are clipped to the owned virtual
    box [lo, hi) grown by ``margin``, i.e. q = virt_affine (s, 1) in [lo - margin,
    hi - 1 + margin], and the data point p = M q + k is affine in q, so its bounds per axis
    are sums of the smaller (larger) of M_ij q_j over the box's two ends (a relative 1e-9
    wider against rounding).  Plain Python on floats: a few dozen operations, cheaper than
    numpy's small-array calls, and nothing to compile."""
    ia, va = inv_affine.tolist(), virt_affine.tolist()
    o, off = [float(x) for x in o_s], [float(x) for x in data_off]
    t = [ia[i][3] - off[i] for i in range(3)]
    a = _inverse3([row[:3] for row in ia])
    fwd = np.array([a[i] + [o[i] - (a[i][0] * t[0] + a[i][1] * t[1] + a[i][2] * t[2])] for i in range(3)])
    v = _inverse3([row[:3] for row in va])  # screen s = v (q - va[:, 3])
    # p = A (v (q - w) - o) + t = M q + k, M = A v, k = t - A (v w + o)
    w = [va[j][3] for j in range(3)]
    vw_o = [v[j][0] * w[0] + v[j][1] * w[1] + v[j][2] * w[2] + o[j] for j in range(3)]
    ends = [(float(lo[j]) - margin, float(hi[j]) - 1.0 + margin) for j in range(3)]
    bounds = []
    for i in range(3):
        m = [ia[i][0] * v[0][j] + ia[i][1] * v[1][j] + ia[i][2] * v[2][j] for j in range(3)]
        k = t[i] - (ia[i][0] * vw_o[0] + ia[i][1] * vw_o[1] + ia[i][2] * vw_o[2])
        bounds.append((k + sum(min(m[j] * ends[j][0], m[j] * ends[j][1]) for j in range(3)),
                       k + sum(max(m[j] * ends[j][0], m[j] * ends[j][1]) for j in range(3))))
    slack = 1e-9 * max(1.0, max(abs(x) for b in bounds for x in b) + 1.0)
    pmin = np.array([b[0] - slack for b in bounds])
    pmax = np.array([b[1] + slack for b in bounds])
    return fwd, pmin, pmax


@numba.njit(nogil=True, cache=True, _nrt=False, error_model="numpy")
def z_ranges(shell, nb, leaf_shift, fwd, pmin, pmax, row0, col0, tile_shift, tile_lo, tile_hi):
    """Widen ``tile_lo`` / ``tile_hi`` int32 [tiles_y, tiles_x] (filled with NONE_LO / NONE_HI
    by the caller) to the screen z of every leaf of ``shell`` int64 [K, 3] (x, y, z leaf
    indices in a grid of ``nb`` int64 [3] (x, y, z) leaves), one step wider at each end.

    ``fwd``, ``pmin``, ``pmax``: see :func:`frame`; a leaf's box is its data voxels, but the
    first / last leaf of an axis extends to ``pmin`` / ``pmax`` (clamping maps those points
    into it); leaves have edge ``1 << leaf_shift`` data voxels; tile (ty, tx)
    holds the rays of window rows ``ty << tile_shift ...`` and columns ``tx << tile_shift
    ...``, the window starting at screen (row0, col0)."""
    nbx, nby, nbz = nb[0], nb[1], nb[2]
    nty, ntx = tile_lo.shape
    b = float(1 << leaf_shift)
    # an interior leaf's half extent on the screen, per screen axis
    hx0 = 0.5 * b * (abs(fwd[0, 0]) + abs(fwd[0, 1]) + abs(fwd[0, 2]))
    hy0 = 0.5 * b * (abs(fwd[1, 0]) + abs(fwd[1, 1]) + abs(fwd[1, 2]))
    hz0 = 0.5 * b * (abs(fwd[2, 0]) + abs(fwd[2, 1]) + abs(fwd[2, 2]))
    for k in range(shell.shape[0]):
        bx, by, bz = shell[k, 0], shell[k, 1], shell[k, 2]
        x0, x1 = bx * b, (bx + 1) * b
        y0, y1 = by * b, (by + 1) * b
        z0, z1 = bz * b, (bz + 1) * b
        hx, hy, hz = hx0, hy0, hz0
        edge = bx == 0 or by == 0 or bz == 0 or bx == nbx - 1 or by == nby - 1 or bz == nbz - 1
        if edge:
            if bx == 0:
                x0 = min(x0, pmin[0])
            if by == 0:
                y0 = min(y0, pmin[1])
            if bz == 0:
                z0 = min(z0, pmin[2])
            if bx == nbx - 1:
                x1 = max(x1, pmax[0])
            if by == nby - 1:
                y1 = max(y1, pmax[1])
            if bz == nbz - 1:
                z1 = max(z1, pmax[2])
            ex, ey, ez = 0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.5 * (z1 - z0)
            hx = abs(fwd[0, 0]) * ex + abs(fwd[0, 1]) * ey + abs(fwd[0, 2]) * ez
            hy = abs(fwd[1, 0]) * ex + abs(fwd[1, 1]) * ey + abs(fwd[1, 2]) * ez
            hz = abs(fwd[2, 0]) * ex + abs(fwd[2, 1]) * ey + abs(fwd[2, 2]) * ez
        cx, cy, cz = 0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)
        sx = fwd[0, 0] * cx + fwd[0, 1] * cy + fwd[0, 2] * cz + fwd[0, 3]
        sy = fwd[1, 0] * cx + fwd[1, 1] * cy + fwd[1, 2] * cz + fwd[1, 3]
        sz = fwd[2, 0] * cx + fwd[2, 1] * cy + fwd[2, 2] * cz + fwd[2, 3]
        tx0 = max(0, (int(math.floor(sx - hx - SLACK)) - col0) >> tile_shift)
        tx1 = min(ntx - 1, (int(math.ceil(sx + hx + SLACK)) - col0) >> tile_shift)
        ty0 = max(0, (int(math.floor(sy - hy - SLACK)) - row0) >> tile_shift)
        ty1 = min(nty - 1, (int(math.ceil(sy + hy + SLACK)) - row0) >> tile_shift)
        zl = int(math.floor(sz - hz)) - 1
        zh = int(math.ceil(sz + hz)) + 1
        for ty in range(ty0, ty1 + 1):
            for tx in range(tx0, tx1 + 1):
                if zl < tile_lo[ty, tx]:
                    tile_lo[ty, tx] = zl
                if zh > tile_hi[ty, tx]:
                    tile_hi[ty, tx] = zh


follow_sources(z_ranges)
