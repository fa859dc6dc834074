"""Numba kernel of the octree build: per-leaf min and max of every channel.

Leaf (bz, by, bx) of edge B covers data voxels [bB, (b+1)B] *inclusive* per axis (clipped
to the array): that is every voxel a trilinear or nearest sample whose point lies in
[bB, (b+1)B) can read.
"""

from __future__ import annotations

import numpy as np

from . import follow_sources, span, threaded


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


follow_sources(leaf_minmax)
