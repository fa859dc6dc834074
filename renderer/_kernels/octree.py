"""Numba kernels of the octree build: per-leaf min and max of every channel (once per
volume region), and per TF change the leaves' flags and the levels of the nodes around them.

Leaf (bz, by, bx) of edge B covers data voxels [bB, (b+1)B] *inclusive* per axis (clipped
to the array): that is every voxel a trilinear or nearest sample whose point lies in
[bB, (b+1)B) can read.
"""

from __future__ import annotations

import numba
import numpy as np

from . import follow_sources, span, threaded
from .raycast import LEAF_EMPTY, LEAF_HOMOGENEOUS, LEAF_SAMPLE

# the per-TF-change kernels: one call on one thread (well under a millisecond), no allocation
_build = numba.njit(nogil=True, cache=True, _nrt=False, error_model="numpy")


@threaded
def leaf_minmax(data, bsize, mins, maxs, part=0, nparts=1):
    """mins / maxs [nbz, nby, nbx, C] of this part's share of the leaf layers bz (``span``)."""
    nz, ny, nx, ch = data.shape
    nbz, nby, nbx = mins.shape[0], mins.shape[1], mins.shape[2]
    b0, b1 = span(nbz, part, nparts)
    for bz in range(b0, b1):
        for by in range(nby):
            for bx in range(nbx):
                z1 = min((bz + 1) * bsize, nz - 1)
                y1 = min((by + 1) * bsize, ny - 1)
                x1 = min((bx + 1) * bsize, nx - 1)
                for c in range(ch):
                    lo = np.inf
                    hi = -np.inf
                    for z in range(bz * bsize, z1 + 1):
                        for y in range(by * bsize, y1 + 1):
                            for x in range(bx * bsize, x1 + 1):
                                v = data[z, y, x, c]
                                if v < lo:
                                    lo = v
                                if v > hi:
                                    hi = v
                    mins[bz, by, bx, c] = lo
                    maxs[bz, by, bx, c] = hi


@_build
def table_leaves(mins, maxs, vtab, vbase, rmax, log2, limit, flag, amax, hconst):
    """Leaves of integer scalars classified per corner through ``vtab`` float64 [V, 4] (row i:
    value ``vbase + i``), from their scalar range ``mins``, ``maxs`` float64 [nbz, nby, nbx, 1]:
    ``amax`` float64 [nbz, nby, nbx] the largest table alpha over the integer values in the
    range (the larger of two runs of 2**j values of ``rmax``, the sparse table of range maxima
    of ``vtab[:, 3]``, float64 [levels, V]; j = ``log2[length]``, int64 [V + 1], floor(log2)),
    ``flag`` uint8 LEAF_EMPTY where that is <= ``limit``, else LEAF_HOMOGENEOUS for a single
    value, else LEAF_SAMPLE; ``hconst`` float32 [.., 4] the table row of the range's lowest
    value."""
    nbz, nby, nbx = flag.shape
    for z in range(nbz):
        for y in range(nby):
            for x in range(nbx):
                i0 = np.int64(mins[z, y, x, 0]) - vbase
                i1 = np.int64(maxs[z, y, x, 0]) - vbase
                j = log2[i1 - i0 + 1]
                a = max(rmax[j, i0], rmax[j, i1 - (np.int64(1) << j) + 1])
                amax[z, y, x] = a
                f = LEAF_HOMOGENEOUS if i0 == i1 else LEAF_SAMPLE
                flag[z, y, x] = LEAF_EMPTY if a <= limit else f
                for c in range(4):
                    hconst[z, y, x, c] = np.float32(vtab[i0, c])


@_build
def leaf_levels(flag, dims, off, bits, count, node):
    """The levels of the node pyramid around each leaf.

    ``flag`` uint8 [nbz, nby, nbx] the leaves; ``dims`` int64 [L, 3] (z, y, x) and ``off``
    int64 [L] the pyramid's levels (level l: nodes of 2**l leaves per axis, dims[l] =
    ceil(dims[l-1] / 2)) in the flat ``bits`` uint8 and ``count`` int32 [sum of level
    sizes], which it fills.  ``bits``: bit 0 every leaf of the node is empty, bit 1 every
    leaf is sampled (LEAF_SAMPLE), bit 2 every leaf is homogeneous; nodes' parts outside the
    grid count as all three.  ``node`` int8 [nbz, nby, nbx] gets, per leaf, ``-1 - l`` for
    an empty leaf whose largest all-empty node is at level l, else the level of the largest
    node around it whose leaves are all sampled, or (a homogeneous leaf) all homogeneous.
    Leaves of one such node hold one constant: their statistics cover their read footprints,
    which overlap by a voxel plane where leaves meet, so neighbouring homogeneous leaves have
    the same value, and a node's leaves are a connected block; a run of the leaf's constant
    to the node's exit therefore reads the samples of one run per leaf.  The properties are
    nested (a node has one only if its children do), so counting the levels that have it is
    enough: ``count`` sums them top down, all three in one int32 (empty in the low byte,
    sampled in the next, homogeneous in the third), each node's its parent's plus its own,
    without a branch per level.
    """
    nbz, nby, nbx = flag.shape
    for z in range(nbz):
        for y in range(nby):
            for x in range(nbx):
                f = flag[z, y, x]
                bits[(z * nby + y) * nbx + x] = (1 if f == LEAF_EMPTY else 0) | (2 if f == LEAF_SAMPLE else 0) | (
                    4 if f == LEAF_HOMOGENEOUS else 0)
    nlev = dims.shape[0]
    for lv in range(1, nlev):
        pz, py, px = dims[lv - 1, 0], dims[lv - 1, 1], dims[lv - 1, 2]
        dz, dy, dx = dims[lv, 0], dims[lv, 1], dims[lv, 2]
        for z in range(dz):
            for y in range(dy):
                for x in range(dx):
                    acc = 7
                    for cz in range(2 * z, min(2 * z + 2, pz)):
                        for cy in range(2 * y, min(2 * y + 2, py)):
                            for cx in range(2 * x, min(2 * x + 2, px)):
                                acc &= bits[off[lv - 1] + (cz * py + cy) * px + cx]
                    bits[off[lv] + (z * dy + y) * dx + x] = acc
    for lv in range(nlev - 1, -1, -1):
        dz, dy, dx = dims[lv, 0], dims[lv, 1], dims[lv, 2]
        up = lv + 1 < nlev
        qy, qx = (dims[lv + 1, 1], dims[lv + 1, 2]) if up else (1, 1)
        for z in range(dz):
            for y in range(dy):
                for x in range(dx):
                    k = off[lv] + (z * dy + y) * dx + x
                    b = np.int64(bits[k])
                    c = (b & 1) | ((b & 2) << 7) | ((b & 4) << 14)
                    if up:
                        c += count[off[lv + 1] + ((z >> 1) * qy + (y >> 1)) * qx + (x >> 1)]
                    count[k] = c
    for z in range(nbz):
        for y in range(nby):
            for x in range(nbx):
                c = np.int64(count[(z * nby + y) * nbx + x])
                n_empty = c & 0xFF
                n_run = ((c >> 8) & 0xFF) + (c >> 16)  # a leaf is sampled or homogeneous, not both
                node[z, y, x] = -n_empty if n_empty > 0 else max(n_run - 1, 0)


@_build
def flat_leaves(codes, bsize, code, out):
    """``out`` bool [nbz, nby, nbx]: every voxel of the leaf's read footprint (as
    :func:`leaf_minmax`'s: its voxels and the next plane along each axis) has normal code
    ``code`` in ``codes`` [nz, ny, nx] (any integer dtype)."""
    nz, ny, nx = codes.shape
    nbz, nby, nbx = out.shape
    for bz in range(nbz):
        for by in range(nby):
            for bx in range(nbx):
                z1 = min((bz + 1) * bsize, nz - 1)
                y1 = min((by + 1) * bsize, ny - 1)
                x1 = min((bx + 1) * bsize, nx - 1)
                ok = True
                for z in range(bz * bsize, z1 + 1):
                    for y in range(by * bsize, y1 + 1):
                        for x in range(bx * bsize, x1 + 1):
                            if codes[z, y, x] != code:
                                ok = False
                                break
                        if not ok:
                            break
                    if not ok:
                        break
                out[bz, by, bx] = ok


@_build
def shell(flag, out):
    """The busy leaves on the surface of the busy region: every leaf of ``flag`` uint8
    [nbz, nby, nbx] that is not LEAF_EMPTY and has a face on the grid's side or next to an
    empty leaf, as (x, y, z) rows of ``out`` int64 [>= their number, 3] in z, y, x order;
    returns their number."""
    nbz, nby, nbx = flag.shape
    k = 0
    for z in range(nbz):
        for y in range(nby):
            for x in range(nbx):
                if flag[z, y, x] == LEAF_EMPTY:
                    continue
                if (z == 0 or y == 0 or x == 0 or z == nbz - 1 or y == nby - 1 or x == nbx - 1
                        or flag[z - 1, y, x] == LEAF_EMPTY or flag[z + 1, y, x] == LEAF_EMPTY
                        or flag[z, y - 1, x] == LEAF_EMPTY or flag[z, y + 1, x] == LEAF_EMPTY
                        or flag[z, y, x - 1] == LEAF_EMPTY or flag[z, y, x + 1] == LEAF_EMPTY):
                    out[k, 0] = x
                    out[k, 1] = y
                    out[k, 2] = z
                    k += 1
    return k


follow_sources(leaf_minmax, table_leaves, leaf_levels, flat_leaves, shell)
