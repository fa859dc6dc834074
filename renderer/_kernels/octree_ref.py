"""Plain-numpy twin of :func:`renderer._kernels.octree.leaf_minmax` (separable block min/max)."""

from __future__ import annotations

import numpy as np


def _block_reduce(a, axis, bsize, nb, fn):
    """fn over [bB, (b+1)B] inclusive along ``axis`` (edge-padded), for b < nb."""
    n = a.shape[axis]
    need = nb * bsize + 1
    pad = [(0, 0)] * a.ndim
    pad[axis] = (0, max(0, need - n))
    ap = np.pad(a, pad, mode="edge")
    body = np.take(ap, np.arange(nb * bsize), axis=axis)
    shp = list(body.shape)
    shp[axis : axis + 1] = [nb, bsize]
    blk = fn(body.reshape(shp), axis=axis + 1)
    nxt = np.take(ap, np.arange(1, nb + 1) * bsize, axis=axis)
    return fn(np.stack([blk, nxt]), axis=0)


def leaf_minmax(data, bsize, mins, maxs):
    nb = mins.shape[:3]
    lo, hi = data.astype(np.float64), data.astype(np.float64)
    for axis in range(3):
        lo = _block_reduce(lo, axis, bsize, nb[axis], np.min)
        hi = _block_reduce(hi, axis, bsize, nb[axis], np.max)
    mins[...] = lo
    maxs[...] = hi
